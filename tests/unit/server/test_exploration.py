"""The server's exploration algorithms on synthetic global maps: frontiers, their gain by
ray casting, and Burgard's coordinated assignment (two robots never hold the same goal)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from merge_server.exploration.assignment import assign, path_costs
from merge_server.exploration.frontiers import Frontier, find_frontiers, information_gain

RES = 0.1


def corridor() -> np.ndarray:
    """A 10 x 2 m known corridor in a 20 x 10 m unknown grid, open at both ends."""
    g = np.full((100, 200), -1, dtype=np.int8)
    g[40:60, 50:150] = 0
    g[39, 50:150] = g[60, 50:150] = 100
    return g


def test_the_corridor_has_two_frontiers_one_at_each_end() -> None:
    fs = find_frontiers(corridor(), RES, (0.0, 0.0))
    assert len(fs) == 2
    xs = sorted(f.x for f in fs)
    assert xs[0] == pytest.approx(5.05, abs=0.11) and xs[1] == pytest.approx(14.95, abs=0.11)
    assert all(f.gain > 5.0 and f.cells == 20 for f in fs)


def test_walls_block_the_gain() -> None:
    g = corridor()
    open_gain = information_gain(g, RES, (0.0, 0.0), 14.9, 5.0)
    g[30:70, 151] = 100  # a wall right after the east end
    assert information_gain(g, RES, (0.0, 0.0), 14.9, 5.0) < 0.2 * open_gain


def test_two_robots_never_hold_the_same_goal() -> None:
    g = corridor()
    fs = find_frontiers(g, RES, (0.0, 0.0))
    free = (g >= 0) & (g <= 45)
    # both robots stand near the west end: without coordination both would go west
    robots = {"r1": (6.0, 5.0), "r2": (6.5, 5.0)}
    costs = {
        rid: path_costs(free, RES, (0.0, 0.0), p, [(f.x, f.y) for f in fs])
        for rid, p in robots.items()
    }
    out = assign(fs, costs)
    assert sorted(a.robot_id for a in out) == ["r1", "r2"]
    assert out[0].goal != out[1].goal
    west = min(fs, key=lambda f: f.x)
    # the robot closest to the west end goes there, the other one east
    by = {a.robot_id: a.goal for a in out}
    assert by["r1"] == (west.x, west.y)


def test_close_frontiers_are_discounted_so_the_second_robot_goes_elsewhere() -> None:
    fs = [Frontier(0.0, 0.0, 10, 10.0), Frontier(0.5, 0.0, 10, 9.5), Frontier(8.0, 0.0, 10, 6.0)]
    costs = {"a": [1.0, 1.0, 8.0], "b": [1.0, 1.0, 8.0]}
    out = assign(fs, costs, cost_weight=0.1)
    goals = {a.goal for a in out}
    assert len(goals) == 2 and (8.0, 0.0) in goals
    # without the discount the second robot would take the neighbour of the first goal
    plain = assign(fs, costs, cost_weight=0.1, discount_radius=1e-9)
    assert {a.goal for a in plain} == {(0.0, 0.0), (0.5, 0.0)}


def test_a_frontier_is_discounted_by_what_the_first_goal_sees_not_by_its_distance() -> None:
    """Two frontiers 6 m apart that look into the same unknown hall (a 12 m lidar sees it
    from both) and one that opens onto a room of its own: the second robot goes to the
    room, though the hall's second frontier is farther than any discount radius."""
    g = np.full((100, 200), -1, dtype=np.int8)  # 20 x 10 m
    g[0:30, 20:180] = 0  # a known 3 m strip along the south, walls at its ends
    g[0:30, 19] = g[0:30, 180] = 100
    g[30, 20:180] = 100  # its north wall, with two doors into the hall and one into a room
    g[30, 45:55] = g[30, 105:115] = g[30, 165:175] = -1
    g[31:100, 150] = 100  # the room east of x = 15 m, walled off from the hall
    fs = find_frontiers(g, RES, (0.0, 0.0), sensor_range=12.0)
    assert len(fs) == 3 and all(f.view is not None for f in fs)
    west, middle, east = sorted(fs, key=lambda f: f.x)
    assert min(west.gain, middle.gain) > east.gain  # the hall looks bigger from either door
    assert middle.x - west.x > 5.0
    # the room's cells are never in a hall door's view: the wall stops the rays
    block_cols = np.concatenate([west.view, middle.view]) % (g.shape[1] // 5)  # type: ignore[list-item]
    assert block_cols.max() < 150 // 5  # 0.5 m blocks of 0.1 m cells
    costs = {"a": [1.0, 1.0, 1.0], "b": [1.0, 1.0, 1.0]}
    out = assign([west, middle, east], costs, cost_weight=0.1)
    assert {a.goal for a in out} == {(west.x, west.y), (east.x, east.y)} or {
        a.goal for a in out
    } == {(middle.x, middle.y), (east.x, east.y)}
    # the same frontiers without their views: the distance rule sends both into the hall
    blind = [Frontier(f.x, f.y, f.cells, f.gain) for f in (west, middle, east)]
    plain = {a.goal for a in assign(blind, costs, cost_weight=0.1)}
    assert (east.x, east.y) not in plain


def test_unreachable_frontiers_are_never_given_and_more_robots_than_frontiers_wait() -> None:
    fs = [Frontier(0.0, 0.0, 10, 10.0)]
    out = assign(fs, {"a": [math.inf], "b": [3.0], "c": [1.0]})
    assert [(a.robot_id, a.goal) for a in out] == [("c", (0.0, 0.0))]


def test_path_costs_go_around_walls() -> None:
    free = np.ones((50, 50), dtype=bool)
    free[0:45, 25] = False  # a wall with a gap at the top
    d = path_costs(free, RES, (0.0, 0.0), (1.0, 0.5), [(4.0, 0.5), (1.0, 4.0)], blocked=~free)
    assert d[0] > 2 * 3.0  # up to the gap and down again, not 3 m straight
    assert d[1] == pytest.approx(3.5, abs=0.5)


def test_the_coordinator_sends_distinct_goals_in_each_robots_own_frame() -> None:
    from merge_server.exploring import ExploreCoordinator, RobotPlace
    from merge_server.merging.se2 import Rigid2
    from protocol.grid import OccupancyGrid

    grid = OccupancyGrid(corridor(), RES, 0.0, 0.0)
    tf1, tf2 = Rigid2(6.0, 5.0, 0.0), Rigid2(6.5, 5.0, math.pi / 2)
    places = {
        "r1": RobotPlace(tf1, (6.0, 5.0)),
        "r2": RobotPlace(tf2, (6.5, 5.0)),
        "r3": RobotPlace(None, None),
    }
    co = ExploreCoordinator()
    co.order("start", ["r1", "r2", "r3"])
    out = {g.robot_id: g for g in co.update(0.0, 1.7e9, grid, places)}
    assert out["r3"].mode == "own"  # not placed: explores alone
    assert out["r1"].mode == out["r2"].mode == "goal"
    fleet = {
        rid: tuple(tf.apply(np.array([[out[rid].x, out[rid].y]]))[0])
        for rid, tf in (("r1", tf1), ("r2", tf2))
    }
    assert fleet["r1"] != fleet["r2"]
    fs = {(f.x, f.y) for f in find_frontiers(grid.data, RES, (0.0, 0.0))}
    for p in fleet.values():
        assert min(math.hypot(p[0] - x, p[1] - y) for x, y in fs) < 1e-6
    again = co.update(2.0, 1.7e9, grid, places)
    assert {g.seq for g in again} == {g.seq for g in out.values()}  # unchanged: same orders


def test_the_coordinator_is_done_when_no_frontier_is_left() -> None:
    from merge_server.exploring import ExploreCoordinator, RobotPlace
    from merge_server.merging.se2 import Rigid2
    from protocol.grid import OccupancyGrid

    g = corridor()
    g[40:60, 49] = g[40:60, 150] = 100  # close both ends
    grid = OccupancyGrid(g, RES, 0.0, 0.0)
    co = ExploreCoordinator(done_rounds=2)
    co.order("start", ["r1"])
    places = {"r1": RobotPlace(Rigid2(), (6.0, 5.0))}
    assert co.update(0.0, 1.0, grid, places) == [] and not co.done
    (stop,) = co.update(2.0, 1.0, grid, places)
    assert stop.mode == "stop" and co.done and co.counters()["explore_done"] == 1


def test_unreachable_frontiers_end_exploration_with_robots_finishing_alone() -> None:
    from merge_server.exploring import ExploreCoordinator, RobotPlace
    from merge_server.merging.se2 import Rigid2
    from protocol.grid import OccupancyGrid

    g = corridor()
    g[30:70, 100] = 100  # a wall across the corridor: the robot's half is closed off ...
    g[40:60, 49] = 100
    grid = OccupancyGrid(g, RES, 0.0, 0.0)  # ... the east end's frontier is out of reach
    co = ExploreCoordinator(done_rounds=2)
    co.order("start", ["r1"])
    places = {"r1": RobotPlace(Rigid2(), (6.0, 5.0))}
    assert co.update(0.0, 1.0, grid, places) == [] and co.frontiers == 1
    (order,) = co.update(2.0, 1.0, grid, places)
    assert order.mode == "own" and co.done


def test_a_committed_robot_keeps_its_frontier_and_the_others_are_discounted_around_it() -> None:
    fs = [Frontier(0.0, 0.0, 10, 10.0), Frontier(0.5, 0.0, 10, 9.5), Frontier(8.0, 0.0, 10, 3.0)]
    costs = {"a": [1.0, 1.0, 8.0], "b": [1.0, 1.0, 8.0]}
    # greedily a (first of the tie) takes the best close one and b goes far
    free = {a.robot_id: a.goal for a in assign(fs, costs, cost_weight=0.1)}
    assert free == {"a": (0.0, 0.0), "b": (8.0, 0.0)}
    # a keeps its old goal, the far one: b now gets the best close one
    kept = {a.robot_id: a.goal for a in assign(fs, costs, cost_weight=0.1, committed={"a": 2})}
    assert kept == {"a": (8.0, 0.0), "b": (0.0, 0.0)}
    # a frontier b cannot reach is not kept for it
    out = assign(fs, {"a": costs["a"], "b": [1.0, 1.0, math.inf]}, committed={"b": 2})
    assert all(a.goal != (8.0, 0.0) for a in out)
    with pytest.raises(ValueError, match="committed to frontier 5"):
        assign(fs, costs, committed={"a": 5})


def test_the_coordinator_keeps_a_goal_while_its_frontier_lives_and_reassigns_on_arrival() -> None:
    from merge_server.exploring import ExploreCoordinator, RobotPlace
    from merge_server.merging.se2 import Rigid2
    from protocol.grid import OccupancyGrid

    g = corridor()
    co = ExploreCoordinator()
    co.order("start", ["r1"])
    (first,) = co.update(
        0.0, 1.0, OccupancyGrid(g, RES, 0.0, 0.0), {"r1": RobotPlace(Rigid2(), (9.0, 5.0))}
    )
    assert first.mode == "goal"
    west = first.x < 10.0
    # the map grows at that end by 0.4 m: the frontier moves, the order does not
    if west:
        g[40:60, 46:50] = 0
    else:
        g[40:60, 150:154] = 0
    grid = OccupancyGrid(g, RES, 0.0, 0.0)
    (same,) = co.update(2.0, 1.0, grid, {"r1": RobotPlace(Rigid2(), (9.5, 5.0))})
    assert same.seq == first.seq and (same.x, same.y) == (first.x, first.y)
    assert co.reassigned == 1
    # there: a new order, on a frontier of the map as it is now
    (new,) = co.update(4.0, 1.0, grid, {"r1": RobotPlace(Rigid2(), (first.x, first.y))})
    assert new.seq > first.seq and co.reassigned == 2
    now = {(f.x, f.y) for f in find_frontiers(g, RES, (0.0, 0.0))}
    assert (new.x, new.y) in now and (first.x, first.y) not in now


def test_a_kept_goal_whose_robot_gets_no_closer_is_given_up_and_not_given_back() -> None:
    from merge_server.exploring import ExploreCoordinator, RobotPlace
    from merge_server.merging.se2 import Rigid2
    from protocol.grid import OccupancyGrid

    grid = OccupancyGrid(corridor(), RES, 0.0, 0.0)
    co = ExploreCoordinator(stall_s=10.0, stall_distance=0.5)
    co.order("start", ["r1"])
    here = {"r1": RobotPlace(Rigid2(), (9.0, 5.0))}
    (first,) = co.update(0.0, 1.0, grid, here)
    assert first.mode == "goal"
    # the robot drives toward it: the goal is kept however long that takes
    step = 1.0 if first.x > 10.0 else -1.0
    for k in range(1, 4):
        moving = {"r1": RobotPlace(Rigid2(), (9.0 + step * k, 5.0))}
        (same,) = co.update(6.0 * k, 1.0, grid, moving)
        assert same.seq == first.seq
    # then it stands still (its own map has no way there, or it gave the goal up itself)
    stuck = {"r1": RobotPlace(Rigid2(), (9.0 + step * 3, 5.0))}
    for t in (20.0, 24.0, 26.0):
        (same,) = co.update(t, 1.0, grid, stuck)
        assert same.seq == first.seq  # less than 10 s without getting closer
    (other,) = co.update(29.0, 1.0, grid, stuck)
    assert other.seq > first.seq and other.mode == "goal"
    assert abs(other.x - first.x) > 5.0  # the other end of the corridor
    assert co.given_up == 1 and co.counters()["explore_given_up"] == 1
    # the other end turns out closed: the given-up frontier, the only one left, does not
    # come back to this robot
    g = corridor()
    g[40:60, 150 if other.x > 10.0 else 49] = 100
    there = {"r1": RobotPlace(Rigid2(), (other.x, other.y))}
    assert co.update(31.0, 1.0, OccupancyGrid(g, RES, 0.0, 0.0), there) == []
    assert co.frontiers == 1


def test_the_coordinator_draws_free_where_the_project_does() -> None:
    """A cell 35 % likely occupied is not free (protocol.grid.FREE_MAX = 25): the corridor's
    doubtful east half is no free space to plan through, and its frontier lies where the
    free cells end, not at the far end of the doubtful ones."""
    from merge_server.exploring import ExploreCoordinator, RobotPlace
    from merge_server.merging.se2 import Rigid2
    from protocol.grid import FREE_MAX, OccupancyGrid

    g = corridor()
    g[40:60, 100:150] = 35
    assert FREE_MAX < 35
    co = ExploreCoordinator()
    co.order("start", ["r1", "r2"])
    places = {"r1": RobotPlace(Rigid2(), (7.0, 5.0)), "r2": RobotPlace(Rigid2(), (8.0, 5.0))}
    out = co.update(0.0, 1.0, OccupancyGrid(g, RES, 0.0, 0.0), places)
    xs = sorted(o.x for o in out if o.mode == "goal")
    assert len(xs) == 2
    assert xs[0] == pytest.approx(5.05, abs=0.11) and xs[1] == pytest.approx(9.95, abs=0.11)


def test_a_frontier_that_reveals_next_to_nothing_does_not_keep_exploration_going() -> None:
    """A hole of unknown cells in mapped space (a gap the lidar never filled) is a frontier,
    but a trip there would reveal less than ``min_gain``: exploration is done; without the
    floor (``min_gain=0``, the positive control) the robot is sent to the hole."""
    from merge_server.exploring import ExploreCoordinator, RobotPlace
    from merge_server.merging.se2 import Rigid2
    from protocol.grid import OccupancyGrid

    g = corridor()
    g[40:60, 49] = g[40:60, 150] = 100  # close both ends
    g[48:51, 120:123] = -1  # a 0.3 x 0.3 m hole of unknown in the mapped corridor
    grid = OccupancyGrid(g, RES, 0.0, 0.0)
    places = {"r1": RobotPlace(Rigid2(), (6.0, 5.0))}
    fs = find_frontiers(g, RES, (0.0, 0.0))
    assert len(fs) == 1 and fs[0].gain == pytest.approx(0.09, abs=0.02)

    chased = ExploreCoordinator(done_rounds=2, min_gain=0.0)
    chased.order("start", ["r1"])
    (goal,) = chased.update(0.0, 1.0, grid, places)
    assert goal.mode == "goal" and goal.x == pytest.approx(12.1, abs=0.3) and not chased.done

    floor = ExploreCoordinator(done_rounds=2, min_gain=0.5)
    floor.order("start", ["r1"])
    assert floor.update(0.0, 1.0, grid, places) == [] and floor.frontiers == 0
    (stop,) = floor.update(2.0, 1.0, grid, places)
    assert stop.mode == "stop" and floor.done
