from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from protocol.errors import DecodeError
from protocol.grid import OccupancyGrid
from protocol.mapfile import read_map
from robot_agent.errors import WorldError
from robot_agent.sim.world import World
from tests.unit.sim.worlds import BOOKSTORE, room


def test_real_map_walls_are_the_occupied_cells_and_free_the_free_ones() -> None:
    w = World.from_map(BOOKSTORE)
    g = read_map(BOOKSTORE)
    assert w.name == "map" and w.shape == (384, 384)
    assert np.array_equal(w.walls, g.data == 100)
    assert np.array_equal(w.free, g.data == 0)
    # unknown cells are neither by default, and walls when asked
    unknown = g.data == -1
    assert not (w.walls & unknown).any() and not (w.free & unknown).any()
    closed = World.from_map(BOOKSTORE, unknown_is_wall=True)
    assert np.array_equal(closed.walls, (g.data == 100) | unknown)
    assert w.free_area == pytest.approx(float((g.data == 0).sum()) * 0.05**2)


def test_bad_maps_and_thresholds_are_named(tmp_path: Path) -> None:
    with pytest.raises(DecodeError, match=r"nowhere\.yaml"):
        World.from_map(tmp_path / "nowhere.yaml")
    g = OccupancyGrid(np.full((4, 4), 100, dtype=np.int8), 0.1)
    with pytest.raises(WorldError, match="no free cells"):
        World.from_grid(g, name="solid")
    with pytest.raises(WorldError, match="free_threshold"):
        World.from_grid(g, free_threshold=70, wall_threshold=60)


def test_clearance_is_exact_along_straight_walls() -> None:
    w = room(block=False)
    # distance to the left wall's face at x = 0.05, for points well inside the room
    for x in (0.2, 0.33, 0.71, 1.0):
        assert w.clearance(x, 2.0) == pytest.approx(x - 0.05, abs=1e-9)
        assert w.clearance_at(x, 2.0) == pytest.approx(x - 0.05, abs=1e-9)
    assert w.clearance(0.02, 2.0) == 0.0  # inside the wall
    assert w.clearance(-1.0, 2.0) == 0.0  # outside the grid
    rng = np.random.default_rng(3)
    xs, ys = rng.uniform(-0.5, 6.5, 500), rng.uniform(-0.5, 4.5, 500)
    vec = w.clearance(xs, ys)
    one = np.array([w.clearance_at(float(a), float(b)) for a, b in zip(xs, ys, strict=True)])
    assert np.allclose(vec, one)


def test_samples_are_free_with_clearance_and_poses_are_checked() -> None:
    w = World.from_map(BOOKSTORE)
    rng = np.random.default_rng(0)
    xs, ys = w.sample_free(rng, 300, 0.4)
    assert w.is_free(xs, ys).all()
    assert (w.clearance(xs, ys) >= 0.4 - 0.05).all()
    x, y, th = w.random_pose(rng, 0.3)
    assert -math.pi <= th <= math.pi and bool(w.is_free(x, y))
    with pytest.raises(WorldError, match=r"radius 0\.15 m at \(1\.00, 0\.00\)"):
        room().check_pose((1.0, 0.0, 0.0), 0.15)
    with pytest.raises(WorldError, match=r"no free cell has 9\.00 m"):
        w.sample_free(rng, 1, 9.0)


def test_rotated_origin_round_trips() -> None:
    w = room(origin=(2.0, -1.0, math.pi / 2))
    u, v = w.to_cells(np.array([2.0, 1.0]), np.array([-1.0, 0.5]))
    assert np.allclose([u[0], v[0]], [0.0, 0.0])
    x, y = w.from_cells(u, v)
    assert np.allclose(x, [2.0, 1.0]) and np.allclose(y, [-1.0, 0.5])
    # the room's free interior point (1, 2) in lattice metres sits at (0, 0) + R(90°)(1, 2)
    assert bool(w.is_free(2.0 - 2.0, -1.0 + 1.0))
    xmin, ymin, xmax, ymax = w.bounds()
    assert (xmin, ymin, xmax, ymax) == pytest.approx((-2.0, -1.0, 2.0, 5.0))
