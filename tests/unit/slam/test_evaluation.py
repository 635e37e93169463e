from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.se2 import compose
from robot_agent.slam.evaluation import align, ate_rms, relative_errors


def _path(n: int = 50) -> np.ndarray:
    t = np.linspace(0, 4 * math.pi, n)
    return np.stack((3 * np.cos(t), 2 * np.sin(t), t), axis=1)


def test_ate_is_zero_for_a_rigidly_moved_copy() -> None:
    true = _path()
    moved = np.array([compose((4.0, -1.0, 0.7), tuple(p)) for p in true])
    assert ate_rms(moved, true) == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(align(moved, true)[:, :2], true[:, :2])


def test_ate_measures_a_position_error() -> None:
    true = _path()
    est = true.copy()
    est[::2, 0] += 0.1
    est[1::2, 0] -= 0.1
    assert ate_rms(est, true) == pytest.approx(0.1, rel=0.05)


def test_relative_errors_of_a_drifting_heading() -> None:
    true = np.array([(float(k), 0.0, 0.0) for k in range(30)])  # 1 m per scan, straight
    est = np.array([(k * math.cos(0.01 * k), k * math.sin(0.01 * k), 0.01 * k) for k in range(30)])
    one = relative_errors(est, true, 1)
    assert one.pairs == 29
    assert one.rot_mean == pytest.approx(0.01)
    twenty = relative_errors(est, true, 20)
    assert twenty.rot_mean == pytest.approx(0.2)
    assert twenty.trans_mean > one.trans_mean
    assert relative_errors(true, true, 5).trans_mean == 0.0
    with pytest.raises(ValueError):
        relative_errors(est, true[:10], 1)
