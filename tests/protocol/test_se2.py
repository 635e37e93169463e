from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.se2 import (
    compose,
    compose_many,
    exp,
    inverse,
    relative,
    transform_points,
    wrap,
    wrap_array,
)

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


def test_wrap_range() -> None:
    for a in np.linspace(-20, 20, 401):
        w = wrap(float(a))
        assert -math.pi < w <= math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert wrap(-math.pi) == math.pi


def test_transform_points_matches_compose() -> None:
    pose = (1.0, 2.0, 0.5)
    x, y = transform_points(pose, np.array([1.0, 0.0]), np.array([0.0, 2.0]))
    for i, p in enumerate([(1.0, 0.0, 0.0), (0.0, 2.0, 0.0)]):
        c = compose(pose, p)
        assert (x[i], y[i]) == pytest.approx(c[:2])


def test_wrap_array_is_wrap_elementwise() -> None:
    a = np.concatenate([np.linspace(-20, 20, 401), [-math.pi, math.pi, 3 * math.pi]])
    np.testing.assert_array_equal(wrap_array(a), [wrap(float(v)) for v in a])


def test_compose_many_is_compose_row_by_row() -> None:
    b = np.array(POSES)
    for a in POSES:
        np.testing.assert_allclose(compose_many(a, b), [compose(a, p) for p in POSES], atol=1e-12)


def test_exp_follows_the_arc() -> None:
    # a quarter turn at 1 m/s forward and pi/2 rad/s: a quarter circle of radius 2/pi
    r = 2 / math.pi
    assert exp((1.0, 0.0, math.pi / 2), 1.0) == pytest.approx((r, r, math.pi / 2))
    # integrating in small steps gives the same pose
    pose = (0.0, 0.0, 0.0)
    for _ in range(1000):
        pose = compose(pose, exp((0.3, -0.2, 1.1), 0.002))
    assert pose == pytest.approx(exp((0.3, -0.2, 1.1), 2.0), abs=1e-9)
    assert exp((0.4, 0.1, 0.0), 2.0) == pytest.approx((0.8, 0.2, 0.0))
