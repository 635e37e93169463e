"""Each robot's territory (what rays from its positions reach on the global map) and the
assignment rule built on it: a path through space only the other robots have seen costs
more, so a frontier at the edge of one robot's part goes to that robot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from merge_server.exploration.assignment import assign, path_costs
from merge_server.exploration.frontiers import find_frontiers
from merge_server.exploration.territory import Territory
from merge_server.exploring import ExploreCoordinator, RobotPlace
from merge_server.merging.se2 import Rigid2
from protocol.grid import OccupancyGrid

RES = 0.1


def corridor() -> np.ndarray:
    """A 10 x 2 m known corridor (x 5..15 m, y 4..6 m) in a 20 x 10 m unknown grid, open
    at both ends."""
    g = np.full((100, 200), -1, dtype=np.int8)
    g[40:60, 50:150] = 0
    g[39, 50:150] = g[60, 50:150] = 100
    return g


def test_a_territory_is_what_rays_reach_and_it_stays_put_when_the_map_grows() -> None:
    g = np.zeros((60, 100), dtype=np.int8)  # 10 x 6 m, all free ...
    g[:, 50] = 100  # ... split by a wall at x = 5 m
    t = Territory(cell=0.2, sensor_range=4.0)
    t.observe("r1", g >= 65, RES, (0.0, 0.0), (2.5, 3.0))
    m = t.mask("r1", g.shape, (0.0, 0.0), RES)
    assert m[30, 25] and m[30, 45] and m[5, 25]  # around the robot, in its room
    assert not m[30, 55:].any()  # behind the wall
    assert not t.mask("r2", g.shape, (0.0, 0.0), RES).any()  # a robot never observed
    assert t.robots() == ["r1"] and t.blocks("r1") > 100
    # the global map grew by 2 m on the west: the same places, on the new lattice
    m2 = t.mask("r1", (60, 120), (-2.0, 0.0), RES)
    assert np.array_equal(m2[:, 20:], m)
    assert not m2[:, :20].any()  # the new strip was never seen from (2.5, 3)
    with pytest.raises(ValueError, match="cell > 0"):
        Territory(cell=0.0)


def test_a_metre_outside_the_robots_territory_costs_one_plus_the_foreign_cost() -> None:
    g = corridor()
    free = (g >= 0) & (g <= 25)
    own = np.zeros_like(free)
    own[:, :100] = True  # the robot has seen x < 10 m
    (plain,) = path_costs(free, RES, (0.0, 0.0), (7.0, 5.0), [(13.0, 5.0)], blocked=g >= 65)
    (dear,) = path_costs(
        free, RES, (0.0, 0.0), (7.0, 5.0), [(13.0, 5.0)], blocked=g >= 65, own=own, foreign_cost=2.0
    )
    assert plain == pytest.approx(6.0, abs=0.3)
    assert dear - plain == pytest.approx(2.0 * 3.0, abs=0.6)  # the 3 m east of x = 10 m at 3x
    with pytest.raises(ValueError, match="own is"):
        path_costs(free, RES, (0.0, 0.0), (7.0, 5.0), [(13.0, 5.0)], own=own[:10], foreign_cost=1)


def test_robots_that_crossed_each_other_go_back_to_the_frontiers_of_their_own_parts() -> None:
    """r1 mapped the west half and r2 the east half; they meet in the middle and have just
    passed each other. The nearest frontier of each is at the end of the other's part:
    plain path costs send each robot through all the other saw; with territories each
    goes back to the frontier at the end of its own part."""
    g = corridor()
    free = (g >= 0) & (g <= 25)
    west = np.zeros_like(free)
    west[:, :100] = True
    parts = {"r1": west, "r2": ~west}
    robots = {"r1": (10.6, 5.0), "r2": (9.4, 5.0)}
    fs = find_frontiers(g, RES, (0.0, 0.0))
    points = [(f.x, f.y) for f in fs]
    west_end = min(points)

    def goals(foreign_cost: float) -> dict[str, tuple[float, float]]:
        costs = {
            rid: path_costs(
                free,
                RES,
                (0.0, 0.0),
                p,
                points,
                blocked=g >= 65,
                own=parts[rid],
                foreign_cost=foreign_cost,
            )
            for rid, p in robots.items()
        }
        return {a.robot_id: a.goal for a in assign(fs, costs)}

    plain = goals(0.0)
    assert plain["r2"] == west_end and plain["r1"] != west_end
    parted = goals(1.0)
    assert parted["r1"] == west_end and parted["r2"] != west_end


def test_the_coordinator_keeps_each_robot_in_the_part_it_mapped() -> None:
    """The coordinator builds the territories itself, round by round, from where the robots
    were: r1 came along the corridor from the west, r2 from the east; they have crossed
    in the middle (the same situation as above, on the coordinator's own observations)."""
    g = corridor()
    grid = OccupancyGrid(g, RES, 0.0, 0.0)
    west_end = min((f.x, f.y) for f in find_frontiers(g, RES, (0.0, 0.0)))

    def run(foreign_cost: float) -> dict[str, tuple[float, float]]:
        co = ExploreCoordinator(sensor_range=2.5, foreign_cost=foreign_cost, arrive_radius=0.1)
        co.order("start", ["r1", "r2"])
        t = 0.0
        for x1, x2 in ((6.0, 14.0), (7.5, 12.5), (9.0, 11.0), (10.6, 9.4)):
            places = {
                "r1": RobotPlace(Rigid2(), (x1, 5.0)),
                "r2": RobotPlace(Rigid2(), (x2, 5.0)),
            }
            for rid in ("r1", "r2"):
                co.goals.pop(rid, None)  # every round a fresh choice (as after an arrival)
            co.update(t, t, grid, places)
            t += co.period_s
        return dict(co.goals)

    assert run(0.0)["r2"] == west_end  # the nearest: through all r1 mapped
    parted = run(1.0)
    assert parted["r1"] == west_end and math.dist(parted["r2"], west_end) > 5.0
