"""The demo's scoring: ATE in the true start frame vs SE(2)-aligned, merge errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleetmap.report import RobotTruth, ate_aligned_rms, ate_rms, merge_error
from protocol.messages import Transform


def _truth(est_turn: float) -> RobotTruth:
    """A robot driving a 4 m x 3 m loop from world pose (2, 1, 0.5); its estimate is the
    exact path in a map frame turned by ``est_turn`` (a map frame that rotated)."""
    s = np.linspace(0.0, 1.0, 200)
    local = np.stack([4.0 * np.sin(2 * math.pi * s), 3.0 * (1 - np.cos(2 * math.pi * s))], 1)
    th = np.zeros(len(s))
    start = (2.0, 1.0, 0.5)
    c, sn = math.cos(start[2]), math.sin(start[2])
    wx = start[0] + c * local[:, 0] - sn * local[:, 1]
    wy = start[1] + sn * local[:, 0] + c * local[:, 1]
    true = np.stack([wx, wy, th + start[2]], 1)
    ce, se = math.cos(est_turn), math.sin(est_turn)
    est = np.stack(
        [ce * local[:, 0] - se * local[:, 1], se * local[:, 0] + ce * local[:, 1], th + est_turn], 1
    )
    return RobotTruth(start, s * 60.0, true, est)


def test_a_turned_map_frame_counts_unaligned_but_not_aligned() -> None:
    exact = _truth(0.0)
    assert ate_rms(exact) == pytest.approx(0.0, abs=1e-9)
    assert ate_aligned_rms(exact) == pytest.approx(0.0, abs=1e-9)
    turned = _truth(math.radians(2.0))
    assert ate_rms(turned) > 0.1  # 2 degrees over a few metres
    assert ate_aligned_rms(turned) < 0.05 * ate_rms(turned)


def test_merge_error_against_the_true_relative_start_poses() -> None:
    ref, robot = _truth(0.0), _truth(0.0)
    robot = RobotTruth((5.0, 1.0, 0.5 + math.pi / 2), robot.t, robot.true, robot.est)
    c, s = math.cos(-0.5), math.sin(-0.5)

    def tf(x: float, y: float, theta: float) -> Transform:
        return Transform(
            robot_id="r2",
            reference_id="r1",
            placed=True,
            stamp=0.0,
            x=x,
            y=y,
            theta=theta,
            score=1.0,
            method="orb",
        )

    truth = tf(3.0 * c, 3.0 * s, math.pi / 2)
    rot, pos = merge_error(truth, ref, robot)
    assert rot == pytest.approx(0.0, abs=1e-9) and pos == pytest.approx(0.0, abs=1e-9)
    off = tf(3.0 * c + 0.1, 3.0 * s, math.pi / 2 + math.radians(1))
    rot, pos = merge_error(off, ref, robot)
    assert rot == pytest.approx(1.0, abs=1e-6) and pos == pytest.approx(0.1, abs=1e-9)
