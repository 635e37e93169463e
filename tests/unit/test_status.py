"""The pose between scans, the fleet pose and the arbitration of command sources."""

from __future__ import annotations

import math

import pytest

from protocol.messages import Transform
from robot_agent.commands import CommandArbiter
from robot_agent.drive.kinematics import Twist
from robot_agent.status import EXTRAPOLATION_S, fleet_pose, pose_at


def test_the_pose_is_extrapolated_along_the_arc() -> None:
    # 0.2 s into a quarter turn per second at 1 m/s: the arc's radius is 2/pi m
    wz = math.pi / 2
    got = pose_at((10.0, (1.0, 2.0, math.pi / 2)), (1.0, 0.0, wz), 10.2)
    th = wz * 0.2
    r = 1.0 / wz
    # the arc seen from the start pose (facing +y): forward r sin th, leftwards r (1 - cos th)
    expected = (1.0 - r * (1 - math.cos(th)), 2.0 + r * math.sin(th), math.pi / 2 + th)
    assert got == pytest.approx(expected, abs=1e-12)
    chord = (1.0, 2.0 + 0.2, math.pi / 2 + th)  # where a straight-line guess would put it
    assert math.dist(got[:2], chord[:2]) > 0.01


def test_the_extrapolation_is_bounded_and_never_goes_back() -> None:
    start = (5.0, (0.0, 0.0, 0.0))
    assert pose_at(start, (1.0, 0.0, 0.0), 9.0) == pytest.approx((EXTRAPOLATION_S, 0.0, 0.0))
    assert pose_at(start, (1.0, 0.0, 0.0), 4.0) == (0.0, 0.0, 0.0)
    assert pose_at(start, None, 5.2) == (0.0, 0.0, 0.0)


def test_the_fleet_pose_needs_a_placed_map() -> None:
    pose = (1.0, 0.0, 0.5)
    placed = Transform("r1", "r0", True, 1.0, x=2.0, y=1.0, theta=math.pi / 2)
    assert fleet_pose(placed, pose) == pytest.approx((2.0, 2.0, 0.5 + math.pi / 2))
    assert fleet_pose(Transform("r1", "r0", False, 1.0), pose) is None
    assert fleet_pose(None, pose) is None


def test_teleop_holds_the_automatic_source_off() -> None:
    calls: list[float] = []

    def source(dt: float) -> Twist:
        calls.append(dt)
        return Twist(0.1, 0.0, 0.0)

    arb = CommandArbiter(source, period=0.02, start=0.0, hold_s=2.0)
    assert arb.poll(0.01, True) is None  # the period has not passed
    assert arb.poll(0.03, True) == Twist(0.1, 0.0, 0.0)
    assert arb.poll(0.06, False) is None  # not mapping: not asked
    arb.teleop(0.07)
    assert arb.poll(1.0, True) is None and arb.poll(2.0, True) is None
    assert arb.poll(2.1, True) == Twist(0.1, 0.0, 0.0)
    assert calls == pytest.approx([0.03, 0.1])
