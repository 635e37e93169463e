"""Rigid 2-D transforms (SE(2)): rotation by ``theta`` then translation by ``(x, y)``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Rigid2", "angle_diff", "rigid_from_matrix"]


def angle_diff(a: float, b: float) -> float:
    """``a - b`` wrapped to ``(-pi, pi]``."""
    d = math.fmod(a - b, 2 * math.pi)
    if d > math.pi:
        d -= 2 * math.pi
    elif d <= -math.pi:
        d += 2 * math.pi
    return d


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

    def __matmul__(self, other: Rigid2) -> Rigid2:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Rigid2(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            angle_diff(self.theta + other.theta, 0.0),
        )

    def inverse(self) -> Rigid2:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Rigid2(-(c * self.x + s * self.y), s * self.x - c * self.y, -self.theta)

    def apply(self, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        """Transform an ``(N, 2)`` array of points."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        p = np.asarray(pts, dtype=np.float64)
        return np.stack((c * p[:, 0] - s * p[:, 1] + self.x, s * p[:, 0] + c * p[:, 1] + self.y), 1)

    def distance_to(self, other: Rigid2) -> tuple[float, float]:
        """(translation distance, absolute rotation difference in radians)."""
        return math.hypot(self.x - other.x, self.y - other.y), abs(
            angle_diff(self.theta, other.theta)
        )


def rigid_from_matrix(m: NDArray[np.float64]) -> Rigid2:
    """The rigid part of a 2x3 or 3x3 matrix (rotation from its first column)."""
    return Rigid2(float(m[0, 2]), float(m[1, 2]), math.atan2(float(m[1, 0]), float(m[0, 0])))
