"""Timed poses: the ground-truth (and odometry) record of a simulated base.

Poses are appended in time order and can be looked up at any times: linear interpolation
of x, y and of the *unwrapped* heading (so a turn through +-pi interpolates the short way
it was actually driven). Safe to read from one thread while another appends (the RPLIDAR
emulator's scene runs on the emulator's thread).
"""

from __future__ import annotations

import threading

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import wrap, wrap_array

__all__ = ["PoseHistory"]

FloatArray = NDArray[np.float64]


class PoseHistory:
    """Append-only (t, x, y, theta) samples; ``capacity`` bounds memory for long real-time
    runs (the oldest samples are dropped, at least ``capacity`` are kept)."""

    def __init__(self, capacity: int | None = None, max_extrapolation: float = 0.25) -> None:
        if capacity is not None and capacity < 2:
            raise ValueError("PoseHistory capacity must be at least 2")
        self.capacity = capacity
        self.max_extrapolation = max_extrapolation
        self._lock = threading.Lock()
        self._data = np.empty((1024, 4), dtype=np.float64)  # t, x, y, unwrapped theta
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def append(self, t: float, x: float, y: float, theta: float) -> None:
        with self._lock:
            n = self._n
            if n and t < self._data[n - 1, 0]:
                raise ValueError(
                    f"pose at t={t} is older than the last one ({self._data[n - 1, 0]})"
                )
            if n == self._data.shape[0]:
                self._make_room()
                n = self._n
            if n:
                prev = float(self._data[n - 1, 3])
                theta = prev + wrap(theta - prev)
            self._data[n] = (t, x, y, theta)
            self._n = n + 1

    def _make_room(self) -> None:
        n = self._n
        if self.capacity is not None and n >= 2 * self.capacity:
            keep = self._data[n - self.capacity : n].copy()
            self._data[: self.capacity] = keep
            self._n = self.capacity
            return
        grown = np.empty((2 * self._data.shape[0], 4), dtype=np.float64)
        grown[:n] = self._data[:n]
        self._data = grown

    @property
    def last(self) -> tuple[float, float, float, float]:
        """(t, x, y, theta) of the newest sample."""
        with self._lock:
            if not self._n:
                raise LookupError("no poses recorded yet")
            t, x, y, th = self._data[self._n - 1].tolist()
        return t, x, y, wrap(th)

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Copies of (t, x, y, theta) with theta wrapped into (-pi, pi]."""
        with self._lock:
            d = self._data[: self._n].copy()
        return d[:, 0], d[:, 1], d[:, 2], wrap_array(d[:, 3])

    def at(self, times: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(x, y, theta) at ``times`` (any shape). Before the first sample: the first pose;
        after the last: extrapolated at the last velocity for up to ``max_extrapolation``
        seconds, then held."""
        tq = np.asarray(times, dtype=np.float64)
        if tq.size == 0:
            return tq.copy(), tq.copy(), tq.copy()
        with self._lock:
            n = self._n
            if not n:
                raise LookupError("no poses recorded yet")
            # only the samples from just before the earliest query time are needed
            lo = int(np.searchsorted(self._data[:n, 0], float(np.min(tq)), side="right"))
            d = self._data[min(max(0, lo - 1), max(0, n - 2)) : n].copy()
        t = d[:, 0]
        out = [np.interp(tq, t, d[:, k]) for k in (1, 2, 3)]
        if d.shape[0] >= 2 and t[-1] > t[-2]:
            ahead = np.clip(tq - t[-1], 0.0, self.max_extrapolation)
            rate = (d[-1, 1:] - d[-2, 1:]) / (t[-1] - t[-2])
            out = [o + ahead * rate[k] for k, o in enumerate(out)]
        return out[0], out[1], wrap_array(out[2])
