from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from robot_agent.errors import PlanningError, Unreachable
from robot_agent.nav.planner import GridPlanner
from robot_agent.sim.world import World
from tests.unit.sim.worlds import BOOKSTORE, room, two_rooms


def _clear_along(planner: GridPlanner, path: np.ndarray, radius: float) -> float:
    """Smallest clearance along the path, sampled every centimetre."""
    world = planner.world
    worst = math.inf
    for a, b in itertools.pairwise(path):
        n = max(2, int(np.hypot(*(b - a)) / 0.01))
        f = np.linspace(0, 1, n)
        worst = min(
            worst, float(world.clearance(a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])).min())
        )
    return worst


def test_the_path_goes_around_the_wall_through_the_door() -> None:
    p = GridPlanner(two_rooms(), robot_radius=0.15)
    start, goal = (1.0, 3.5), (7.0, 3.5)
    path = p.plan(start, goal)
    assert tuple(path[0]) == start and tuple(path[-1]) == goal
    # it crosses the dividing wall (x in [4.0, 4.1)) only inside the door (y in [1.5, 2.5))
    crossings = [(a, b) for a, b in itertools.pairwise(path) if a[0] < 4.05 <= b[0]]
    assert len(crossings) == 1
    ((a, b),) = crossings
    y_cross = a[1] + (4.05 - a[0]) * (b[1] - a[1]) / (b[0] - a[0])
    assert 1.5 + 0.25 - 0.1 <= y_cross <= 2.5 - 0.25 + 0.1
    # near-shortest: tangents to the door's wall corners inflated by 0.25 m, plus the wall's
    # thickness, is a lower bound of 6.31 m (the arcs around the corners add ~0.2 m)
    lower = math.sqrt(10 - 0.25**2) + 0.1 + math.sqrt(2.9**2 + 1 - 0.25**2)
    assert lower - 0.1 <= p.path_length(path) <= lower + 0.4
    assert _clear_along(p, path, 0.15) >= 0.15 + 0.1 - 0.08
    assert p.path_length(path) > math.dist(start, goal)


def test_unreachable_goals_are_reported_without_a_search() -> None:
    p = GridPlanner(two_rooms(door=False), robot_radius=0.15)
    assert not p.reachable((1.0, 2.0), (7.0, 2.0))
    with pytest.raises(Unreachable, match=r"\(7\.00, 2\.00\) cannot be reached"):
        p.plan((1.0, 2.0), (7.0, 2.0))
    assert p.reachable((1.0, 2.0), (3.0, 1.0))


def test_points_in_walls_are_snapped_or_refused() -> None:
    p = GridPlanner(room(), robot_radius=0.15, snap=0.3)
    # 0.12 m from the left wall: too close to plan from, close enough to snap away
    path = p.plan((0.17, 2.0), (2.0, 2.0))
    assert tuple(path[0]) == (0.17, 2.0) and path[1][0] >= 0.3 - 0.05
    with pytest.raises(PlanningError, match=r"goal \(3\.25, 2\.00\) is not within 0\.30 m"):
        p.plan((1.0, 2.0), (3.25, 2.0))  # the middle of the block


def test_paths_on_a_real_map_keep_their_clearance() -> None:
    w = World.from_map(BOOKSTORE)
    p = GridPlanner(w, robot_radius=0.15)
    rng = np.random.default_rng(4)
    xs, ys = w.sample_free(rng, 12, 0.4)
    planned = 0
    for i in range(0, 12, 2):
        try:
            path = p.plan((xs[i], ys[i]), (xs[i + 1], ys[i + 1]))
        except Unreachable:
            continue
        planned += 1
        assert _clear_along(p, path[1:-1] if len(path) > 3 else path, 0.15) >= 0.15
        assert len(path) <= 40  # string pulling leaves a few waypoints, not every cell
    assert planned >= 4
