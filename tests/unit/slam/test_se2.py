from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.slam.se2 import compose, inverse, relative, transform_points, wrap_angle

POSES = [(0.0, 0.0, 0.0), (1.5, -2.0, 0.7), (-3.0, 0.25, -2.9), (0.1, 4.0, math.pi)]


@pytest.mark.parametrize("a", POSES)
@pytest.mark.parametrize("b", POSES)
def test_relative_undoes_compose(
    a: tuple[float, float, float], b: tuple[float, float, float]
) -> None:
    c = compose(a, b)
    assert (
        relative(a, c) == pytest.approx(b, abs=1e-12)
        or abs(abs(relative(a, c)[2]) - math.pi) < 1e-12
    )
    assert compose(a, inverse(a)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_wrap_angle_range() -> None:
    for a in np.linspace(-20, 20, 401):
        w = wrap_angle(float(a))
        assert -math.pi < w <= math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert wrap_angle(-math.pi) == math.pi


def test_transform_points_matches_compose() -> None:
    pose = (1.0, 2.0, 0.5)
    x, y = transform_points(pose, np.array([1.0, 0.0]), np.array([0.0, 2.0]))
    for i, p in enumerate([(1.0, 0.0, 0.0), (0.0, 2.0, 0.0)]):
        c = compose(pose, p)
        assert (x[i], y[i]) == pytest.approx(c[:2])
