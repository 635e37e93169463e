"""Scans that fit the map well somewhere the robot cannot be (issue 15; FR079 scan 4174:
something in front of a stopping robot, and Gauss-Newton slid 0.63 m in 0.21 s onto the
wall behind it). On a short simulator tour with honest stamps: a stale revolution (a
driver re-delivering one from 1.5 s earlier with a new stamp) and a view half hidden by
something close never move the pose by more than the robot moved; with odometry, stamps
that stall change nothing (the odometry measured the motion, whatever the gap)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.se2 import Pose, relative
from robot_agent.sim.lidar import LidarSpec
from robot_agent.sim.simulation import Simulation
from robot_agent.sim.world import World
from robot_agent.sim.worlds import bundled_world
from robot_agent.slam.evaluation import ate_rms
from robot_agent.slam.hector import HectorSlam
from robot_agent.slam.scan import Scan

Log = list[tuple[Scan, Pose, Pose]]  # scan, true pose, odometry


@pytest.fixture(scope="module")
def tour() -> Log:
    """25 s of the autopilot exploring the house at 5.5 Hz (0.09 m per scan)."""
    sim = Simulation(World.from_map(bundled_world("small_house")), None, 3, lidar=LidarSpec())
    out = [(r.scan, sim.truth_at(r.stamp), sim.odometry_at(r.stamp)) for r in sim.run(25.0)]
    sim.autopilot.close()
    return out


def step_errors(log: Log, est: list[Pose], first: int, last: int) -> list[float]:
    """|estimated - true| motion (m) of each scan-to-scan step from ``first`` to ``last``."""
    out = []
    for i in range(first, last):
        e = relative(relative(log[i][1], log[i + 1][1]), relative(est[i], est[i + 1]))
        out.append(math.hypot(e[0], e[1]))
    return out


def with_scan(log: Log, k: int, scan: Scan) -> Log:
    out = list(log)
    out[k] = (scan, log[k][1], log[k][2])
    return out


@pytest.mark.parametrize("k", [40, 80, 120])
def test_a_stale_revolution_does_not_move_the_pose(tour: Log, k: int) -> None:
    """Scan k is the one from 8 scans (0.7 m) earlier, stamped as scan k: it fits the map
    perfectly 0.7 m back, which the robot cannot reach in 0.18 s."""
    new, old = tour[k][0], tour[k - 8][0]
    assert math.hypot(*relative(tour[k - 8][1], tour[k][1])[:2]) > 0.6
    times = None if old.times is None else old.times - old.stamp + new.stamp
    log = with_scan(tour, k, Scan(old.angles, old.ranges, times, new.stamp))
    slam = HectorSlam()
    est = [slam.update(s).pose for s, _, _ in log]
    errors = step_errors(log, est, k - 1, k + 2)
    assert max(errors) < 0.05, errors
    assert slam.stamp_faults() == dict.fromkeys(slam.stamp_faults(), 0)


@pytest.mark.parametrize("k", [56, 68, 80, 104])
def test_a_view_hidden_by_something_close_does_not_move_the_pose(tour: Log, k: int) -> None:
    """For two scans, everything in the 240 degrees ahead is seen 0.5 m short of where it
    is (someone, or a door, close in front): most of the scan then fits the map better
    somewhere else than where the robot is."""
    log = list(tour)
    for i in (k, k + 1):
        s = log[i][0]
        a = np.arctan2(np.sin(s.angles), np.cos(s.angles))
        r = np.array(s.ranges, dtype=np.float64)
        hidden = (np.abs(a) < math.radians(120.0)) & (r > 0.8)
        r[hidden] -= 0.5
        log[i] = (Scan(s.angles, r, s.times, s.stamp), log[i][1], log[i][2])
    slam = HectorSlam()
    est = [slam.update(s).pose for s, _, _ in log]
    errors = step_errors(log, est, k - 1, k + 4)
    assert max(errors) < 0.2, errors


def test_with_odometry_stalled_stamps_change_nothing(tour: Log) -> None:
    """With odometry the prediction does not depend on the scans' stamps: a stream whose
    stamps all stall gives the same trajectory as the honest one."""

    def run(log: Log) -> tuple[np.ndarray, HectorSlam]:
        slam = HectorSlam()
        est = np.array([slam.update(s, odo).pose for s, _, odo in log])
        return est, slam

    honest, _ = run(tour)
    t0 = tour[0][0].stamp
    stalled = [
        (Scan(s.angles, s.ranges, None if s.times is None else s.times - s.stamp + t0, t0), p, o)
        for s, p, o in tour
    ]
    est, slam = run(stalled)
    assert slam.stamp_faults()["non_positive"] == len(tour) - 1
    truth = np.array([p for _, p, _ in tour])
    assert ate_rms(est, truth) <= 1.1 * ate_rms(honest, truth) + 0.005
