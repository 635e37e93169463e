"""Command watchdog: how old the last accepted command is, on an injected clock.

A command older than ``timeout`` is stale and the base must stop (ros2_controllers'
``cmd_vel_timeout``, default 0.5 s). The watchdog only keeps time; the controller decides
what stale means for the wheels.
"""

from __future__ import annotations

import math

__all__ = ["CommandWatchdog"]


class CommandWatchdog:
    def __init__(self, timeout: float = 0.5) -> None:
        if not (timeout > 0 and math.isfinite(timeout)):
            raise ValueError(f"timeout must be > 0 s, got {timeout}")
        self.timeout = timeout
        self._last: float | None = None

    def feed(self, now: float) -> None:
        """A command was accepted at ``now``."""
        self._last = now

    def clear(self) -> None:
        """Forget the last command (after an e-stop re-arm: a new command is needed)."""
        self._last = None

    def age(self, now: float) -> float | None:
        """Seconds since the last command, or None if there was none."""
        if self._last is None:
            return None
        return max(0.0, now - self._last)

    def fresh(self, now: float) -> bool:
        """True while the last command is at most ``timeout`` old."""
        age = self.age(now)
        return age is not None and age <= self.timeout
