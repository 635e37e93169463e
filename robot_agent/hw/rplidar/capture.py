"""Captures: the raw bytes between host and lidar, both ways, with their times.

A capture is what a user sends with a lidar problem and what a test replays
(``rplidaremu://?replay=FILE``). The format (``.rplcap``, little-endian):

    magic   8 bytes   b"RPLCAP\\x00\\x01" (format version 1)
    header  u32 n, then n bytes of UTF-8 JSON: {"format": "fleetmap-rplidar-capture",
            "version": 1, "port": ..., "model": ..., "baud": ..., "started": ISO 8601 UTC}
    records until the end of the file, each:
            kind  1 byte  b"H" host -> device (one write), b"D" device -> host (one read),
                          b"C" line control (payload JSON: {"open": baud} or {"dtr": bool})
            t     f64     seconds since the capture began (the host's monotonic clock: when
                          a write was made, when a read returned)
            n     u32     payload length
            data  n bytes

Device bytes are stamped when the host read them, so their times carry the host's read
batching (a few ms to 20 ms late), as the driver saw them.
"""

from __future__ import annotations

import json
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO

from robot_agent.hw.rplidar.errors import LidarError

__all__ = [
    "KINDS",
    "MAGIC",
    "Capture",
    "CaptureError",
    "CaptureWriter",
    "Record",
    "read_capture",
]

MAGIC = b"RPLCAP\x00\x01"
FORMAT = "fleetmap-rplidar-capture"
KINDS = (b"H", b"D", b"C")
_REC = struct.Struct("<cdI")
MAX_HEADER = 1 << 16
MAX_RECORD = 1 << 24


class CaptureError(LidarError):
    """A capture file that cannot be read; the message names the file and byte offset."""


@dataclass(frozen=True)
class Record:
    kind: bytes  # b"H", b"D" or b"C"
    t: float
    data: bytes


@dataclass(frozen=True)
class Capture:
    path: str
    header: dict[str, Any]
    records: list[Record]

    def requests(self) -> Iterator[Record]:
        return (r for r in self.records if r.kind == b"H")

    @property
    def opened_at(self) -> int | None:
        """The baud the port was first opened at (its first line control record)."""
        for r in self.records:
            if r.kind == b"C":
                baud = json.loads(r.data).get("open")
                if isinstance(baud, int):
                    return baud
        return None

    @property
    def device_bytes(self) -> bytes:
        return b"".join(r.data for r in self.records if r.kind == b"D")


class CaptureWriter:
    """Writes a capture as the link sees the bytes (thread-safe; records after ``close``
    are ignored, so a reader thread that outlives its driver cannot corrupt the file)."""

    def __init__(self, path: str | Path, **header: Any) -> None:
        self.path = str(path)
        self._lock = threading.Lock()
        self._t0: float | None = None
        self.records = 0
        self.bytes = {b"H": 0, b"D": 0, b"C": 0}
        meta = {
            "format": FORMAT,
            "version": 1,
            "started": datetime.now(UTC).isoformat(timespec="seconds"),
            **header,
        }
        blob = json.dumps(meta, sort_keys=True).encode()
        try:
            self._f: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 (closed by close())
            self._f.write(MAGIC + struct.pack("<I", len(blob)) + blob)
        except OSError as e:
            raise CaptureError(f"capture {self.path}: cannot write: {e}") from e

    def record(self, kind: bytes, t: float, data: bytes) -> None:
        if not data:
            return
        with self._lock:
            if self._f is None:
                return
            if self._t0 is None:
                self._t0 = t
            self._f.write(_REC.pack(kind, t - self._t0, len(data)) + data)
            self.records += 1
            self.bytes[kind] += len(data)

    def control(self, t: float, **what: object) -> None:
        self.record(b"C", t, json.dumps(what, sort_keys=True).encode())

    def close(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.close()
                self._f = None

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_capture(path: str | Path) -> Capture:
    """Parse a whole capture; a truncated last record is an error naming its offset."""
    p = str(path)
    try:
        raw = Path(p).read_bytes()
    except OSError as e:
        raise CaptureError(f"capture {p}: cannot read: {e}") from e
    if raw[: len(MAGIC)] != MAGIC:
        raise CaptureError(f"capture {p}: not a fleetmap lidar capture (bad magic at offset 0)")
    pos = len(MAGIC)
    if len(raw) < pos + 4:
        raise CaptureError(f"capture {p}: header length cut short at offset {pos}")
    (n,) = struct.unpack_from("<I", raw, pos)
    pos += 4
    if n > MAX_HEADER or len(raw) < pos + n:
        raise CaptureError(f"capture {p}: header of {n} bytes at offset {pos} is cut short")
    try:
        header = json.loads(raw[pos : pos + n])
    except ValueError as e:
        raise CaptureError(f"capture {p}: header at offset {pos} is not JSON: {e}") from e
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise CaptureError(f"capture {p}: header at offset {pos} has no format {FORMAT!r}")
    if header.get("version") != 1:
        raise CaptureError(f"capture {p}: version {header.get('version')!r} (this reads 1)")
    pos += n
    records = []
    last_t = 0.0
    while pos < len(raw):
        if len(raw) - pos < _REC.size:
            raise CaptureError(f"capture {p}: record at offset {pos} is cut short")
        kind, t, size = _REC.unpack_from(raw, pos)
        if kind not in KINDS:
            raise CaptureError(f"capture {p}: record at offset {pos} has unknown kind {kind!r}")
        if not t >= last_t - 1e-9 or size > MAX_RECORD:
            raise CaptureError(f"capture {p}: record at offset {pos}: time {t} or size {size}")
        start = pos + _REC.size
        if len(raw) < start + size:
            raise CaptureError(
                f"capture {p}: record at offset {pos} needs {size} bytes, {len(raw) - start} left"
            )
        records.append(Record(kind, t, raw[start : start + size]))
        last_t, pos = t, start + size
    return Capture(p, header, records)
