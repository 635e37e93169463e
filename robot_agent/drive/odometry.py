"""Dead reckoning from wheel rates: commanded ones now, measured ones once encoders exist.

Each update holds the wheel rates constant for ``dt``, turns them into a body twist with the
kinematics' forward solution and integrates it exactly (along the arc). Pure, no I/O.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from robot_agent.drive.kinematics import KiwiGeometry, Twist, integrate

__all__ = ["Odometry"]

Pose2 = tuple[float, float, float]


class Odometry:
    """World-frame pose (x, y, theta) of the base, starting at ``pose``."""

    def __init__(self, geometry: KiwiGeometry, pose: Pose2 = (0.0, 0.0, 0.0)) -> None:
        self.geometry = geometry
        self.pose: Pose2 = pose
        self.twist = Twist()
        self.distance = 0.0  # m travelled (path length)
        self.rotation = 0.0  # rad turned (absolute)

    def update(self, wheel_rates: NDArray[np.float64], dt: float) -> Pose2:
        """Advance by ``wheel_rates`` (rad/s, as sent to the wheels) held for ``dt`` s."""
        if dt < 0 or not math.isfinite(dt):
            raise ValueError(f"dt must be a finite number >= 0, got {dt}")
        rates = np.asarray(wheel_rates, dtype=np.float64)
        if rates.shape != (self.geometry.n_wheels,) or not np.all(np.isfinite(rates)):
            raise ValueError(
                f"expected {self.geometry.n_wheels} finite wheel rates, got {rates.tolist()}"
            )
        self.twist = self.geometry.forward(rates)
        if dt > 0:
            self.pose = integrate(self.pose, self.twist, dt)
            self.distance += math.hypot(self.twist.vx, self.twist.vy) * dt
            self.rotation += abs(self.twist.wz) * dt
        return self.pose
