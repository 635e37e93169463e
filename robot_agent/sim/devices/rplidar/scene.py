"""Scenes: what the emulated lidar sees, as ``scene(angles, t) -> distances``.

Angles are REP-103 (rad, counter-clockwise, lidar frame); distances in metres, 0/inf/nan for
no return. Any callable with that signature works (the simulator provides its own).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["RoomScene", "SmoothScene"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class SmoothScene:
    """``r(φ) = mean + a3 sin 3φ + a5 cos 5φ``: smooth, so ground truth at any angle is exact
    and angle quantisation costs at most |dr/dφ| · Δφ."""

    mean: float = 2.0
    a3: float = 0.5
    a5: float = 0.2

    def __call__(self, angles: F64, t: float) -> F64:
        return self.mean + self.a3 * np.sin(3 * angles) + self.a5 * np.cos(5 * angles)

    def slope(self, angles: F64) -> F64:
        """|dr/dφ| (m/rad)."""
        return np.abs(3 * self.a3 * np.cos(3 * angles) - 5 * self.a5 * np.sin(5 * angles))


@dataclass(frozen=True)
class RoomScene:
    """A rectangular room (``width`` x ``height`` m, corner at the origin) with an
    axis-aligned box, seen from ``pose`` (x, y, yaw) of the lidar. Rays leaving through
    ``gap`` (an angular interval of the lidar frame, rad) see nothing, like an open door."""

    width: float = 4.0
    height: float = 3.0
    box: tuple[float, float, float, float] = (2.6, 0.5, 3.2, 1.1)  # x0, y0, x1, y1
    pose: tuple[float, float, float] = (1.2, 1.4, 0.0)
    gap: tuple[float, float] | None = None

    def __call__(self, angles: F64, t: float) -> F64:
        x, y, yaw = self.pose
        a = np.asarray(angles, dtype=np.float64) + yaw
        c, s = np.cos(a), np.sin(a)
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(c > 0, (self.width - x) / c, np.where(c < 0, -x / c, np.inf))
            ty = np.where(s > 0, (self.height - y) / s, np.where(s < 0, -y / s, np.inf))
            d = np.minimum(tx, ty)
            x0, y0, x1, y1 = self.box
            t1, t2 = (x0 - x) / c, (x1 - x) / c
            t3, t4 = (y0 - y) / s, (y1 - y) / s
            tmin = np.maximum(np.minimum(t1, t2), np.minimum(t3, t4))
            tmax = np.minimum(np.maximum(t1, t2), np.maximum(t3, t4))
        hit = (tmax >= tmin) & (tmin > 0)
        d = np.where(hit & (tmin < d), tmin, d)
        if self.gap is not None:
            lo, hi = self.gap
            rel = np.mod(np.asarray(angles) - lo, 2 * np.pi)
            d = np.where(rel <= np.mod(hi - lo, 2 * np.pi), np.inf, d)
        return d
