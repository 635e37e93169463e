from __future__ import annotations

import math

import numpy as np
import pytest

import robot_agent.sim.raycast as raycast
from robot_agent.sim.raycast import RayCaster, march_one
from robot_agent.sim.world import World
from tests.unit.sim.worlds import BOOKSTORE, room


def test_hand_computed_ranges_in_a_room_with_a_block() -> None:
    rc = RayCaster(room())
    # from (1, 2): walls' faces at x = 0.05, x = 5.95, y = 0.05, y = 3.95; the block's
    # left face at x = 3.0 (y in [1.5, 2.5))
    cases = {
        0.0: 2.0,  # straight into the block
        math.pi: 0.95,
        math.pi / 2: 1.95,
        -math.pi / 2: 1.95,
        math.pi / 4: 1.95 * math.sqrt(2),  # top wall at x = 2.95, just left of the block
        -0.2: 2.0 / math.cos(0.2),  # the block's face, off axis
        math.atan2(1.0, 2.0): math.hypot(3.9, 1.95),  # over the block to the top wall
    }
    angles = np.array(list(cases))
    got = rc.cast(1.0, 2.0, angles, 12.0)
    assert got == pytest.approx(np.array(list(cases.values())), abs=1e-9)


def test_range_limits_origins_in_walls_and_outside_the_grid() -> None:
    rc = RayCaster(room())
    assert rc.cast(1.0, 2.0, 0.0, 1.5) == np.inf  # the block is 2 m away
    assert rc.cast(1.0, 2.0, 0.0, 2.0 + 1e-6) == pytest.approx(2.0)
    assert rc.cast(3.2, 2.0, 1.0, 12.0) == 0.0  # inside the block
    assert rc.cast(-1.0, 2.0, 0.0, 12.0) == pytest.approx(1.0)  # enters the grid at x = 0
    assert rc.cast(-1.0, 2.0, math.pi, 12.0) == np.inf  # points away from the grid
    open_room = World.from_walls(np.zeros((10, 10), dtype=bool), 0.1)
    assert RayCaster(open_room).cast(0.5, 0.5, [0.0, 2.0], 12.0).tolist() == [np.inf] * 2


def test_broadcasting_and_shapes() -> None:
    rc = RayCaster(room())
    xs = np.array([[1.0, 1.0], [2.0, 2.0]])
    got = rc.cast(xs, 2.0, np.array([0.0, math.pi]), 12.0)
    assert got.shape == (2, 2)
    assert got == pytest.approx(np.array([[2.0, 0.95], [1.0, 1.95]]))


def test_a_rotated_map_casts_like_the_unrotated_one() -> None:
    yaw = 0.7
    plain, turned = RayCaster(room()), RayCaster(room(origin=(1.5, -2.0, yaw)))
    rng = np.random.default_rng(5)
    px, py = rng.uniform(0.2, 5.8, 200), rng.uniform(0.2, 3.8, 200)
    ang = rng.uniform(-math.pi, math.pi, 200)
    c, s = math.cos(yaw), math.sin(yaw)
    wx, wy = 1.5 + c * px - s * py, -2.0 + s * px + c * py
    assert turned.cast(wx, wy, ang + yaw, 12.0) == pytest.approx(plain.cast(px, py, ang, 12.0))


def _fine_reference(world: World, x: float, y: float, a: float, max_range: float) -> float:
    """First sample inside a wall when marching at 1/200 cell (vectorised, slow but sure)."""
    u, v = world.to_cells(x, y)
    s = np.arange(0.0, max_range / world.resolution, 0.005)
    cu = np.floor(float(u) + s * math.cos(a)).astype(np.int64)
    cv = np.floor(float(v) + s * math.sin(a)).astype(np.int64)
    h, w = world.shape
    inside = (cu >= 0) & (cu < w) & (cv >= 0) & (cv < h)
    stop = np.ones(s.size, dtype=bool)
    stop[inside] = world.walls[cv[inside], cu[inside]]
    k = int(np.argmax(stop))
    if not stop[k] or not inside[k]:
        return math.inf
    return float(s[k]) * world.resolution


def test_exact_against_a_fine_march_on_a_real_map() -> None:
    w = World.from_map(BOOKSTORE)
    rc = RayCaster(w)
    rng = np.random.default_rng(11)
    xs, ys = w.sample_free(rng, 40, 0.2)
    ang = rng.uniform(-math.pi, math.pi, (40, 6))
    got = rc.cast(xs[:, None], ys[:, None], ang, 6.0)
    ref = np.array(
        [[_fine_reference(w, xs[i], ys[i], ang[i, j], 6.0) for j in range(6)] for i in range(40)]
    )
    big = 1e9  # stands for "no return" so differences stay finite
    r, g = np.where(np.isfinite(ref), ref, big), np.where(np.isfinite(got), got, big)
    agree = np.abs(r - g) < 0.5e-3
    assert agree.mean() >= 0.97
    # where they disagree, the exact caster found a wall corner the march stepped over
    assert np.all(g[~agree] < r[~agree])


def test_batched_and_one_shot_tail_agree_with_the_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    w = World.from_map(BOOKSTORE)
    rng = np.random.default_rng(2)
    xs, ys = w.sample_free(rng, 12, 0.2)
    ang = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    rc = RayCaster(w)
    batched = rc.cast(np.repeat(xs, 360), np.repeat(ys, 360), np.tile(ang, 12), 12.0)
    single = np.concatenate([rc.cast(x, y, ang, 12.0) for x, y in zip(xs, ys, strict=True)])
    monkeypatch.setattr(raycast, "_TAIL", 0)  # the loop finishes every beam itself
    loop_only = rc.cast(np.repeat(xs, 360), np.repeat(ys, 360), np.tile(ang, 12), 12.0)
    monkeypatch.setattr(raycast, "_TAIL", 10**9)  # every beam through the one-shot traversal
    tail_only = rc.cast(np.repeat(xs, 360), np.repeat(ys, 360), np.tile(ang, 12), 12.0)
    for other in (single, loop_only, tail_only):
        assert np.array_equal(np.isfinite(batched), np.isfinite(other))
        fin = np.isfinite(batched)
        assert np.allclose(batched[fin], other[fin], atol=1e-9)
    assert np.isfinite(batched).mean() > 0.9


def test_the_naive_baseline_measures_the_same_walls() -> None:
    w = room()
    assert march_one(w, 1.0, 2.0, 0.0, 12.0) == pytest.approx(2.0, abs=0.005)
    assert march_one(w, 1.0, 2.0, 0.0, 1.0) == math.inf
