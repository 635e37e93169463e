"""Degenerate geometry (a corridor) is detected from the Hessian and reported."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleetmap.devtools.synthetic.slam_world import corridor, lidar_scan, office
from robot_agent.slam.config import SlamConfig
from robot_agent.slam.hector import HectorSlam
from robot_agent.slam.quality import covariance, degeneracy


def _two_scans(walls: np.ndarray) -> tuple[HectorSlam, object]:
    slam = HectorSlam(SlamConfig())
    rng = np.random.default_rng(0)
    slam.update(lidar_scan(walls, (0.0, 0.0, 0.0), noise=0.005, rng=rng, stamp=0.0))
    res = slam.update(lidar_scan(walls, (0.05, 0.0, 0.0), noise=0.005, rng=rng, stamp=0.2))
    return slam, res


def test_a_long_corridor_is_flagged_degenerate_along_its_axis() -> None:
    _, res = _two_scans(corridor(length=60.0, width=2.0))
    assert res.degenerate
    ax, ay = res.degenerate_axis
    assert abs(ax) > 0.99 and abs(ay) < 0.1  # weak along x, the corridor's axis
    assert res.information_ratio < 0.04
    # the covariance is honest: large along the corridor, small across
    assert res.covariance[0, 0] > 100 * res.covariance[1, 1]


def test_an_office_is_not_degenerate() -> None:
    _, res = _two_scans(office())
    assert not res.degenerate
    assert res.information_ratio > 0.1
    assert math.sqrt(res.covariance[0, 0]) < 0.02 and math.sqrt(res.covariance[1, 1]) < 0.02


def test_covariance_is_sigma2_h_inverse_in_metres() -> None:
    h = np.diag([400.0, 100.0, 50.0])
    cov = covariance(h, 0.04, None)
    assert np.allclose(np.diag(cov), [0.04 / 400, 0.04 / 100, 0.04 / 50])
    d = degeneracy(np.diag([100.0, 1.0, 10.0]), 0.04)
    assert d.degenerate and abs(d.axis[1]) == 1.0


def test_in_a_corridor_the_pose_follows_odometry_not_the_map_pattern() -> None:
    """Along a featureless corridor the scan says nothing: the odometry prior must carry
    the pose (Hector, without one, sticks in place there)."""
    walls = corridor(length=60.0, width=2.0)
    slam = HectorSlam(SlamConfig())
    rng = np.random.default_rng(0)
    for k in range(25):
        x = 0.08 * k
        scan = lidar_scan(walls, (x, 0.0, 0.0), noise=0.005, rng=rng, stamp=0.2 * k)
        res = slam.update(scan, odometry=(1.02 * x, 0.0, 0.0))  # 2 % odometry scale error
    assert res.degenerate
    assert slam.pose[0] == pytest.approx(1.02 * 0.08 * 24, abs=0.05)
    assert abs(slam.pose[1]) < 0.02
