"""Gauss-Newton matching recovers known SE(2) offsets, up to the edge of its basin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleetmap.devtools.synthetic.slam_world import lidar_scan, office
from protocol.se2 import transform_points
from robot_agent.slam.config import SlamConfig
from robot_agent.slam.maps import MultiResolutionMap
from robot_agent.slam.matcher import Steps, match_level, match_levels
from robot_agent.slam.scan import scan_points

TRUE = (1.2, 0.8, 0.4)
STEPS = [
    Steps(12 if i == 0 else 8, 0.05 * 0.05 * 2**i, 1e-3 * 2**i, 0.1 * 2**i, 0.2) for i in range(3)
]


@pytest.fixture(scope="module")
def office_map() -> MultiResolutionMap:
    cfg = SlamConfig()
    walls = office()
    m = MultiResolutionMap(cfg, (0.0, 0.0))
    rng = np.random.default_rng(0)
    for pose in [(0, 0, 0), (1, 0.5, 0.5), (2, 1.6, 1.2), (-1, -1, -2.0), (4, 1.6, 0.0)]:
        s = lidar_scan(walls, pose, noise=0.005, rng=rng)
        p = scan_points(s, 0.15, 12.0, (0.0, 0.0, 0.0))
        ex, ey = transform_points(pose, p.x, p.y)
        m.integrate((pose[0], pose[1]), ex, ey)
    return m


@pytest.fixture(scope="module")
def points() -> np.ndarray:
    s = lidar_scan(office(), TRUE, noise=0.005, rng=np.random.default_rng(1))
    return scan_points(s, 0.15, 12.0, (0.0, 0.0, 0.0)).xy


# a 5 cm grid holds a wall to within half a cell: that is the matcher's accuracy floor
TOL = 0.025


def _error(pose: tuple[float, float, float]) -> tuple[float, float]:
    return math.hypot(pose[0] - TRUE[0], pose[1] - TRUE[1]), abs(
        math.remainder(pose[2] - TRUE[2], math.tau)
    )


@pytest.mark.parametrize("dist", [0.05, 0.2, 0.5])
@pytest.mark.parametrize("direction", range(8))
def test_recovers_translation_offsets(
    office_map: MultiResolutionMap, points: np.ndarray, dist: float, direction: int
) -> None:
    a = direction * math.pi / 4
    start = (TRUE[0] + dist * math.cos(a), TRUE[1] + dist * math.sin(a), TRUE[2])
    result, iterations = match_levels(office_map.levels, points, start, STEPS)
    dxy, dth = _error(result.pose)
    assert dxy < TOL and dth < 0.005
    assert result.converged and iterations <= 40


@pytest.mark.parametrize("dth", [-0.25, -0.1, 0.1, 0.25])
def test_recovers_rotation_offsets_up_to_the_basin_edge(
    office_map: MultiResolutionMap, points: np.ndarray, dth: float
) -> None:
    start = (TRUE[0] + 0.1, TRUE[1] - 0.1, TRUE[2] + dth)
    result, _ = match_levels(office_map.levels, points, start, STEPS)
    dxy, e = _error(result.pose)
    assert dxy < TOL and e < 0.005


def test_beyond_the_basin_gauss_newton_alone_fails(
    office_map: MultiResolutionMap, points: np.ndarray
) -> None:
    """What the recovery search is for: half a radian is outside the basin."""
    result, _ = match_levels(office_map.levels, points, (TRUE[0], TRUE[1], TRUE[2] + 0.5), STEPS)
    assert _error(result.pose)[1] > 0.05


def test_the_finest_level_alone_has_a_small_basin(
    office_map: MultiResolutionMap, points: np.ndarray
) -> None:
    """Coarse to fine is what widens the basin: 0.5 m is lost on the 5 cm level alone."""
    start = (TRUE[0] + 0.5, TRUE[1], TRUE[2])
    fine = match_level(office_map.levels[0], points, start, STEPS[0])
    multi, _ = match_levels(office_map.levels, points, start, STEPS)
    assert _error(fine.pose)[0] > 0.1
    assert _error(multi.pose)[0] < TOL


def test_iteration_budget_and_convergence_test(
    office_map: MultiResolutionMap, points: np.ndarray
) -> None:
    start = (TRUE[0] + 0.03, TRUE[1], TRUE[2])
    one = match_level(office_map.levels[0], points, start, Steps(1, 1e-9, 1e-9, 0.1, 0.2))
    assert one.iterations == 1 and not one.converged
    free = match_level(office_map.levels[0], points, start, Steps(50, 0.0025, 1e-3, 0.1, 0.2))
    assert free.converged and free.iterations < 50
    assert math.dist(free.pose[:2], one.pose[:2]) > 0.0025  # one step was not enough
