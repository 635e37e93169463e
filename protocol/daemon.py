"""Pieces of the daemon main-loop pattern shared by robot-agent and merge-server.

Signal handlers only set an event; the loop paces itself on ``time.monotonic`` and reports
when it lags; hot-path problems are logged at most once per interval with a count.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from types import FrameType
from typing import Generic, TypeVar

T = TypeVar("T")

__all__ = ["Mailbox", "Pacer", "RateLimitedLog", "configure_logging", "stop_on_signals"]


@contextmanager
def stop_on_signals(
    stop: threading.Event, signals: tuple[int, ...] = (signal.SIGTERM, signal.SIGINT)
) -> Iterator[None]:
    """Within the block, SIGTERM/SIGINT set ``stop`` (previous handlers are restored after).

    Only works in the main thread; elsewhere (tests running ``main()`` in a thread) it is a
    no-op and the caller sets ``stop`` itself.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []

    def handler(signum: int, frame: FrameType | None) -> None:
        received.append(signum)
        stop.set()

    old = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@dataclass
class Pacer:
    """Runs a loop at ``period`` seconds on a monotonic clock and counts lagging ticks."""

    period: float
    clock: Callable[[], float] = time.monotonic
    lag_tolerance: float = 0.5  # a tick later than period * (1 + tolerance) counts as lag
    lagged: int = 0
    ticks: int = 0
    _next: float | None = None

    def wait(self, stop: threading.Event) -> bool:
        """Sleep until the next tick (or until ``stop``); returns False when stopping."""
        now = self.clock()
        if self._next is None:
            self._next = now
        self._next += self.period
        delay = self._next - now
        if delay < -self.period * self.lag_tolerance:
            self.lagged += 1
            self._next = now  # don't try to catch up a backlog of ticks
            delay = 0.0
        self.ticks += 1
        if delay > 0:
            return not stop.wait(delay)
        return not stop.is_set()


@dataclass
class RateLimitedLog:
    """Log a recurring problem at most once per ``interval`` seconds, with a count."""

    logger: logging.Logger
    interval: float = 10.0
    clock: Callable[[], float] = time.monotonic
    _last: dict[str, float] = field(default_factory=dict)
    _suppressed: dict[str, int] = field(default_factory=dict)

    def __call__(self, level: int, key: str, msg: str, *args: object) -> None:
        now = self.clock()
        last = self._last.get(key)
        if last is not None and now - last < self.interval:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        n = self._suppressed.pop(key, 0)
        self._last[key] = now
        suffix = f" ({n} similar suppressed)" if n else ""
        self.logger.log(level, msg + suffix, *args)


def configure_logging(level: str | int = "INFO", *, robot_id: str | None = None) -> None:
    """One stderr handler for the process (journald captures it); call once in ``main()``."""
    fmt = "%(asctime)s %(levelname)s %(name)s: %(message)s"
    if robot_id:
        fmt = f"%(asctime)s %(levelname)s [{robot_id}] %(name)s: %(message)s"
    logging.basicConfig(
        level=level if isinstance(level, int) else level.upper(), format=fmt, force=True
    )


class Mailbox(Generic[T]):
    """A one-slot hand-off between threads where the latest item wins: ``put`` never
    blocks (it replaces an unread item and counts it as dropped); ``get`` waits."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: T | None = None
        self._full = False
        self.dropped = 0

    def put(self, item: T) -> None:
        with self._cond:
            if self._full:
                self.dropped += 1
            self._item, self._full = item, True
            self._cond.notify()

    def get(self, timeout: float | None = None) -> T | None:
        """The pending item (clearing the slot), or None after ``timeout`` seconds."""
        with self._cond:
            if not self._full:
                self._cond.wait(timeout)
            if not self._full:
                return None
            item, self._item, self._full = self._item, None, False
            return item

    def pending(self) -> bool:
        with self._cond:
            return self._full
