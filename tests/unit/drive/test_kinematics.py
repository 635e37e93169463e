"""Kiwi kinematics: round trips on both layouts, and the sign convention pinned by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from robot_agent.drive.kinematics import KiwiGeometry, Twist, integrate

LAYOUTS = [(0.0, 120.0, 240.0), (90.0, 210.0, 330.0)]
speed = st.floats(-2.0, 2.0, allow_nan=False)


@pytest.mark.parametrize("angles", LAYOUTS)
@pytest.mark.parametrize("signs", [(1, 1, 1), (1, -1, 1), (-1, -1, -1)])
@given(vx=speed, vy=speed, wz=speed)
def test_forward_of_inverse_is_identity(
    angles: tuple[float, ...], signs: tuple[int, ...], vx: float, vy: float, wz: float
) -> None:
    g = KiwiGeometry(angles, base_radius=0.12, wheel_radius=0.029, signs=signs)
    back = g.forward(g.inverse(Twist(vx, vy, wz)))
    assert back.as_array() == pytest.approx([vx, vy, wz], abs=1e-12)


def test_sign_convention_pinned_by_hand() -> None:
    """Wheels at 0/120/240 deg, L = 0.12 m, r = 0.03 m; positive = counter-clockwise
    tangential drive. Worked out on paper from v_i = -sin(phi) vx + cos(phi) vy + L wz."""
    g = KiwiGeometry((0.0, 120.0, 240.0), base_radius=0.12, wheel_radius=0.03)
    s3 = math.sqrt(3) / 2
    # forward 0.3 m/s: the front wheel's drive axis is sideways, so it does not turn;
    # wheel 2 (rear left) turns backwards, wheel 3 (rear right) forwards
    assert g.inverse(Twist(0.3, 0, 0)) == pytest.approx([0.0, -0.3 * s3 / 0.03, 0.3 * s3 / 0.03])
    assert g.inverse(Twist(0.3, 0, 0)) == pytest.approx([0.0, -8.660254, 8.660254])
    # left 0.3 m/s: the front wheel does all of it, the rear two push half back
    assert g.inverse(Twist(0, 0.3, 0)) == pytest.approx([10.0, -5.0, -5.0])
    # counter-clockwise 1 rad/s: every rim moves L * w = 0.12 m/s -> 4 rad/s
    assert g.inverse(Twist(0, 0, 1.0)) == pytest.approx([4.0, 4.0, 4.0])
    # the other layout: wheel 1 on the left (90 deg) drives backwards for +vx
    g2 = KiwiGeometry((90.0, 210.0, 330.0), base_radius=0.12, wheel_radius=0.03)
    assert g2.inverse(Twist(0.3, 0, 0)) == pytest.approx([-10.0, 5.0, 5.0])
    # a flipped wiring sign flips that wheel only
    g3 = KiwiGeometry((0.0, 120.0, 240.0), base_radius=0.12, wheel_radius=0.03, signs=(1, 1, -1))
    assert g3.inverse(Twist(0, 0, 1.0)) == pytest.approx([4.0, 4.0, -4.0])


def test_convention_is_the_negative_of_ros2_controllers() -> None:
    """omni_wheel_drive_controller: w_i = [sin(g + i t) vx - cos(g + i t) vy - R w] / r,
    wheels anti-clockwise from wheel_offset g. Ours is exactly its negative."""
    g = KiwiGeometry((30.0, 150.0, 270.0), base_radius=0.1, wheel_radius=0.04)
    t = Twist(0.2, -0.1, 0.7)
    phi = np.radians([30.0, 150.0, 270.0])
    ros = (np.sin(phi) * t.vx - np.cos(phi) * t.vy - 0.1 * t.wz) / 0.04
    assert g.inverse(t) == pytest.approx(-ros)


def test_four_wheels_use_least_squares() -> None:
    g = KiwiGeometry((45.0, 135.0, 225.0, 315.0), signs=(1, 1, 1, 1))
    t = Twist(0.1, 0.2, -0.3)
    assert g.forward(g.inverse(t)).as_array() == pytest.approx(t.as_array())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"wheel_angles_deg": (0.0, 120.0)}, "at least 3 wheels"),
        ({"signs": (1, 1)}, "signs must be 3"),
        ({"signs": (1, 2, 1)}, "signs must be 3"),
        ({"wheel_radius": 0.0}, "must be > 0"),
        ({"wheel_angles_deg": (0.0, 0.0, 0.0)}, "cannot produce every twist"),
    ],
)
def test_bad_geometry_is_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        KiwiGeometry(**kwargs)  # type: ignore[arg-type]


def test_integrate_follows_the_arc() -> None:
    # a quarter circle of radius 1 m to the left
    x, y, th = integrate((0.0, 0.0, 0.0), Twist(1.0, 0.0, 1.0), math.pi / 2)
    assert (x, y, th) == pytest.approx((1.0, 1.0, math.pi / 2))
    # from (1, 2) facing +y, sliding left while turning left: a half circle of radius 0.5 m
    # about the point 0.5 m behind the robot, (1, 1.5); it ends at (1, 1) facing -y
    x, y, th = integrate((1.0, 2.0, math.pi / 2), Twist(0.0, 0.5, 1.0), math.pi)
    assert (x, y, th) == pytest.approx((1.0, 1.0, -math.pi / 2))
