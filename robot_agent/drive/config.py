"""The ``[drive]`` table: geometry of the kiwi base, limits, deadband and the watchdog.

Defaults fit a small kiwi base (wheels of 58 mm on a 12 cm radius, ~240 rpm gear motors).
``validate()`` is called by :mod:`protocol.tomlconfig` when the table is loaded, so a bad
value is reported as ``robot.toml: [drive]: <message>``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robot_agent.drive.kinematics import KiwiGeometry

__all__ = ["DriveConfig"]


@dataclass(frozen=True)
class DriveConfig:
    # geometry (see robot_agent.drive.kinematics for the sign convention)
    wheel_angles_deg: tuple[float, ...] = (0.0, 120.0, 240.0)  # position of each wheel
    base_radius: float = 0.12  # m, centre to wheel contact
    wheel_radius: float = 0.029  # m
    wheel_signs: tuple[int, ...] = (1, 1, 1)  # wiring polarity, found by calibration
    # limits
    max_wheel_rate: float = 25.0  # rad/s at duty 1 (open loop: duty = rate / max_wheel_rate)
    max_wheel_accel: float = 50.0  # rad/s^2, the fastest wheel's rate change
    max_linear_speed: float = 0.5  # m/s per axis; faster commands are rejected
    max_angular_speed: float = 2.0  # rad/s; faster commands are rejected
    deadband: tuple[float, ...] = (0.0, 0.0, 0.0)  # static-friction duty per motor
    # safety and timing
    command_timeout: float = 0.5  # s without a command -> wheels to zero
    control_rate_hz: float = 50.0  # how often the controller is stepped

    def validate(self) -> None:
        n = len(self.wheel_angles_deg)
        for name in ("wheel_angles_deg", "wheel_signs", "deadband"):
            values = getattr(self, name)
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"{name} must be finite numbers, got {list(values)}")
        if len(self.wheel_signs) != n:
            raise ValueError(f"wheel_signs has {len(self.wheel_signs)} values for {n} wheels")
        if len(self.deadband) != n:
            raise ValueError(f"deadband has {len(self.deadband)} values for {n} wheels")
        if any(not 0.0 <= d < 0.9 for d in self.deadband):
            raise ValueError(f"deadband values must be in [0, 0.9), got {list(self.deadband)}")
        for name in (
            "base_radius",
            "wheel_radius",
            "max_wheel_rate",
            "max_wheel_accel",
            "max_linear_speed",
            "max_angular_speed",
            "command_timeout",
        ):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a number > 0, got {value}")
        if not 1.0 <= self.control_rate_hz <= 1000.0:
            raise ValueError(f"control_rate_hz must be in [1, 1000], got {self.control_rate_hz}")
        if self.command_timeout < 2.0 / self.control_rate_hz:
            raise ValueError(
                f"command_timeout {self.command_timeout} s must be at least two control "
                f"periods ({2.0 / self.control_rate_hz:g} s at {self.control_rate_hz:g} Hz)"
            )
        self.geometry()  # angles that cannot make every twist, bad signs: ValueError

    @property
    def n_wheels(self) -> int:
        return len(self.wheel_angles_deg)

    @property
    def control_period(self) -> float:
        return 1.0 / self.control_rate_hz

    def geometry(self) -> KiwiGeometry:
        return KiwiGeometry(
            wheel_angles_deg=self.wheel_angles_deg,
            base_radius=self.base_radius,
            wheel_radius=self.wheel_radius,
            signs=self.wheel_signs,
        )
