"""Scans that fit the map well somewhere the robot cannot be (issue 15; FR079 scan 4174:
something in front of a stopping robot, and Gauss-Newton slid 0.63 m in 0.21 s onto the
wall behind it). On a short simulator tour with honest stamps: a stale revolution (a
driver re-delivering one from 2 s earlier with a new stamp) does not move the pose to
where it fits, out of the robot's reach; with odometry, stamps that stall cost nothing
(the odometry measured the motion, whatever the gap)."""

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


def with_scan(log: Log, k: int, scan: Scan) -> Log:
    out = list(log)
    out[k] = (scan, log[k][1], log[k][2])
    return out


@pytest.mark.parametrize("k", range(30, 131, 20))
def test_a_stale_revolution_does_not_move_the_pose_out_of_reach(tour: Log, k: int) -> None:
    """Scan k is the one from 11 scans (1 m) earlier, stamped as scan k: it fits the map
    perfectly 1 m back, which the robot cannot reach in the 0.18 s the honest stamps
    claim. The match may not go there (main's did, and stayed 1.0-1.5 m off); it may
    still be pulled within the reach for a scan, so only the pose two scans on is held to
    the truth."""
    new, old = tour[k][0], tour[k - 11][0]
    assert math.hypot(*relative(tour[k - 11][1], tour[k][1])[:2]) > 0.6
    times = None if old.times is None else old.times - old.stamp + new.stamp
    log = with_scan(tour, k, Scan(old.angles, old.ranges, times, new.stamp))
    slam = HectorSlam()
    est = [slam.update(s).pose for s, _, _ in log]
    e = relative(relative(log[k - 1][1], log[k + 2][1]), relative(est[k - 1], est[k + 2]))
    assert math.hypot(e[0], e[1]) < 0.2, e
    assert slam.stamp_faults() == dict.fromkeys(slam.stamp_faults(), 0)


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
