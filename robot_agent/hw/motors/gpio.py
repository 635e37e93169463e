"""The ``gpio`` motor backend: H-bridges on a Raspberry Pi through ``lgpio``.

``lgpio`` (optional extra ``pi``) is imported only when this backend
is built; any module with the same functions can be injected instead
(:class:`~robot_agent.sim.devices.fake_gpio.FakeLgpio` in tests). Everything that can
be wrong is found in the constructor: a missing library, a chip that does not open,
a pin the chip does not have, a pin used twice or held by another user. Each pin is
claimed as an output driven low, then the enable pin (if any) is raised.

Duties use lgpio's software-timed PWM (``tx_pwm``), written only when they change; a zero
duty stops the PWM and drives the line low, so a stopped wheel is a static low level, not
a 0 % PWM. ``close()`` drops the enable first, then every PWM, direction and heartbeat
line, frees them and closes the chip; it is safe to call twice and never raises.
"""

from __future__ import annotations

import importlib
import logging
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from robot_agent.hw.motors.config import GpioMotorConfig
from robot_agent.hw.motors.errors import MotorError, MotorSetupError

__all__ = ["GpioMotors", "import_lgpio"]

log = logging.getLogger(__name__)

INSTALL_HINT = "install it with `pip install 'fleetmap[pi]'` (or `sudo apt install python3-lgpio`)"


def import_lgpio(importer: Callable[[str], Any] = importlib.import_module) -> Any:
    """The real ``lgpio`` module, or a :class:`MotorSetupError` saying what to do."""
    try:
        return importer("lgpio")
    except ImportError as e:
        raise MotorSetupError(
            f"[motors] backend = 'gpio' needs the lgpio module, which is missing ({e}); "
            f"{INSTALL_HINT}"
        ) from e
    except OSError as e:
        # lgpio opens a notification pipe (.lgd-nfy*) in the current directory on import
        raise MotorSetupError(
            f"importing lgpio failed: {e}; lgpio creates its notification pipe in the "
            f"current directory ({os.getcwd()}), which must be writable: start the agent "
            "from a writable WorkingDirectory (e.g. systemd StateDirectory)"
        ) from e


@dataclass
class _Wheel:
    forward_pin: int  # carries the PWM (dir_pwm) / gets the PWM going forward (in1_in2)
    reverse_pin: int | None  # in1_in2: gets the PWM in reverse
    dir_pin: int | None  # dir_pwm: high = forward
    dir_inv_pin: int | None  # dir_pwm: driven opposite to dir_pin
    forward: bool = True


class GpioMotors:
    """:class:`~robot_agent.hw.interfaces.MotorDriver` on GPIO lines (see motor_config)."""

    def __init__(self, cfg: GpioMotorConfig, n_wheels: int, *, lib: Any = None) -> None:
        try:
            cfg.check()
        except ValueError as e:
            raise MotorSetupError(f"[motors.gpio] {e}") from e
        if cfg.n_wheels != n_wheels:
            key = "pwm_pins" if cfg.wiring == "dir_pwm" else "in1_pins"
            raise MotorSetupError(
                f"[motors.gpio] {key} has {cfg.n_wheels} pins but the base has {n_wheels} "
                "wheels ([drive] wheel_angles_deg)"
            )
        self.cfg = cfg
        self._lib = lib if lib is not None else import_lgpio()
        self._error: type[BaseException] = getattr(self._lib, "error", OSError)
        self._wheels = self._wheels_of(cfg)
        self._roles = {pin: role for role, pin in cfg.pin_roles()}
        self._pwm_pins = [w.forward_pin for w in self._wheels] + [
            w.reverse_pin for w in self._wheels if w.reverse_pin is not None
        ]
        self._duty_pct: dict[int, float] = {}  # last PWM duty written per pin
        self._claimed: list[int] = []
        self._heartbeat_level = 0
        self._closed = False
        self._handle = self._open_chip()
        try:
            self._check_lines()
            for role, pin in cfg.pin_roles():
                self._claim(role, pin)
            if cfg.enable_pin is not None:
                self._lib.gpio_write(self._handle, cfg.enable_pin, 1)
        except BaseException:
            self._release_all()
            raise
        log.info(
            "gpio motors on gpiochip%d: wiring %s, %g Hz PWM, pins %s",
            cfg.chip,
            cfg.wiring,
            cfg.pwm_frequency,
            ", ".join(f"{r}={p}" for r, p in cfg.pin_roles()),
        )

    # -- MotorDriver -----------------------------------------------------------------------

    def set_duty(self, duties: tuple[float, ...]) -> None:
        if self._closed:
            raise MotorError("gpio motors are closed")
        self._check_duties(duties)
        try:
            for wheel, d in zip(self._wheels, duties, strict=True):
                self._drive(wheel, d)
            if self.cfg.heartbeat_pin is not None:
                self._heartbeat_level ^= 1
                self._lib.gpio_write(self._handle, self.cfg.heartbeat_pin, self._heartbeat_level)
        except self._error as e:
            raise MotorError(f"gpio write on gpiochip{self.cfg.chip} failed: {e}") from e

    def stop(self) -> None:
        if self._closed:
            return
        try:
            for pin in self._pwm_pins:
                self._pwm(pin, 0.0)
        except self._error as e:
            raise MotorError(f"gpio write on gpiochip{self.cfg.chip} failed: {e}") from e

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._release_all()
        log.info("gpio motors closed: every motor pin low and released")

    # -- set-up ----------------------------------------------------------------------------

    @staticmethod
    def _wheels_of(cfg: GpioMotorConfig) -> list[_Wheel]:
        if cfg.wiring == "in1_in2":
            pairs = zip(cfg.in1_pins, cfg.in2_pins, strict=True)
            return [_Wheel(a, b, None, None) for a, b in pairs]
        inv: Sequence[int | None] = cfg.dir_inv_pins or [None] * len(cfg.pwm_pins)
        return [
            _Wheel(p, None, d, i) for p, d, i in zip(cfg.pwm_pins, cfg.dir_pins, inv, strict=True)
        ]

    def _open_chip(self) -> int:
        try:
            return int(self._lib.gpiochip_open(self.cfg.chip))
        except self._error as e:
            raise MotorSetupError(
                f"[motors.gpio] chip = {self.cfg.chip}: cannot open /dev/gpiochip{self.cfg.chip} "
                f"({e}); check which chip drives the header (`gpiodetect`: pinctrl-bcm2711 or "
                "pinctrl-rp1; older Pi 5 kernels number it 4) and that the service user is in "
                "the 'gpio' group"
            ) from e

    def _check_lines(self) -> None:
        info = self._lib.gpio_get_chip_info(self._handle)
        n_lines, name = int(info[1]), str(info[2])
        for role, pin in self.cfg.pin_roles():
            if pin >= n_lines:
                raise MotorSetupError(
                    f"[motors.gpio] {role} = {pin}: {name} has only {n_lines} lines "
                    f"(0..{n_lines - 1})"
                )

    def _claim(self, role: str, pin: int) -> None:
        try:
            self._lib.gpio_claim_output(self._handle, pin, 0)
        except self._error as e:
            holder = self._holder(pin)
            raise MotorSetupError(
                f"[motors.gpio] {role} = {pin}: cannot claim GPIO {pin} as an output ({e})"
                + (f"; it is held by {holder!r}" if holder else "")
            ) from e
        self._claimed.append(pin)
        self._duty_pct[pin] = 0.0

    def _holder(self, pin: int) -> str:
        try:
            return str(self._lib.gpio_get_line_info(self._handle, pin)[4])
        except (self._error, IndexError, TypeError):
            return ""

    # -- driving ---------------------------------------------------------------------------

    def _check_duties(self, duties: Sequence[float]) -> None:
        if len(duties) != len(self._wheels):
            raise ValueError(f"expected {len(self._wheels)} duties, got {len(duties)}")
        for i, d in enumerate(duties):
            if not (math.isfinite(d) and -1.0 <= d <= 1.0):
                raise ValueError(f"duty of wheel {i + 1} must be in [-1, 1], got {d}")

    def _drive(self, w: _Wheel, duty: float) -> None:
        pct = round(abs(duty) * 100.0, 2)
        forward = w.forward if pct == 0.0 else duty > 0
        if w.reverse_pin is not None:  # in1_in2
            active, idle = (
                (w.forward_pin, w.reverse_pin) if forward else (w.reverse_pin, w.forward_pin)
            )
            self._pwm(idle, 0.0)  # the other input first: never both driven
            self._pwm(active, pct)
        else:  # dir_pwm
            starting = self._duty_pct[w.forward_pin] == 0.0 and pct > 0.0
            if forward != w.forward:
                self._pwm(w.forward_pin, 0.0)  # never switch direction under power
            if forward != w.forward or starting:
                self._direction(w, forward)
            self._pwm(w.forward_pin, pct)
        w.forward = forward

    def _direction(self, w: _Wheel, forward: bool) -> None:
        if w.dir_pin is not None:
            self._lib.gpio_write(self._handle, w.dir_pin, int(forward))
        if w.dir_inv_pin is not None:
            self._lib.gpio_write(self._handle, w.dir_inv_pin, int(not forward))

    def _pwm(self, pin: int, pct: float) -> None:
        if self._duty_pct.get(pin) == pct:
            return
        if pct == 0.0:
            self._lib.tx_pwm(self._handle, pin, 0, 0)
            self._lib.gpio_write(self._handle, pin, 0)
        else:
            self._lib.tx_pwm(self._handle, pin, self.cfg.pwm_frequency, pct)
        self._duty_pct[pin] = pct

    # -- teardown --------------------------------------------------------------------------

    def _release_all(self) -> None:
        """Enable low, every PWM stopped and low, every line low, freed; chip closed. Each
        step is tried even if an earlier one failed; failures are logged, never raised."""
        h, lib = self._handle, self._lib
        order = [p for p in [self.cfg.enable_pin] if p is not None and p in self._claimed]
        order += [p for p in self._claimed if p not in order]
        pwm = set(self._pwm_pins)
        for pin in order:
            steps: list[tuple[str, tuple[int, ...]]] = []
            if pin in pwm:
                steps.append(("tx_pwm", (h, pin, 0, 0)))
            steps += [("gpio_write", (h, pin, 0)), ("gpio_free", (h, pin))]
            for fn, args in steps:
                try:
                    getattr(lib, fn)(*args)
                except self._error as e:
                    log.error("motor pin %s = %d: %s failed: %s", self._roles[pin], pin, fn, e)
        self._claimed.clear()
        try:
            lib.gpiochip_close(h)
        except self._error as e:
            log.error("closing gpiochip%d failed: %s", self.cfg.chip, e)
