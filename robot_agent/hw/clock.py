"""Clocks the lidar driver and its emulator run on: the system's, or a virtual one for tests.

A clock tells the time and waits on a stop event; a virtual clock's wait advances its time
instead of sleeping, so a driver and an emulator sharing one run minutes of device life in
milliseconds, deterministically.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable

__all__ = ["Clock", "SystemClock", "VirtualClock"]


@runtime_checkable
class Clock(Protocol):
    def now(self) -> float: ...

    def wait(self, event: threading.Event, seconds: float) -> bool:
        """Wait up to ``seconds`` for ``event``; returns whether it is set."""
        ...


class SystemClock:
    """``time.monotonic`` and a real wait."""

    def now(self) -> float:
        return time.monotonic()

    def wait(self, event: threading.Event, seconds: float) -> bool:
        return event.wait(max(0.0, seconds))


class VirtualClock:
    """Time that moves only when someone advances it (a wait advances it by its length)."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def advance(self, seconds: float) -> float:
        with self._lock:
            self._t += max(0.0, seconds)
            return self._t

    def advance_to(self, t: float) -> float:
        with self._lock:
            self._t = max(self._t, t)
            return self._t

    def wait(self, event: threading.Event, seconds: float) -> bool:
        if event.is_set():
            return True
        self.advance(seconds)
        time.sleep(0)  # let other threads run, as a real wait would
        return event.is_set()
