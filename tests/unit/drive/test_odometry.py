"""Odometry of known wheel-rate sequences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.drive.kinematics import KiwiGeometry, Twist
from robot_agent.drive.odometry import Odometry


def run(odo: Odometry, twist: Twist, seconds: float, dt: float = 0.02) -> None:
    rates = odo.geometry.inverse(twist)
    for _ in range(round(seconds / dt)):
        odo.update(rates, dt)


@pytest.mark.parametrize("angles", [(0.0, 120.0, 240.0), (90.0, 210.0, 330.0)])
def test_turn_then_drive_forward(angles: tuple[float, ...]) -> None:
    odo = Odometry(KiwiGeometry(angles, signs=(1, -1, 1)))
    run(odo, Twist(0.0, 0.0, math.pi / 2), 1.0)  # a quarter turn on the spot
    assert odo.pose == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-9)
    run(odo, Twist(0.5, 0.0, 0.0), 2.0)  # 1 m forward, now facing +y
    assert odo.pose == pytest.approx((0.0, 1.0, math.pi / 2), abs=1e-9)
    run(odo, Twist(0.0, 0.25, 0.0), 2.0)  # 0.5 m to the robot's left = world -x
    assert odo.pose == pytest.approx((-0.5, 1.0, math.pi / 2), abs=1e-9)
    assert odo.distance == pytest.approx(1.5)
    assert odo.rotation == pytest.approx(math.pi / 2)


def test_a_hand_written_wheel_rate_sequence() -> None:
    """Wheels at 0/120/240, L = 0.12, r = 0.03: rates written out by hand, not by inverse()."""
    odo = Odometry(KiwiGeometry(base_radius=0.12, wheel_radius=0.03))
    for _ in range(50):  # [0, -8.66, 8.66] rad/s = 0.3 m/s forward, for 1 s
        odo.update(
            np.array([0.0, -0.3 * math.sqrt(3) / 2 / 0.03, 0.3 * math.sqrt(3) / 2 / 0.03]), 0.02
        )
    assert odo.pose == pytest.approx((0.3, 0.0, 0.0), abs=1e-9)
    for _ in range(100):  # [4, 4, 4] rad/s = 1 rad/s on the spot, for 2 s
        odo.update(np.array([4.0, 4.0, 4.0]), 0.02)
    assert odo.pose == pytest.approx((0.3, 0.0, 2.0), abs=1e-9)
    assert odo.twist.wz == pytest.approx(1.0)


def test_a_full_circle_comes_back() -> None:
    odo = Odometry(KiwiGeometry())
    run(odo, Twist(0.4, 0.0, 0.8), 2 * math.pi / 0.8, dt=2 * math.pi / 0.8 / 400)
    assert odo.pose == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert odo.distance == pytest.approx(2 * math.pi * 0.5)


def test_bad_updates_are_refused() -> None:
    odo = Odometry(KiwiGeometry())
    with pytest.raises(ValueError, match="3 finite wheel rates"):
        odo.update(np.array([1.0, math.nan, 0.0]), 0.02)
    with pytest.raises(ValueError, match="3 finite wheel rates"):
        odo.update(np.zeros(2), 0.02)
    with pytest.raises(ValueError, match="dt"):
        odo.update(np.zeros(3), -0.1)
    assert odo.pose == (0.0, 0.0, 0.0)
