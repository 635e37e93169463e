"""The map keeps its scale under range noise (issue 16) with ``tail_cells`` and
``match_occupied_only`` (opt-in): walls written from noisy scans stay where they are, and
scans from elsewhere match them at the true distances.

Without them (the defaults) a map written at the TRUE pose from ten noisy scans (the
simulated RPLIDAR's 1 % of range) makes scans from 0.5 m away match 0.6 % short of the
truth: the shrink of map and path the simulator benchmark shows.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from robot_agent.sim.raycast import RayCaster
from robot_agent.sim.world import World
from robot_agent.sim.worlds import bundled_world
from robot_agent.slam.config import SlamConfig
from robot_agent.slam.hector import HectorSlam
from robot_agent.slam.maps import MultiResolutionMap
from robot_agent.slam.matcher import match_levels

F64 = NDArray[np.float64]


def _fixed() -> SlamConfig:
    """The map update and matching that keep the scale (opt-in, see SlamConfig)."""
    return SlamConfig(tail_cells=3.0, match_occupied_only=True)


def _before() -> SlamConfig:
    """The default: as before the fix."""
    return SlamConfig()


def _noisy(r: F64, rng: np.random.Generator) -> F64:
    """The simulated A1's range noise: 5 mm + 1 % of the range (1 sigma)."""
    return r + rng.normal(0.0, 1.0, r.shape) * np.hypot(0.005, 0.01 * r)


def _scan(
    caster: RayCaster, pose: tuple[float, float, float], rng: np.random.Generator
) -> tuple[F64, F64]:
    a = (np.arange(360) + rng.random()) * (2.0 * math.pi / 360)
    r = caster.cast(pose[0], pose[1], pose[2] + a, 12.0)
    ok = np.isfinite(r)
    return a[ok], _noisy(r[ok], rng)


def _matched_scale(config: SlamConfig, seed: int) -> float:
    """Ten noisy scans written at one true pose; noisy scans from true poses 0.5 m
    around it matched (from the true pose) on the finest level: the least-squares
    scale of the matched displacements against the true ones."""
    world = World.from_map(bundled_world("small_house"))
    caster = RayCaster(world)
    rng = np.random.default_rng(seed)
    x0, y0, th0 = world.random_pose(rng, 1.0)
    m = MultiResolutionMap(config, (x0, y0))
    for _ in range(10):
        a, r = _scan(caster, (x0, y0, th0), rng)
        m.integrate((x0, y0), x0 + r * np.cos(th0 + a), y0 + r * np.sin(th0 + a))
    steps = HectorSlam(config)._steps  # the local SLAM's own schedule per level
    num = den = 0.0
    for k in range(24):
        ang = 2.0 * math.pi * k / 24
        dx, dy = 0.5 * math.cos(ang), 0.5 * math.sin(ang)
        if world.clearance_at(x0 + dx, y0 + dy) < 0.2:
            continue
        pose = (x0 + dx, y0 + dy, th0 + float(rng.normal(0.0, 0.05)))
        a, r = _scan(caster, pose, rng)
        pts = np.vstack((r * np.cos(a), r * np.sin(a)))
        got, _ = match_levels(
            m.levels, pts, pose, steps, coarsest=0, occupied_only=config.match_occupied_only
        )
        num += (got.pose[0] - x0) * dx + (got.pose[1] - y0) * dy
        den += dx * dx + dy * dy
    assert den > 0.0
    return num / den


def test_scans_from_elsewhere_match_a_noisy_map_at_its_true_scale() -> None:
    scales = [_matched_scale(_fixed(), seed) for seed in (1, 2, 3)]
    assert float(np.median(scales)) == pytest.approx(1.0, abs=0.003), scales


def test_without_the_fix_the_same_map_matches_short() -> None:
    # the positive control: the test above can fail, and fails for the known reason
    scales = [_matched_scale(_before(), seed) for seed in (1, 2, 3)]
    assert float(np.median(scales)) < 0.997, scales


def _wall_map(config: SlamConfig, scans: int, distance: float) -> MultiResolutionMap:
    """A straight wall at x = ``distance`` seen head-on from the origin, ``scans`` times."""
    rng = np.random.default_rng(7)
    m = MultiResolutionMap(config, (0.0, 0.0))
    a = np.radians(np.linspace(-25.0, 25.0, 51))
    for _ in range(scans):
        r = _noisy(distance / np.cos(a), rng)
        m.integrate((0.0, 0.0), r * np.cos(a), r * np.sin(a))
    return m


def _wall_offset(m: MultiResolutionMap, distance: float) -> float:
    """Where the map puts the wall (m beyond the true surface): the centroid of the
    occupancy above 0.5 over the rows the head-on beams cross."""
    g = m.finest
    _, rows = g.world_to_cell(np.zeros(21), np.linspace(-1.0, 1.0, 21))
    w = np.maximum(1.0 / (1.0 + np.exp(-g.data[rows])) - 0.5, 0.0)
    xs, _ = g.cell_to_world(np.arange(g.width), 0)
    return float((w * xs).sum() / w.sum()) - distance


def test_a_wall_seen_many_times_does_not_grow_backwards_with_the_noise() -> None:
    # sigma is 6 cm at 6 m: end points scatter over a cell or two either side
    fixed = _wall_offset(_wall_map(_fixed(), 100, 6.0), 6.0)
    before = _wall_offset(_wall_map(_before(), 100, 6.0), 6.0)
    assert abs(fixed) < 0.008, fixed
    assert before > 0.01, before  # the positive control: it grew backwards by the noise
