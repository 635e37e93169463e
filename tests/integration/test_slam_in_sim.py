"""The SLAM on the project's own simulator (virtual time): the clockwise-spinning A1 model
with noise and per-sample times, the autopilot's routes through the bundled house. The
first-pass SLAM passed its own synthetic scans and drifted by metres here; this test would
have caught it."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from robot_agent.hardware import bundled_world
from robot_agent.sim.lidar import LidarSpec
from robot_agent.sim.simulation import Simulation
from robot_agent.sim.world import World
from robot_agent.slam.config import SlamConfig
from robot_agent.slam.evaluation import ate_rms
from robot_agent.slam.hector import HectorSlam
from robot_agent.slam.scan import Scan


@pytest.fixture(scope="module")
def house() -> World:
    return World.from_map(bundled_world("small_house"))


def _run(world: World, seed: int, spec: LidarSpec, cfg: SlamConfig) -> tuple[float, HectorSlam]:
    sim = Simulation(world, None, seed, lidar=spec)
    slam = HectorSlam(cfg)
    est, true = [], []
    for rev in sim.run(30.0):
        r = slam.update(Scan(rev.angles, rev.ranges, rev.times, rev.t_last))
        est.append(r.pose)
        true.append(sim.truth_at(rev.t_last))
    sim.autopilot.close()
    assert len(est) > 150  # 5.5 Hz for 30 s
    return ate_rms(np.array(est), np.array(true)), slam


@pytest.mark.parametrize("seed", [0, 1])
def test_a_noisy_clockwise_lidar_is_tracked_within_5_cm(house: World, seed: int) -> None:
    spec = LidarSpec()
    assert spec.clockwise and spec.range_sigma_rel > 0 and spec.dropout > 0
    ate, slam = _run(house, seed, spec, SlamConfig())
    assert ate < 0.05, ate
    assert slam.map_updates > 10


def test_without_deskew_the_same_run_is_worse(house: World) -> None:
    """The 1.5 rad/s turns bend a 0.18 s scan by up to 15 degrees: de-skewing matters."""
    with_deskew, _ = _run(house, 0, LidarSpec(), SlamConfig())
    without, _ = _run(house, 0, LidarSpec(), replace(SlamConfig(), deskew=False))
    assert without > 1.5 * with_deskew or not math.isfinite(without)
