"""The explorer on simulated hardware (virtual clock): the simulated lidar feeds the real
SLAM, the explorer drives from the SLAM's pose and map alone, the truth only judges."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from robot_agent.drive.kinematics import Twist
from robot_agent.nav.coverage import CoverageMap
from robot_agent.nav.explorer import Explorer
from robot_agent.nav.safety import SafetySpec, gap_ahead, limit_twist
from robot_agent.sim.base import BaseSpec
from robot_agent.sim.obstacles import ChangingWorld, Obstacle
from robot_agent.sim.simulation import Simulation
from robot_agent.sim.virtual_robot import VirtualRobot
from robot_agent.sim.world import World


def two_rooms() -> World:
    """8 x 5 m, two rooms joined by a 1 m door, three boxes (so the SLAM has corners)."""
    w = np.zeros((100, 160), dtype=bool)
    w[:2, :] = w[-2:, :] = True
    w[:, :2] = w[:, -2:] = True
    w[:, 79:81] = True
    w[40:60, 79:81] = False
    w[15:25, 30:40] = True
    w[70:80, 110:125] = True
    w[20:30, 130:134] = True
    return World.from_walls(w, 0.05, name="two rooms")


def explore(world: World, start: tuple[float, float, float], limit: float) -> VirtualRobot:
    sim = Simulation(world, start, 0, control="external")
    bot = VirtualRobot(sim)
    bot.explorer.start(0.0)
    while sim.time < limit and bot.explorer.state == "exploring":
        bot.step(2.0)
    return bot


@pytest.mark.slow
def test_a_robot_explores_two_rooms_from_its_slam_pose_and_stops_when_done() -> None:
    world = two_rooms()
    bot = explore(world, (1.5, 2.5, 0.3), limit=400.0)
    sim = bot.sim
    assert bot.explorer.state == "done", bot.explorer.status()
    assert sim.base.contacts == 0
    # what its lidar saw of the true world from its true poses, over the free space
    cov = CoverageMap(world, sim.caster, sensor_range=6.0)
    xyz = np.array([sim.truth.at(t) for t in np.arange(0.0, sim.time, 0.5)])
    cov.observe(xyz[:, 0], xyz[:, 1])
    assert cov.fraction > 0.9, cov.fraction
    assert sim.truth.at(sim.time)[0] > 4.0 or xyz[:, 0].max() > 5.0  # it went next door
    # done means stopped: the wheels stay still
    bot.step(2.0)
    assert bot.last_twist == Twist()


@pytest.mark.slow
def test_an_obstacle_that_appears_in_front_stops_the_robot_before_contact() -> None:
    world = two_rooms()
    sim = Simulation(world, (1.5, 2.5, 0.0), 0, control="external")
    bot = VirtualRobot(sim)
    bot.explorer.start(0.0)
    while sim.time < 60 and math.hypot(*sim.base.twist.as_array()[:2]) < 0.2:
        bot.step(0.5)
    assert math.hypot(*sim.base.twist.as_array()[:2]) >= 0.2, "the robot never got going"
    # a box appears 0.5 m ahead of the rim, across the direction of travel
    x, y, th = sim.pose
    tw = sim.base.twist
    heading = th + math.atan2(tw.vy, tw.vx)
    d = sim.base_spec.radius + 0.5 + 0.2
    box = Obstacle((x + d * math.cos(heading), y + d * math.sin(heading)), (0.2, 0.2))
    changing = ChangingWorld(world, [box])
    assert changing.update(sim)
    start = sim.time
    while sim.time < start + 15.0:
        bot.step(0.5)
        assert sim.base.contacts == 0, "the robot ran into the box"
    # it stopped short of the box (or went around it), it did not touch it
    assert world.clearance_at(*sim.pose[:2]) > 0


def test_the_gap_ahead_counts_only_the_swept_corridor() -> None:
    spec = SafetySpec(robot_radius=0.15, side_margin=0.05)
    pts = np.array([[1.0, 0.0], [0.3, 0.5], [-1.0, 0.0]])
    assert gap_ahead(pts, (1.0, 0.0), spec) == pytest.approx(0.85)
    assert gap_ahead(pts, (0.0, 1.0), spec) == spec.sensor_range  # nothing straight up
    assert gap_ahead(pts, (-1.0, 0.0), spec) == pytest.approx(0.85)


def test_speed_drops_to_zero_at_the_stop_distance_and_turning_stays_allowed() -> None:
    spec = SafetySpec()
    wall = np.array([[spec.robot_radius + spec.stop_distance - 0.01, 0.0]])
    assert limit_twist(Twist(0.3, 0.0, 0.5), wall, spec) == Twist(0.0, 0.0, 0.5)
    far = np.array([[3.0, 0.0]])
    assert limit_twist(Twist(0.3, 0.0, 0.0), far, spec) == Twist(0.3, 0.0, 0.0)
    near = np.array([[0.5, 0.0]])
    slowed = limit_twist(Twist(0.0, 0.0, 0.0), near, spec)
    assert slowed == Twist()
    strafing = limit_twist(Twist(0.0, 0.3, 0.0), near, spec)  # the wall is beside it
    assert strafing == Twist(0.0, 0.3, 0.0)
    toward = limit_twist(Twist(0.3, 0.0, 0.0), near, spec)
    assert 0 < toward.vx < 0.3


def test_a_stopped_explorer_commands_zero() -> None:
    world = two_rooms()
    sim = Simulation(world, (1.5, 2.5, 0.0), 0, control="external")
    bot = VirtualRobot(sim)
    bot.explorer.start(0.0)
    while sim.time < 30 and bot.last_twist == Twist():
        bot.step(0.2)
    assert bot.last_twist != Twist()
    bot.explorer.stop("explore stop")
    bot.step(0.1)
    assert bot.last_twist == Twist()
    assert bot.explorer.status().state == "stopped"


def test_a_stale_pose_stops_the_robot() -> None:
    ex = Explorer()
    ex.state, ex.goal, ex.source = "exploring", (3.0, 0.0), "own"
    ex.follower.set_path(np.array([[0.0, 0.0], [3.0, 0.0]]))
    pts = np.zeros((0, 2))
    moving = ex.command((0.0, 0.0, 0.0), 0.05, pts, 0.05, 0.0, 0.05)
    assert moving.vx > 0
    assert ex.command((0.0, 0.0, 0.0), 2.0, pts, 0.05, 0.1, 0.05) == Twist()
    assert ex.command((0.0, 0.0, 0.0), 0.05, pts, 0.05, 0.2, 0.05, slam_ok=False) == Twist()


def test_an_unknown_map_is_not_done_and_a_closed_room_is() -> None:
    from robot_agent.nav.ownmap import OwnMap

    ex = Explorer()
    ex.start(0.0)
    ex.plan(OwnMap(np.full((60, 60), -1, dtype=np.int8), 0.05, (-1.5, -1.5)), (0.0, 0.0, 0.0), 0.0)
    assert ex.state == "exploring" and "waiting" in ex.reason
    room = np.zeros((60, 60), dtype=np.int8)
    room[:2, :] = room[-2:, :] = room[:, :2] = room[:, -2:] = 100
    ex.plan(OwnMap(room, 0.05, (-1.5, -1.5)), (0.0, 0.0, 0.0), 1.0)
    assert ex.state == "done"


def test_a_pose_jump_stops_the_robot_until_it_has_planned_from_the_new_pose() -> None:
    from robot_agent.nav.ownmap import OwnMap

    room = np.zeros((80, 80), dtype=np.int8)  # 4 x 4 m, all known free, walls around
    room[:2, :] = room[-2:, :] = room[:, :2] = room[:, -2:] = 100
    room[30:50, -2:] = -1  # an opening on the east side: a frontier
    own = OwnMap(room, 0.05, (-2.0, -2.0))
    ex = Explorer()
    ex.start(0.0)
    ex.plan(own, (-1.0, 0.0, 0.0), 0.0)
    assert ex.goal is not None and ex.goal[0] > 1.0
    pts = np.zeros((0, 2))
    assert ex.command((-1.0, 0.0, 0.0), 0.0, pts, 0.0, 0.0, 0.05).vx > 0
    # a loop closure moves the pose by 0.5 m: no twist until a plan from there
    assert ex.command((-1.0, 0.5, 0.0), 0.0, pts, 0.0, 0.05, 0.05) == Twist()
    assert ex.command((-1.0, 0.5, 0.0), 0.0, pts, 0.0, 0.10, 0.05) == Twist()
    ex.plan(own, (-1.0, 0.5, 0.0), 0.15)
    assert ex.follower.path[0][1] == pytest.approx(0.5)
    assert ex.command((-1.0, 0.5, 0.0), 0.0, pts, 0.0, 0.2, 0.05) != Twist()


def test_no_progress_for_the_timeout_blacklists_the_goal() -> None:
    from robot_agent.nav.ownmap import OwnMap

    room = np.zeros((80, 80), dtype=np.int8)
    room[:2, :] = room[-2:, :] = room[:, :2] = room[:, -2:] = 100
    room[30:50, -2:] = -1
    own = OwnMap(room, 0.05, (-2.0, -2.0))
    ex = Explorer()
    ex.start(0.0)
    ex.plan(own, (-1.0, 0.0, 0.0), 0.0)
    goal = ex.goal
    assert goal is not None
    pts = np.zeros((0, 2))
    t = 0.0
    while t < 31.0 and ex.goal == goal:  # the robot never moves
        ex.command((-1.0, 0.0, 0.0), 0.0, pts, 0.0, t, 0.05)
        t += 0.5
    assert ex.goal is None and "no progress" in ex.reason
    assert ex.status().blacklisted == 1 and t > 30.0


def test_unreachable_big_frontiers_do_not_hide_a_reachable_small_one() -> None:
    from robot_agent.nav.ownmap import OwnMap

    g = np.zeros((80, 80), dtype=np.int8)  # 4 x 4 m
    g[:2, :] = g[-2:, :] = g[:, :2] = g[:, -2:] = 100
    # seven walled-off pockets on the east, each a free strip in front of unknown space:
    # big frontiers, close, and none reachable
    for k in range(7):
        r0 = 4 + 10 * k
        g[r0 : r0 + 8, 50:78] = 100
        g[r0 + 1 : r0 + 7, 52:60] = 0
        g[r0 + 1 : r0 + 7, 60:76] = -1
    g[38:44, 0:2] = -1  # a small opening in the west wall, reachable but farther
    ex = Explorer()
    ex.start(0.0)
    ex.plan(OwnMap(g, 0.05, (-2.0, -2.0)), (0.1, 0.0, 0.0), 0.0)
    assert len(ex.frontiers) >= 8
    assert ex.state == "exploring" and ex.goal is not None and ex.goal[0] < -1.0, ex.status()


def test_a_new_server_goal_while_driving_keeps_the_wheels_turning_until_the_replan() -> None:
    from robot_agent.nav.ownmap import OwnMap

    room = np.zeros((80, 80), dtype=np.int8)  # 4 x 4 m, openings east and north
    room[:2, :] = room[-2:, :] = room[:, :2] = room[:, -2:] = 100
    room[30:50, -2:] = -1
    room[-2:, 30:50] = -1
    own = OwnMap(room, 0.05, (-2.0, -2.0))
    ex = Explorer()
    ex.start(0.0)
    ex.plan(own, (-1.0, 0.0, 0.0), 0.0)
    assert ex.goal is not None and not ex.needs_plan
    pts = np.zeros((0, 2))
    assert ex.command((-1.0, 0.0, 0.0), 0.0, pts, 0.0, 0.0, 0.05) != Twist()
    north = (0.0, 1.9)
    ex.assign(north, 0.05)
    assert ex.goal == north and ex.source == "server" and ex.needs_plan
    assert ex.command((-1.0, 0.0, 0.0), 0.0, pts, 0.0, 0.1, 0.05) != Twist()  # still driving
    ex.plan(own, (-1.0, 0.0, 0.0), 0.15)
    end = ex.follower.path[-1]
    assert not ex.needs_plan and math.hypot(end[0] - north[0], end[1] - north[1]) < 0.3
    # "explore alone" while on an own goal changes nothing; on the server's goal it drops it
    ex.assign(None, 0.2)
    assert ex.goal is None and ex.needs_plan


def test_a_server_goal_beyond_the_own_map_leads_to_the_own_frontier_on_the_way() -> None:
    """The server's goal lies where only the global map (another robot's map) is free: the
    robot cannot plan there on its own map, and heads for the opening on the way there
    rather than for its biggest own frontier elsewhere."""
    from robot_agent.nav.ownmap import OwnMap

    room = np.zeros((80, 80), dtype=np.int8)  # 4 x 4 m, a wide opening west, a small one east
    room[:2, :] = room[-2:, :] = room[:, :2] = room[:, -2:] = 100
    room[10:70, :2] = -1
    room[36:44, -2:] = -1
    own = OwnMap(room, 0.05, (-2.0, -2.0))
    ex = Explorer()
    ex.start(0.0)
    ex.plan(own, (0.0, 0.0, 0.0), 0.0)
    assert ex.goal is not None and ex.goal[0] < -1.5  # alone: the big west frontier
    ex.assign((6.0, 0.0), 0.1)  # 4 m east of the room: unknown on this robot's map
    ex.plan(own, (0.0, 0.0, 0.0), 0.2)
    assert ex.goal is not None and ex.goal[0] > 1.5 and ex.source == "own", ex.status()
    assert ex.assigned == (6.0, 0.0)  # still the server's goal, tried again at the next choice


def straight_ahead(bot: VirtualRobot, length: float) -> tuple[float, float] | None:
    """The unit direction of the robot's path when its next ``length`` metres are straight
    (within 5 cm) and it drives at speed along it, else None."""
    path = bot.explorer.follower.path
    x, y, _ = bot.sim.pose
    if bot.explorer.follower.done or len(path) < 2:
        return None
    i = int(np.argmin(np.hypot(path[:, 0] - x, path[:, 1] - y)))
    ahead = np.vstack([[x, y], path[i + 1 :]])
    seg = np.hypot(*np.diff(ahead, axis=0).T)
    if seg.sum() < length:
        return None
    k = int(np.searchsorted(np.cumsum(seg), length)) + 1
    d = ahead[k] - ahead[0]
    u = d / np.hypot(*d)
    off = (ahead[: k + 1] - ahead[0]) @ np.array([-u[1], u[0]])
    tw = bot.sim.base.twist
    c, s_ = math.cos(bot.sim.pose[2]), math.sin(bot.sim.pose[2])
    vel = np.array([c * tw.vx - s_ * tw.vy, s_ * tw.vx + c * tw.vy])
    if np.abs(off).max() > 0.05 or vel @ u < 0.25:
        return None
    return float(u[0]), float(u[1])


@pytest.mark.slow
def test_a_person_walking_across_the_path_slows_and_stops_the_robot_without_contact() -> None:
    world = two_rooms()
    # the person is timed for this one route: the base of before the honest wheels (slip
    # only; no scale error or heading drift), on which the timing was set
    old = replace(BaseSpec(), wheel_scale_error=0.0, heading_drift=0.0)
    sim = Simulation(world, (1.5, 2.5, 0.0), 0, base=old, control="external")
    bot = VirtualRobot(sim)
    bot.explorer.start(0.0)
    u = None
    while sim.time < 90 and u is None:
        bot.step(0.1)
        u = straight_ahead(bot, 1.8)
    assert u is not None, "the robot never drove straight for 1.8 m"
    # a person (0.4 m box) walks across the path 1 m ahead at 0.8 m/s, timed to get there
    # when the robot, at full speed, would; then the person is gone. The re-plans alone
    # (the person shows up in the map) keep the robot at speed; the scan's safety slows it
    x, y, _ = sim.pose
    v, ahead, vp = 0.35, 1.0, 0.8
    cx, cy = x + ahead * u[0], y + ahead * u[1]
    side = vp * ahead / v  # m to the side where the walk starts
    a, b = (cx - side * u[1], cy + side * u[0]), (cx + side * u[1], cy - side * u[0])
    t0 = sim.time
    person = Obstacle(a, (0.2, 0.2), b, speed=vp, t_on=t0, t_off=t0 + 2 * side / vp)
    changing = ChangingWorld(world, [person])
    replans = bot.explorer.replans
    slowest, closest = math.inf, math.inf
    moved_after = 0.0
    while sim.time < t0 + 20.0:
        changing.update(sim)
        before = sim.base.distance
        bot.step(0.05)
        px, py = sim.pose[:2]
        c = person.centre(sim.time)
        if c is not None:
            # the gap between the robot's rim and the box, and how fast it went meanwhile
            dx = max(abs(px - c[0]) - 0.2, 0.0)
            dy = max(abs(py - c[1]) - 0.2, 0.0)
            closest = min(closest, math.hypot(dx, dy) - sim.base_spec.radius)
            slowest = min(slowest, math.hypot(*sim.base.twist.as_array()[:2]))
        else:
            moved_after += sim.base.distance - before
        assert sim.base.contacts == 0, f"contact at t={sim.time - t0:.1f} s"
    assert closest > 0.0, closest
    assert slowest < 0.1, f"it never slowed below {slowest:.2f} m/s with the person about"
    assert bot.explorer.replans > replans  # the path was planned again around/after it
    assert moved_after > 0.5, "it did not drive on once the person was gone"
