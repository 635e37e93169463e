"""A fake of the part of the ``lgpio`` module that the gpio motor backend uses.

It simulates one gpiochip: lines are claimed, written and PWM-ed with lgpio's signatures,
argument ranges and errors (``error("GPIO busy")``, ``error("GPIO not allocated")`` ...), and
every line records its level, software-PWM frequency and duty. The backend's real code path
runs against it (tests, ``fleetmap motors --fake-gpio``).

Like real hardware, a released line keeps its last level, and a line whose PWM is stopped
or released mid-cycle is taken to be high (the worst case), so only a backend that drives
its pins low before letting go leaves :meth:`FakeLgpio.duty` at zero. With ``state_path``
the chip's state is rewritten (atomically) to a JSON file on every change, so a test can
read what the pins were when a process ended, however it ended.
"""

from __future__ import annotations

import json
import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from protocol.persist import atomic_write_bytes

__all__ = ["FakeLgpio", "FakeLgpioError", "Line", "read_state"]


class FakeLgpioError(Exception):
    """What ``lgpio.error`` is: raised with lgpio's error text."""


@dataclass
class Line:
    level: int = 0
    pwm_hz: float = 0.0  # 0: no PWM running
    pwm_duty: float = 0.0  # percent, as lgpio takes it
    owner: int | None = None  # handle that claimed it
    writes: int = 0
    toggles: int = 0
    peak: float = 0.0  # the highest level or PWM duty set since the line was claimed

    @property
    def duty(self) -> float:
        """Fraction of time the line is high."""
        if self.pwm_hz > 0:
            return self.pwm_duty / 100.0
        return float(self.level)


class FakeLgpio:
    """One fake gpiochip ``chip`` with ``n_lines`` lines; ``busy`` maps lines that another
    user holds (e.g. ``{14: "serial0"}``) to that user's name."""

    error = FakeLgpioError

    def __init__(
        self,
        chip: int = 0,
        n_lines: int = 54,
        busy: Mapping[int, str] | None = None,
        state_path: str | Path | None = None,
        label: str = "fake-pinctrl",
    ) -> None:
        self.chip = chip
        self.n_lines = n_lines
        self.label = label
        self.busy = dict(busy or {})
        self.state_path = Path(state_path) if state_path is not None else None
        self.lines: dict[int, Line] = {}
        self.calls: deque[tuple[str, tuple[Any, ...]]] = deque(maxlen=100_000)  # newest last
        self._handles: set[int] = set()
        self._next_handle = 3
        self._lock = threading.Lock()
        self._save()

    # -- the lgpio API subset --------------------------------------------------------------

    def gpiochip_open(self, gpiochip: int) -> int:
        with self._lock:
            self.calls.append(("gpiochip_open", (gpiochip,)))
            if gpiochip != self.chip:
                raise FakeLgpioError("can not open gpiochip")
            handle = self._next_handle | (gpiochip << 16)
            self._next_handle += 1
            self._handles.add(handle)
            return handle

    def gpiochip_close(self, handle: int) -> int:
        with self._lock:
            self.calls.append(("gpiochip_close", (handle,)))
            self._check_handle(handle)
            for line in self.lines.values():
                if line.owner == handle:
                    self._release(line)
            self._handles.discard(handle)
            self._save()
            return 0

    def gpio_get_chip_info(self, handle: int) -> list[Any]:
        with self._lock:
            self._check_handle(handle)
            return [0, self.n_lines, f"gpiochip{self.chip}", self.label]

    def gpio_get_line_info(self, handle: int, gpio: int) -> list[Any]:
        with self._lock:
            self._check_handle(handle)
            self._check_gpio(gpio)
            line = self.lines.get(gpio)
            user = self.busy.get(gpio, "fleetmap" if line and line.owner is not None else "")
            flags = 1 if gpio in self.busy or (line and line.owner is not None) else 0
            return [0, gpio, flags, f"GPIO{gpio}", user]

    def gpio_claim_output(self, handle: int, gpio: int, level: int = 0, lFlags: int = 0) -> int:
        with self._lock:
            self.calls.append(("gpio_claim_output", (handle, gpio, level)))
            self._check_handle(handle)
            self._check_gpio(gpio)
            line = self.lines.setdefault(gpio, Line())
            if gpio in self.busy or (line.owner is not None and line.owner != handle):
                raise FakeLgpioError("GPIO busy")
            line.owner = handle
            line.pwm_hz, line.pwm_duty = 0.0, 0.0
            line.level = 1 if level else 0
            line.peak = float(line.level)
            self._save()
            return 0

    def gpio_write(self, handle: int, gpio: int, level: int) -> int:
        with self._lock:
            self.calls.append(("gpio_write", (handle, gpio, level)))
            line = self._owned(handle, gpio)
            new = 1 if level else 0
            if new != line.level:
                line.toggles += 1
            line.level = new
            line.writes += 1
            line.peak = max(line.peak, line.duty)
            self._save()
            return 0

    def gpio_read(self, handle: int, gpio: int) -> int:
        with self._lock:
            return self._owned(handle, gpio).level

    def tx_pwm(
        self,
        handle: int,
        gpio: int,
        pwm_frequency: float,
        pwm_duty_cycle: float,
        pulse_offset: int = 0,
        pulse_cycles: int = 0,
    ) -> int:
        with self._lock:
            self.calls.append(("tx_pwm", (handle, gpio, pwm_frequency, pwm_duty_cycle)))
            line = self._owned(handle, gpio)
            if pwm_frequency != 0 and not 0.1 <= pwm_frequency <= 10_000:
                raise FakeLgpioError("bad PWM frequency")
            if not 0 <= pwm_duty_cycle <= 100:
                raise FakeLgpioError("bad PWM dutycycle")
            if pwm_frequency == 0:
                self._stop_pwm(line)
            else:
                line.pwm_hz, line.pwm_duty = float(pwm_frequency), float(pwm_duty_cycle)
                line.peak = max(line.peak, line.duty)
            line.writes += 1
            self._save()
            return 1

    def gpio_free(self, handle: int, gpio: int) -> int:
        with self._lock:
            self.calls.append(("gpio_free", (handle, gpio)))
            self._release(self._owned(handle, gpio))
            self._save()
            return 0

    # -- inspection ------------------------------------------------------------------------

    def duty(self, gpio: int) -> float:
        """Fraction of time ``gpio`` is high (0 for a line never touched)."""
        with self._lock:
            line = self.lines.get(gpio)
            return line.duty if line else 0.0

    def claimed(self) -> list[int]:
        with self._lock:
            return sorted(g for g, line in self.lines.items() if line.owner is not None)

    @property
    def open_handles(self) -> int:
        return len(self._handles)

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return self._snapshot()

    # -- internals -------------------------------------------------------------------------

    def _snapshot(self) -> dict[str, Any]:
        return {
            "chip": self.chip,
            "open_handles": len(self._handles),
            "lines": {
                str(g): {**asdict(line), "duty": line.duty}
                for g, line in sorted(self.lines.items())
            },
        }

    def _save(self) -> None:
        if self.state_path is not None:
            data = json.dumps(self._snapshot(), sort_keys=True).encode()
            atomic_write_bytes(self.state_path, data, fsync=False)

    def _check_handle(self, handle: int) -> None:
        if handle not in self._handles:
            raise FakeLgpioError("unknown handle")

    def _check_gpio(self, gpio: int) -> None:
        if not 0 <= gpio < self.n_lines:
            raise FakeLgpioError("bad GPIO number")

    def _owned(self, handle: int, gpio: int) -> Line:
        self._check_handle(handle)
        self._check_gpio(gpio)
        line = self.lines.get(gpio)
        if line is None or line.owner != handle:
            raise FakeLgpioError("GPIO not allocated")
        return line

    @staticmethod
    def _stop_pwm(line: Line) -> None:
        if line.pwm_hz > 0 and line.pwm_duty > 0:
            line.level = 1  # stopped mid-cycle: could be high; assume the worst
        line.pwm_hz, line.pwm_duty = 0.0, 0.0

    def _release(self, line: Line) -> None:
        self._stop_pwm(line)
        line.owner = None  # the level stays where it was, as on a real line


def read_state(path: str | Path) -> dict[str, Any]:
    """The JSON state a :class:`FakeLgpio` with ``state_path`` wrote last."""
    return dict(json.loads(Path(path).read_text()))
