"""Kinematics of a kiwi base: three (or more) omni wheels on a circle, rollers radial.

Body frame per REP-103: x forward, y left, wz counter-clockwise. Wheel i sits at position
angle phi_i on a circle of radius L (``base_radius``); its positive drive direction is
tangential counter-clockwise, t_i = (-sin phi_i, cos phi_i), so its rim speed is
``v_i = -sin(phi_i) vx + cos(phi_i) vy + L wz`` and its rate ``w_i = sign_i * v_i / r``
(``sign_i`` = wiring polarity, r = wheel radius). Pure numpy, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import compose, exp

__all__ = ["KiwiGeometry", "Twist", "integrate"]


@dataclass(frozen=True)
class Twist:
    """Body velocity: m/s, m/s, rad/s."""

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0

    def as_array(self) -> NDArray[np.float64]:
        return np.array([self.vx, self.vy, self.wz], dtype=np.float64)


@dataclass(frozen=True)
class KiwiGeometry:
    """Wheel layout. Defaults: wheels at 0/120/240 degrees (wheel 1 in front)."""

    wheel_angles_deg: tuple[float, ...] = (0.0, 120.0, 240.0)
    base_radius: float = 0.12  # m, centre to wheel contact
    wheel_radius: float = 0.029  # m
    signs: tuple[int, ...] = (1, 1, 1)
    _m: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _m_pinv: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = len(self.wheel_angles_deg)
        if n < 3:
            raise ValueError("a kiwi base needs at least 3 wheels")
        if len(self.signs) != n or any(s not in (-1, 1) for s in self.signs):
            raise ValueError(f"signs must be {n} values of +1 or -1, got {self.signs}")
        if not (self.base_radius > 0 and self.wheel_radius > 0):
            raise ValueError("base_radius and wheel_radius must be > 0")
        phi = np.radians(np.asarray(self.wheel_angles_deg, dtype=np.float64))
        rim = np.stack([-np.sin(phi), np.cos(phi), np.full(n, self.base_radius)], axis=1)
        m = rim * (np.asarray(self.signs, dtype=np.float64)[:, None] / self.wheel_radius)
        if np.linalg.matrix_rank(m) < 3:
            raise ValueError(f"wheel angles {self.wheel_angles_deg} cannot produce every twist")
        object.__setattr__(self, "_m", m)
        object.__setattr__(self, "_m_pinv", np.linalg.pinv(m))

    @property
    def n_wheels(self) -> int:
        return len(self.wheel_angles_deg)

    def inverse(self, twist: Twist | NDArray[np.float64]) -> NDArray[np.float64]:
        """Body twist -> wheel rates in rad/s (signed by wiring polarity)."""
        t = twist.as_array() if isinstance(twist, Twist) else np.asarray(twist, np.float64)
        return self._m @ t

    def forward(self, wheel_rates: NDArray[np.float64]) -> Twist:
        """Wheel rates in rad/s -> body twist (least squares for more than 3 wheels)."""
        vx, vy, wz = (self._m_pinv @ np.asarray(wheel_rates, dtype=np.float64)).tolist()
        return Twist(vx, vy, wz)


def integrate(
    pose: tuple[float, float, float], twist: Twist, dt: float
) -> tuple[float, float, float]:
    """Advance a world-frame pose (x, y, theta) by a body twist held for ``dt`` seconds
    (exact for constant twist: the arc, not the chord)."""
    return compose(pose, exp((twist.vx, twist.vy, twist.wz), dt))
