"""Rigid 2-D transforms (SE(2)) as a typed, validated value: rotation by ``theta`` then
translation by ``(x, y)``. The math is :mod:`protocol.se2`'s."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import Pose, compose, inverse, transform_points, wrap

__all__ = ["Rigid2", "rigid_from_matrix"]


@dataclass(frozen=True)
class Rigid2:
    """``p' = R(theta) p + (x, y)``. ``a @ b`` applies ``b`` first, then ``a``."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.x, self.y, self.theta)):
            raise ValueError(f"Rigid2 needs finite values, got {self}")

    def matrix(self) -> NDArray[np.float64]:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])

    @property
    def pose(self) -> Pose:
        return (self.x, self.y, self.theta)

    def __matmul__(self, other: Rigid2) -> Rigid2:
        return Rigid2(*compose(self.pose, other.pose))

    def inverse(self) -> Rigid2:
        return Rigid2(*inverse(self.pose))

    def apply(self, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        """Transform an ``(N, 2)`` array of points."""
        p = np.asarray(pts, dtype=np.float64)
        return np.stack(transform_points(self.pose, p[:, 0], p[:, 1]), 1)

    def distance_to(self, other: Rigid2) -> tuple[float, float]:
        """(translation distance, absolute rotation difference in radians)."""
        return math.hypot(self.x - other.x, self.y - other.y), abs(wrap(self.theta - other.theta))


def rigid_from_matrix(m: NDArray[np.float64]) -> Rigid2:
    """The rigid part of a 2x3 or 3x3 matrix (rotation from its first column)."""
    return Rigid2(float(m[0, 2]), float(m[1, 2]), math.atan2(float(m[1, 0]), float(m[0, 0])))
