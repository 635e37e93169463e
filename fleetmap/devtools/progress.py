"""A dependency-free progress bar on stderr for long offline work (replays, benchmarks)."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator, Sized
from typing import TextIO, TypeVar

__all__ = ["Progress", "progress"]

T = TypeVar("T")


class Progress:
    """``with Progress(total, "replay") as bar: bar.update(1)``; redraws at most 10x/s.

    On a terminal it redraws one line; otherwise (CI logs) it prints a line every 10%.
    """

    def __init__(
        self, total: int | None, label: str = "", stream: TextIO | None = None, enabled: bool = True
    ) -> None:
        self.total = total
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.n = 0
        self.info = ""
        self._t0 = time.monotonic()
        self._last_draw = 0.0
        self._last_decile = -1
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, n: int = 1, info: str | None = None) -> None:
        self.n += n
        if info is not None:
            self.info = info
        self._draw(final=False)

    def close(self) -> None:
        self._draw(final=True)

    def _line(self) -> str:
        elapsed = time.monotonic() - self._t0
        rate = self.n / elapsed if elapsed > 0 else 0.0
        if self.total:
            frac = min(self.n / self.total, 1.0)
            filled = int(frac * 30)
            eta = (self.total - self.n) / rate if rate > 0 else 0.0
            bar = "#" * filled + "-" * (30 - filled)
            text = (
                f"{self.label} [{bar}] {self.n}/{self.total} {frac:4.0%} {rate:.1f}/s "
                f"eta {eta:.0f}s"
            )
        else:
            text = f"{self.label} {self.n} {rate:.1f}/s {elapsed:.0f}s"
        return f"{text} {self.info}".rstrip()

    def _draw(self, *, final: bool) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if self._tty:
            if final or now - self._last_draw >= 0.1:
                self._last_draw = now
                self.stream.write("\r\x1b[K" + self._line() + ("\n" if final else ""))
                self.stream.flush()
            return
        decile = int(10 * self.n / self.total) if self.total else -1
        if final or (self.total and decile > self._last_decile):
            self._last_decile = decile
            self.stream.write(self._line() + "\n")
            self.stream.flush()


def progress(
    items: Iterable[T], total: int | None = None, label: str = "", enabled: bool = True
) -> Iterator[T]:
    """Wrap an iterable with a :class:`Progress` bar."""
    if total is None and isinstance(items, Sized):
        total = len(items)
    with Progress(total, label, enabled=enabled) as bar:
        for item in items:
            yield item
            bar.update(1)
