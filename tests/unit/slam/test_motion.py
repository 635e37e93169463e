from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.slam.config import SlamConfig
from robot_agent.slam.motion import MotionModel


def test_constant_velocity_extrapolates_in_time() -> None:
    m = MotionModel(SlamConfig())
    assert m.predict(0.0).source == "initial"
    m.correct(0.0, (0.0, 0.0, 0.0))
    m.correct(0.2, (0.1, 0.0, 0.1))  # 0.5 m/s, 0.5 rad/s
    p = m.predict(0.6)  # 0.4 s later
    assert p.source == "constant_velocity"
    assert p.twist == pytest.approx((0.5, 0.0, 0.5))
    assert p.pose[2] == pytest.approx(0.3)
    assert p.prior is not None and p.prior.information.shape == (3, 3)


def test_constant_step_repeats_the_last_motion_whatever_the_time() -> None:
    m = MotionModel(SlamConfig(motion_model="constant_step"))
    m.correct(0.0, (0.0, 0.0, 0.0))
    m.correct(2.0, (1.0, 0.0, 0.0))
    assert m.predict(2.5).pose == pytest.approx((2.0, 0.0, 0.0))


def test_velocity_estimates_are_clamped_and_extrapolation_capped() -> None:
    m = MotionModel(SlamConfig(max_speed=1.0, max_turn_rate=2.0, max_extrapolation=1.0))
    m.correct(0.0, (0.0, 0.0, 0.0))
    m.correct(0.1, (1.0, 0.0, 1.0))  # 10 m/s, 10 rad/s: a bad match, not a motion
    assert math.hypot(*m.twist[:2]) == pytest.approx(1.0)
    assert m.twist[2] == pytest.approx(2.0)
    far = m.predict(100.0)
    assert math.dist(far.pose[:2], (1.0, 0.0)) <= 1.0 + 1e-9


def test_odometry_increment_and_prior_grow_with_the_motion() -> None:
    cfg = SlamConfig()
    m = MotionModel(cfg)
    m.correct(0.0, (5.0, 5.0, math.pi / 2), odometry=(100.0, 0.0, 0.0))
    short = m.predict(0.2, odometry=(100.1, 0.0, 0.0))
    long = m.predict(0.2, odometry=(101.0, 0.0, 0.0))
    assert short.source == "odometry"
    assert long.pose == pytest.approx((5.0, 6.0, math.pi / 2))  # rotated into the map frame
    assert short.prior is not None and long.prior is not None
    assert np.all(np.diag(long.prior.information)[:2] < np.diag(short.prior.information)[:2])
    assert long.twist[0] == pytest.approx(cfg.max_speed)  # 1 m in 0.2 s, clamped
    assert short.twist[0] == pytest.approx(0.5)


def test_state_round_trip() -> None:
    m = MotionModel(SlamConfig())
    m.correct(0.0, (0.0, 0.0, 0.0), odometry=(1.0, 2.0, 3.0))
    m.correct(0.2, (0.1, 0.0, 0.0))
    n = MotionModel(SlamConfig())
    n.load_state_dict(m.state_dict())
    a, b = n.predict(0.4), m.predict(0.4)
    assert (a.pose, a.twist, a.source) == (b.pose, b.twist, b.source)
    with pytest.raises(ValueError, match=r"motion\.pose"):
        n.load_state_dict({**m.state_dict(), "pose": [1.0, 2.0]})
