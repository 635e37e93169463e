"""The log-odds grid: conversions, growth, ray updates and the bilinear map access."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.slam.grid import LogOddsGrid


def test_world_cell_round_trip() -> None:
    g = LogOddsGrid(0.05, 200, 120, (-3.2, 1.7))
    rng = np.random.default_rng(0)
    cols = rng.integers(0, 200, 500)
    rows = rng.integers(0, 120, 500)
    x, y = g.cell_to_world(cols, rows)
    c2, r2 = g.world_to_cell(x, y)
    assert np.array_equal(c2, cols) and np.array_equal(r2, rows)
    # any point maps to the cell whose square contains it
    px = rng.uniform(-3.2, -3.2 + 10.0, 500)
    py = rng.uniform(1.7, 1.7 + 6.0, 500)
    c, r = g.world_to_cell(px, py)
    cx, cy = g.cell_to_world(c, r)
    assert np.all(np.abs(px - cx) <= 0.025 + 1e-9) and np.all(np.abs(py - cy) <= 0.025 + 1e-9)
    assert g.contains(-3.2, 1.7) and not g.contains(-3.21, 1.7) and not g.contains(6.8, 2.0)


def test_pad_keeps_every_cell_at_its_world_position() -> None:
    g = LogOddsGrid(0.1, 30, 20, (0.0, 0.0))
    g.data[5, 7] = 1.5
    g.data[19, 29] = -0.7
    before = g.cell_to_world(7, 5), g.cell_to_world(29, 19)
    g.pad(4, 8, 2, 6)
    assert (g.width, g.height) == (36, 34)
    assert g.origin == pytest.approx((-0.4, -0.8))
    for (x, y), v in zip(before, (1.5, -0.7), strict=True):
        c, r = g.world_to_cell(float(x), float(y))
        assert g.data[int(r), int(c)] == pytest.approx(v)
    assert np.count_nonzero(g.data) == 2


def test_integrate_marks_free_and_occupied_once_per_scan() -> None:
    g = LogOddsGrid(0.1, 100, 100, (-5.0, -5.0))
    # 50 beams all ending on the same cell 2 m ahead: every crossed cell gets one miss,
    # the end cell one hit (not 50 of either)
    ex = np.full(50, 2.05)
    ey = np.full(50, 0.05)
    used = g.integrate((0.05, 0.05), ex, ey, miss=-0.4, hit=2.2, lo=-2.0, hi=3.5)
    assert used == 50
    c, r = g.world_to_cell(2.05, 0.05)
    assert g.data[int(r), int(c)] == pytest.approx(2.2)
    c0, r0 = g.world_to_cell(1.0, 0.05)
    assert g.data[int(r0), int(c0)] == pytest.approx(-0.4)
    assert np.count_nonzero(g.data > 0) == 1
    assert np.count_nonzero(g.data < 0) == 20  # the 20 cells from the sensor to the wall


def test_a_hit_wins_over_a_ray_crossing_it_in_the_same_scan() -> None:
    g = LogOddsGrid(0.1, 100, 100, (-5.0, -5.0))
    # beam A ends at 1 m; beam B passes through that cell to end at 3 m
    g.integrate((0.05, 0.05), np.array([1.05, 3.05]), np.array([0.05, 0.05]), -0.4, 2.2, -2, 3.5)
    c, r = g.world_to_cell(1.05, 0.05)
    assert g.data[int(r), int(c)] == pytest.approx(2.2)


def test_log_odds_are_clamped_on_both_sides() -> None:
    g = LogOddsGrid(0.1, 60, 60, (-3.0, -3.0))
    for _ in range(30):
        g.integrate((0.05, 0.05), np.array([2.05]), np.array([0.05]), -0.4, 2.2, -2.0, 3.5)
    assert float(g.data.max()) == pytest.approx(3.5)
    assert float(g.data.min()) == pytest.approx(-2.0)


def test_beams_ending_outside_are_dropped() -> None:
    g = LogOddsGrid(0.1, 20, 20, (0.0, 0.0))
    used = g.integrate((1.0, 1.0), np.array([1.5, 9.0]), np.array([1.0, 1.0]), -0.4, 2.2, -2, 3.5)
    assert used == 1
    assert np.count_nonzero(g.data > 0) == 1


def test_grazing_beams_do_not_erase_the_wall_they_run_along() -> None:
    """A wall mapped from straight on, then seen at 3-6 degrees from one end: without the
    grazing margin each beam runs inside the wall's cells before it ends and frees them."""

    def wall_cells_lost(grazing: float) -> int:
        g = LogOddsGrid(0.05, 400, 100, (-1.0, -2.5))
        for sx in np.arange(0.5, 18.0, 1.0):  # straight on: dense hits, no grazing
            wx = np.linspace(sx - 0.5, sx + 0.5, 40)
            g.integrate((sx, 0.5), wx, np.full(wx.size, 1.025), -0.4, 2.2, -2.0, 3.5)
        wall = g.data > 0
        xs = np.linspace(8.0, 17.0, 100)
        for _ in range(20):
            g.integrate((0.0, 0.1), xs, np.full(xs.size, 1.025), -0.4, 2.2, -2.0, 3.5, 0.0, grazing)
        return int(np.count_nonzero(wall & (g.data <= 0)))

    unprotected = wall_cells_lost(0.0)
    assert unprotected > 40
    assert wall_cells_lost(2.0) < unprotected // 5


def _bilinear_truth(p: np.ndarray, u: float, v: float) -> float:
    uc, vc = u - 0.5, v - 0.5
    x0, y0 = math.floor(uc), math.floor(vc)
    fx, fy = uc - x0, vc - y0
    return float(
        (1 - fy) * ((1 - fx) * p[y0, x0] + fx * p[y0, x0 + 1])
        + fy * ((1 - fx) * p[y0 + 1, x0] + fx * p[y0 + 1, x0 + 1])
    )


def test_sample_is_bilinear_with_the_exact_gradient() -> None:
    """The gradient must be the derivative of the interpolant (hector's shipped code swaps
    the weights; with them this finite-difference check fails)."""
    rng = np.random.default_rng(3)
    g = LogOddsGrid(0.05, 40, 30, (0.0, 0.0))
    g.data[:] = rng.normal(0.0, 2.0, g.data.shape).astype(np.float32)
    p = 1.0 / (1.0 + np.exp(-g.data.astype(np.float64)))
    uv = np.stack((rng.uniform(2, 37, 200), rng.uniform(2, 27, 200)))
    s = g.sample(uv.copy())
    h = 1e-6
    for i in range(uv.shape[1]):
        u, v = uv[0, i], uv[1, i]
        assert s.value[i] == pytest.approx(_bilinear_truth(p, u, v), abs=1e-6)
        du = (_bilinear_truth(p, u + h, v) - _bilinear_truth(p, u - h, v)) / (2 * h)
        dv = (_bilinear_truth(p, u, v + h) - _bilinear_truth(p, u, v - h)) / (2 * h)
        assert s.dx[i] == pytest.approx(du, abs=1e-4)
        assert s.dy[i] == pytest.approx(dv, abs=1e-4)


def test_sample_outside_reads_the_unknown_border() -> None:
    g = LogOddsGrid(0.05, 10, 10, (0.0, 0.0))
    s = g.sample(np.array([[-50.0, 500.0], [3.0, -7.0]]))
    assert np.allclose(s.value, 0.5) and np.allclose(s.dx, 0) and np.allclose(s.dy, 0)


def test_occupancy_export() -> None:
    g = LogOddsGrid(0.05, 3, 1, (0.0, 0.0))
    g.data[0] = [0.0, 3.5, -2.0]
    occ = g.occupancy()
    assert occ.dtype == np.int8
    assert occ.tolist() == [[-1, 97, 12]]
