"""The serial line from device to host: bytes take 10 bit times each (8N1) to arrive."""

from __future__ import annotations

import math
from collections import deque

__all__ = ["Line"]


class Line:
    """A FIFO of ``(emit time, bytes)`` drained at ``baud / 10`` bytes per second.

    ``paced=False`` delivers bytes at their emit time (a link faster than the device)."""

    def __init__(self, baud: int, paced: bool = True) -> None:
        self.baud = baud
        self.paced = paced
        self._queue: deque[tuple[float, bytes]] = deque()
        self._free_at = -math.inf  # when the line finishes the byte it is sending
        self._frozen_until = -math.inf
        self.queued = 0

    @property
    def byte_time(self) -> float:
        return 10.0 / self.baud

    def send(self, t: float, data: bytes) -> None:
        if data:
            self._queue.append((t, bytes(data)))
            self.queued += len(data)

    def freeze(self, until: float) -> None:
        """Stop delivering (a stalled transmitter) until ``until``; what is queued waits."""
        self._frozen_until = max(self._frozen_until, until)

    def clear(self) -> None:
        self._queue.clear()
        self.queued = 0

    def pump(self, t: float) -> bytes:
        """Bytes completely received by time ``t``."""
        out = bytearray()
        while self._queue:
            t_emit, data = self._queue[0]
            begin = max(t_emit, self._free_at, self._frozen_until)
            if not self.paced:
                if begin > t:
                    break
                out += data
                self._free_at = begin
                self._queue.popleft()
                continue
            n = min(len(data), int((t - begin) / self.byte_time + 1e-9))
            if n <= 0:
                break
            out += data[:n]
            self._free_at = begin + n * self.byte_time
            self._queue.popleft()
            if n < len(data):
                self._queue.appendleft((self._free_at, data[n:]))
                break
        self.queued -= len(out)
        return bytes(out)

    def next_arrival(self) -> float | None:
        """When the next byte will have arrived, if any is queued."""
        if not self._queue:
            return None
        begin = max(self._queue[0][0], self._free_at, self._frozen_until)
        return begin if not self.paced else begin + self.byte_time
