"""Saturation keeps the direction of motion, the acceleration limit holds, the deadband."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.drive.duty import duties_from_rates
from robot_agent.drive.kinematics import KiwiGeometry, Twist
from robot_agent.drive.limits import limit_acceleration, scale_to_limit

speed = st.floats(-3.0, 3.0, allow_nan=False)
rates3 = st.lists(st.floats(-50.0, 50.0, allow_nan=False), min_size=3, max_size=3)


@settings(max_examples=200)
@given(vx=speed, vy=speed, wz=st.floats(-10.0, 10.0, allow_nan=False))
def test_saturation_keeps_the_direction_of_motion(vx: float, vy: float, wz: float) -> None:
    g = KiwiGeometry()
    max_rate = 20.0
    wanted = Twist(vx, vy, wz)
    rates, s = scale_to_limit(g.inverse(wanted), max_rate)
    assert np.max(np.abs(rates)) <= max_rate + 1e-9
    got = g.forward(rates).as_array()
    # the same twist, shrunk by 1/s: same direction, same curvature
    assert got == pytest.approx(wanted.as_array() / s, abs=1e-9)
    assert s >= 1.0


def test_saturation_of_a_hand_picked_case() -> None:
    rates, s = scale_to_limit(np.array([30.0, -15.0, 6.0]), 20.0)
    assert s == pytest.approx(1.5)
    assert rates == pytest.approx([20.0, -10.0, 4.0])
    same, s1 = scale_to_limit(np.array([20.0, -3.0, 0.0]), 20.0)
    assert s1 == 1.0 and same == pytest.approx([20.0, -3.0, 0.0])


@settings(max_examples=200)
@given(target=rates3, current=rates3, dt=st.floats(0.001, 0.1))
def test_acceleration_limit_holds_and_keeps_the_step_direction(
    target: list[float], current: list[float], dt: float
) -> None:
    accel = 40.0
    t, c = np.array(target), np.array(current)
    new, k = limit_acceleration(t, c, accel, dt)
    step = new - c
    assert np.max(np.abs(step)) <= accel * dt * (1 + 1e-9)
    # the step is the wanted step scaled by one factor: wheels arrive together
    assert step == pytest.approx((t - c) / k, abs=1e-9)
    if k == 1.0:
        assert new == pytest.approx(t)


def test_a_ramp_reaches_the_target_in_the_expected_number_of_steps() -> None:
    current = np.zeros(3)
    target = np.array([10.0, -5.0, 2.0])
    steps = 0
    while not np.allclose(current, target):
        current, _ = limit_acceleration(target, current, 50.0, 0.02)  # 1 rad/s per step
        steps += 1
        # all wheels keep the ratio 10 : -5 : 2 during the whole ramp
        assert current / current[0] == pytest.approx([1.0, -0.5, 0.2])
    assert steps == 10


def test_no_time_means_no_change() -> None:
    c = np.array([1.0, 2.0, 3.0])
    new, k = limit_acceleration(np.array([5.0, 5.0, 5.0]), c, 40.0, 0.0)
    assert new == pytest.approx(c) and k == float("inf")


def test_duty_is_rate_over_max_rate_without_deadband() -> None:
    d = duties_from_rates(np.array([12.5, -25.0, 50.0]), 25.0, (0.0, 0.0, 0.0))
    assert d == pytest.approx([0.5, -1.0, 1.0])


def test_deadband_maps_non_zero_commands_above_static_friction() -> None:
    band = (0.2, 0.1, 0.0)
    d = duties_from_rates(np.array([2.5, -2.5, 2.5]), 25.0, band)  # 10 % of max
    assert d == pytest.approx([0.2 + 0.8 * 0.1, -(0.1 + 0.9 * 0.1), 0.1])
    full = duties_from_rates(np.array([25.0, -25.0, 25.0]), 25.0, band)
    assert full == pytest.approx([1.0, -1.0, 1.0])
    # stopped stays stopped (never fed the deadband duty) ...
    assert duties_from_rates(np.zeros(3), 25.0, band) == pytest.approx([0.0, 0.0, 0.0])
    # ... and so does a rate below ZERO_DUTY; just above it jumps to the band
    tiny = duties_from_rates(np.array([0.01, 0.03, -0.03]), 25.0, band)
    assert tiny[0] == 0.0 and tiny[1] > 0.1 and tiny[2] < 0.0


def test_deadband_length_must_match() -> None:
    with pytest.raises(ValueError, match="deadband has 2 values for 3 wheels"):
        duties_from_rates(np.zeros(3), 25.0, (0.1, 0.1))
