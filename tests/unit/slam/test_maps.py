"""The multi-resolution map: aligned levels, and growth that keeps what was mapped."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.slam.config import SlamConfig
from robot_agent.slam.maps import MultiResolutionMap


def _beams(cx: float, cy: float, r: float, n: int = 90) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return cx + r * np.cos(a), cy + r * np.sin(a)


def test_levels_share_the_origin_and_nest() -> None:
    m = MultiResolutionMap(SlamConfig(resolution=0.05, levels=3, initial_size=10.0), (1.3, -0.7))
    g0, g1, g2 = m.levels
    assert g0.origin == g1.origin == g2.origin
    assert (g1.width * 2, g2.width * 4) == (g0.width, g0.width)
    assert (g1.resolution, g2.resolution) == pytest.approx((0.1, 0.2))
    assert g0.contains(1.3, -0.7)


def test_growth_keeps_the_map() -> None:
    cfg = SlamConfig(initial_size=8.0, grow_step=4.0)
    m = MultiResolutionMap(cfg, (0.0, 0.0))
    ex, ey = _beams(0.0, 0.0, 2.0)
    m.integrate((0.0, 0.0), ex, ey)
    before = [level.occupancy() for level in m.levels]
    world = [level.cell_to_world(*np.nonzero(level.data > 0)[::-1]) for level in m.levels]
    # a scan far outside on two sides: the map grows instead of dropping the beams
    fx, fy = _beams(-9.0, 7.5, 1.5)
    used = m.integrate((-9.0, 7.5), fx, fy)
    assert used == fx.size
    assert m.grown >= 1
    for level, occ_before, (wx, wy) in zip(m.levels, before, world, strict=True):
        c, r = level.world_to_cell(wx, wy)
        assert np.all(level.data[r, c] > 0)  # every old hit is still where it was
        assert np.count_nonzero(level.occupancy() >= 0) > np.count_nonzero(occ_before >= 0)
    g0 = m.levels[0]
    assert all(level.origin == g0.origin for level in m.levels)
    assert g0.width == 2 * m.levels[1].width == 4 * m.levels[2].width
    assert g0.contains(-9.0, 7.5)


def test_growth_stops_at_max_size() -> None:
    cfg = SlamConfig(initial_size=8.0, grow_step=4.0, max_size=12.0)
    m = MultiResolutionMap(cfg, (0.0, 0.0))
    fits = m.ensure_contains(-30.0, -1.0, 1.0, 1.0)
    assert not fits
    assert m.size[0] <= 12.0 + 1e-9
    ex, ey = np.array([1.0, -40.0]), np.array([0.0, 0.0])
    assert m.integrate((0.0, 0.0), ex, ey) == 1  # the beam beyond the limit is dropped
