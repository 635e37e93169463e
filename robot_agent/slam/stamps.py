"""Scan stamps as they come: which gaps between them the motion model may believe.

Real stamps lie. Logs stall (every stamp equal, or zero, or printed with six significant
digits), run backwards, wrap at 2^32; a Raspberry Pi has no real-time clock and its wall
clock jumps at the first NTP sync. A gap the SLAM believes scales every velocity it
extrapolates, so one bad gap throws the prediction far off (a zero gap: an infinite
velocity, clamped; a gap ten times too long: ten scans' motion at once).

:class:`StampGuard` keeps the median of the recent positive gaps (the scan period) and
believes a new gap only when it is positive, not shorter than half of what the scan's own
beams took to measure (a lidar cannot start a revolution before the last one ended), the
stream is steady (the recent gaps' median absolute deviation is within ``spread`` of
the period: a logger that kept only some scans, or random stamps, has no scan rate to
extrapolate with), and the gap is within ``[1 / tolerance, tolerance]`` times the median,
or the same around a few whole periods (dropped scans: the lidar kept turning, and the
velocity is extrapolated over the time it took).
Any other gap is counted by its fault and replaced by the period: the motion model then
predicts the motion of one period (for a stream without a rate: the last scan-to-scan
step) and the matcher, or the correlative search if the match is not excellent, finds the
rest. A long pause in a steady stream (more than ``_MAX_DROPPED`` scans missing, or a clock
that jumped) is a gap far from the median too: it is not extrapolated over, which is
right while the robot stands or moves slowly, and the time it claims bounds the motion a
recovery may accept
(:attr:`Interval.possible`); a gap that is <= 0 or random bounds nothing.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass
from typing import Any

__all__ = ["FAULTS", "Interval", "StampGuard"]

FAULTS = ("non_positive", "too_short", "unsteady", "off_median")
_MAX_DROPPED = 15  # a longer run of missing scans is a pause: not extrapolated over


@dataclass(frozen=True)
class Interval:
    dt: float  # seconds the motion model uses between the last scan and this one
    gap: float  # the stamps' gap as they claim it
    fault: str | None  # why the gap was not believed (one of FAULTS), None: believed

    @property
    def possible(self) -> float:
        """The longest time the robot may have moved since the last scan: the gap used, or
        the claimed one when that is longer and off the median only (a pause may be
        real); unbounded (inf) when the stamps say nothing about the time."""
        if self.fault is None:
            return self.dt
        if self.fault == "off_median":
            return max(self.dt, self.gap)
        return math.inf


class StampGuard:
    """Believed gaps between consecutive scans. ``tolerance`` > 1: how far from the median
    gap a gap may be; ``spread``: the largest median absolute deviation of the recent gaps,
    relative to their median, of a steady stream; ``window``: how many positive gaps the
    median is taken over; ``default_dt``: the period assumed before any positive gap (when
    the scans carry no beam times)."""

    def __init__(
        self,
        tolerance: float = 1.3,
        spread: float = 0.2,
        window: int = 31,
        default_dt: float = 1.0,
    ) -> None:
        if not tolerance > 1.0:
            raise ValueError(f"StampGuard: tolerance must be > 1, got {tolerance!r}")
        if window < 1 or not default_dt > 0.0 or not spread > 0.0:
            raise ValueError("StampGuard: window must be >= 1, default_dt and spread > 0")
        self.tolerance = tolerance
        self.spread = spread
        self.default_dt = default_dt
        self.last: float | None = None
        self.gaps: deque[float] = deque(maxlen=window)
        self.faults: dict[str, int] = dict.fromkeys(FAULTS, 0)

    @property
    def period(self) -> float | None:
        """The median recent positive gap (None before any)."""
        return statistics.median(self.gaps) if self.gaps else None

    def steady(self) -> bool:
        """Whether the recent gaps have a rate (too few of them count as steady)."""
        period = self.period
        if period is None or len(self.gaps) < 5:
            return True
        deviation = statistics.median(abs(g - period) for g in self.gaps)
        return deviation <= self.spread * period

    def check(self, stamp: float, span: float = 0.0) -> Interval | None:
        """The interval from the last scan to the one at ``stamp`` whose beams took
        ``span`` seconds (0: unknown); None for the first scan."""
        last, self.last = self.last, stamp
        if last is None:
            return None
        gap = stamp - last
        period = self.period
        nominal = period if period is not None else (span if span > 0.0 else self.default_dt)
        fault: str | None = None
        if not gap > 0.0:
            fault = "non_positive"
        elif span > 0.0 and gap < 0.5 * span:
            fault = "too_short"
        else:
            self.gaps.append(gap)
            if not self.steady():
                fault = "unsteady"
            elif period is not None and not self._on_rate(gap, period):
                fault = "off_median"
        if fault is not None:
            self.faults[fault] += 1
            return Interval(nominal, gap, fault)
        return Interval(gap, gap, None)

    def _on_rate(self, gap: float, period: float) -> bool:
        """Whether ``gap`` is the period, or a few whole periods (scans the driver or
        the logger dropped while the lidar kept turning), within the tolerance."""
        ratio = gap / period
        if ratio < 1.0:
            return ratio * self.tolerance >= 1.0
        k = round(ratio)
        return k <= _MAX_DROPPED + 1 and abs(ratio - k) <= self.tolerance - 1.0

    @property
    def total_faults(self) -> int:
        return sum(self.faults.values())

    def state_dict(self) -> dict[str, Any]:
        return {"last": self.last, "gaps": list(self.gaps), "faults": dict(self.faults)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        last = state.get("last")
        self.last = None if last is None else float(last)
        self.gaps.clear()
        self.gaps.extend(float(g) for g in state.get("gaps", []) if float(g) > 0.0)
        faults = state.get("faults", {})
        if not isinstance(faults, dict):
            raise ValueError(f"stamps.faults must be a mapping, got {faults!r}")
        self.faults = {k: int(faults.get(k, 0)) for k in FAULTS}
