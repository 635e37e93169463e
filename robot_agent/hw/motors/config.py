"""The ``[motors]`` table (which backend) and ``[motors.gpio]`` (pins of the H-bridges).

Pin numbers are GPIO line offsets of ``/dev/gpiochip<chip>`` (BCM numbers on a Raspberry
Pi), one per wheel in the order of ``[drive] wheel_angles_deg``. Wirings (deploy/wiring.md):

``dir_pwm``  sign-magnitude: ``pwm_pins`` carry the PWM (EN/PWMA), ``dir_pins`` the
             direction (IN1/AIN1/DIR). Drivers with two direction inputs (L298N, TB6612)
             also get ``dir_inv_pins`` (IN2/AIN2), always driven opposite to ``dir_pins``.
``in1_in2``  two inputs per motor (BTS7960 RPWM/LPWM, L298N with EN jumpered, DRV8833): the
             PWM goes to ``in1_pins`` when driving forward, to ``in2_pins`` in reverse, the
             other input held low.

``enable_pin`` (optional) is driven high while the motors run and low on close (TB6612
STBY, BTS7960 R_EN+L_EN). ``heartbeat_pin`` (optional) toggles on every control step, for
a hardware circuit that cuts the enable when the toggling stops (process died or hung).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

__all__ = ["MOTOR_BACKENDS", "WIRINGS", "GpioMotorConfig", "MotorsConfig"]

MOTOR_BACKENDS = ("gpio", "sim")
WIRINGS = ("dir_pwm", "in1_in2")
MAX_LINE = 511  # sanity bound; the chip's real line count is checked at start-up

_PER_WHEEL = ("pwm_pins", "dir_pins", "dir_inv_pins", "in1_pins", "in2_pins")
_REQUIRED = {"dir_pwm": ("pwm_pins", "dir_pins"), "in1_in2": ("in1_pins", "in2_pins")}
_OPTIONAL = {"dir_pwm": ("dir_inv_pins",), "in1_in2": ()}


@dataclass(frozen=True)
class GpioMotorConfig:
    chip: int = 0  # /dev/gpiochip0: the 40-pin header (older Pi 5 kernels: 4)
    wiring: Literal["dir_pwm", "in1_in2"] = "dir_pwm"
    pwm_frequency: float = 1000.0  # Hz; lgpio's software PWM is steady up to ~1-2 kHz
    pwm_pins: tuple[int, ...] = ()
    dir_pins: tuple[int, ...] = ()
    dir_inv_pins: tuple[int, ...] = ()
    in1_pins: tuple[int, ...] = ()
    in2_pins: tuple[int, ...] = ()
    enable_pin: int | None = None
    heartbeat_pin: int | None = None

    def validate(self) -> None:
        """What the loader checks in every file: a table with no pins at all is fine (the
        example config has one); pins that are given must make sense."""
        self.check(require_pins=any(getattr(self, k) for k in _PER_WHEEL))

    def check(self, require_pins: bool = True) -> None:
        """Raise ValueError naming the bad key; with ``require_pins`` (the gpio backend) the
        wiring's pins must all be there."""
        if self.chip < 0:
            raise ValueError(f"chip must be >= 0, got {self.chip}")
        if not (100.0 <= self.pwm_frequency <= 10_000.0 and math.isfinite(self.pwm_frequency)):
            raise ValueError(
                f"pwm_frequency must be in [100, 10000] Hz (lgpio's range, and fast enough "
                f"for duty updates at the control rate), got {self.pwm_frequency}"
            )
        required, optional = _REQUIRED[self.wiring], _OPTIONAL[self.wiring]
        for key in _PER_WHEEL:
            if key not in required + optional and getattr(self, key):
                used = [w for w in WIRINGS if key in _REQUIRED[w] + _OPTIONAL[w]]
                raise ValueError(
                    f"{key} is only used with wiring = {used[0]!r} (wiring is {self.wiring!r})"
                )
        for key in required:
            if require_pins and not getattr(self, key):
                raise ValueError(
                    f"wiring {self.wiring!r} needs {' and '.join(required)}, one pin per "
                    f"wheel; {key} is empty"
                )
        n = len(getattr(self, required[0]))
        for key in required + optional:
            pins = getattr(self, key)
            if pins and len(pins) != n:
                raise ValueError(f"{key} has {len(pins)} pins but {required[0]} has {n}")
        seen: dict[int, str] = {}
        for role, pin in self.pin_roles():
            if not 0 <= pin <= MAX_LINE:
                raise ValueError(f"{role} = {pin} is not a GPIO line number (0..{MAX_LINE})")
            if pin in seen:
                raise ValueError(f"pin {pin} is used twice: {seen[pin]} and {role}")
            seen[pin] = role

    @property
    def n_wheels(self) -> int:
        return len(getattr(self, _REQUIRED[self.wiring][0]))

    def pin_roles(self) -> list[tuple[str, int]]:
        """Every configured pin with the config key that names it, e.g. ``("dir_pins[2]", 25)``."""
        roles = [(f"{key}[{i}]", p) for key in _PER_WHEEL for i, p in enumerate(getattr(self, key))]
        if self.enable_pin is not None:
            roles.append(("enable_pin", self.enable_pin))
        if self.heartbeat_pin is not None:
            roles.append(("heartbeat_pin", self.heartbeat_pin))
        return roles


@dataclass(frozen=True)
class MotorsConfig:
    backend: Literal["gpio", "sim"] = "sim"
    gpio: GpioMotorConfig = field(default_factory=GpioMotorConfig)

    def validate(self) -> None:
        if self.backend == "gpio":
            try:
                self.gpio.check()
            except ValueError as e:
                raise ValueError(f"backend 'gpio': [motors.gpio] {e}") from e
