"""A device that answers from a capture (:mod:`robot_agent.hw.rplidar.capture`).

``rplidaremu://?replay=FILE`` serves it behind the same fake serial port as the emulator, so
the real driver talks to the bytes a real unit sent. Each host write is matched with the
next identical request in the capture (searching on from the last match, then from the
start: a reconnect asks the same questions again); the device bytes recorded after that
request, up to the next request, arrive with the recorded delays. A request the capture has
no answer for fails the write with an error naming the request and the file. Replay ends
where the capture does: after the last recorded bytes the device is silent.
"""

from __future__ import annotations

from collections.abc import Callable

import serial

from robot_agent.hw.rplidar.capture import Capture
from robot_agent.hw.rplidar.protocol import Command
from robot_agent.sim.devices.rplidar.line import Line

__all__ = ["ReplayDevice", "describe_request"]


def describe_request(data: bytes) -> str:
    """``A5 20 (SCAN)``: the bytes of a request and the command they name."""
    text = data[:16].hex(" ").upper() + (" ..." if len(data) > 16 else "")
    if len(data) >= 2 and data[0] == 0xA5:
        try:
            return f"{text} ({Command(data[1]).name})"
        except ValueError:
            return f"{text} (command 0x{data[1]:02X})"
    return text


class ReplayDevice:
    def __init__(self, capture: Capture, t0: float = 0.0) -> None:
        self.capture = capture
        self.baud = int(capture.header.get("baud") or capture.opened_at or 115200)
        self.line = Line(self.baud, paced=False)
        self.host_baud = self.baud
        self.requests = [i for i, r in enumerate(capture.records) if r.kind == b"H"]
        self.answered = 0
        self.now = t0
        self._cursor = 0  # index into self.requests of the next request to match
        self._events: list[tuple[float, Callable[[float], None]]] = []

    def power_on(self, t: float) -> None:
        self.line.clear()
        self._cursor = 0

    def at(self, t: float, action: Callable[[float], None]) -> None:
        self._events.append((t, action))

    def advance(self, t: float) -> None:
        while True:
            due = [e for e in self._events if e[0] <= t]
            if not due:
                break
            first = min(due, key=lambda e: e[0])
            self._events.remove(first)
            first[1](max(first[0], self.now))
        self.now = max(self.now, t)

    def set_dtr(self, t: float, value: bool) -> None:
        self.advance(t)

    def receive(self, t: float, data: bytes) -> None:
        self.advance(t)
        recs = self.capture.records
        order = [*range(self._cursor, len(self.requests)), *range(self._cursor)]
        match = next((k for k in order if recs[self.requests[k]].data == data), None)
        if match is None:
            raise serial.SerialException(
                f"replay of {self.capture.path}: the capture has no answer to request "
                f"{describe_request(data)}"
            )
        self._cursor = match + 1
        self.answered += 1
        self.line.clear()  # the recorded device moved on to this request: so does the replay
        i = self.requests[match]
        end = self.requests[match + 1] if match + 1 < len(self.requests) else len(recs)
        t_req = recs[i].t
        for r in recs[i + 1 : end]:
            if r.kind == b"D":
                self.line.send(t + (r.t - t_req), r.data)

    def pump(self, t: float) -> bytes:
        self.advance(t)
        return self.line.pump(t)

    def next_event(self) -> float | None:
        times = [e[0] for e in self._events]
        nxt = self.line.next_arrival()
        if nxt is not None:
            times.append(nxt)
        return min(times) if times else None
