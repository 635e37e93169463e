"""A small CDR (XCDR1, little-endian) writer for the handful of ROS 2 messages fleetmap
sends, and the reader the tests' round trips and ``fleetmap replay`` need.

ROS 2 serialises messages as plain CDR with a 4-byte encapsulation header (``00 01 00 00``:
CDR, little-endian, no options). Every primitive is aligned to its own size, counted from
the first byte *after* the header. Strings are a ``uint32`` length that counts the
terminating NUL, the UTF-8 bytes and the NUL; sequences are a ``uint32`` element count and
the elements.
"""

from __future__ import annotations

import struct

__all__ = ["CDR_LE_HEADER", "CdrError", "CdrReader", "CdrWriter"]

CDR_LE_HEADER = b"\x00\x01\x00\x00"


class CdrError(ValueError):
    """Bytes that are not the CDR message they were read as (names the byte offset)."""


class CdrWriter:
    """Append-only CDR little-endian buffer; :meth:`finish` returns header + body."""

    def __init__(self) -> None:
        self._b = bytearray()

    def _align(self, n: int) -> None:
        self._b += b"\x00" * (-len(self._b) % n)

    def _pack(self, fmt: str, size: int, value: float | int) -> None:
        self._align(size)
        self._b += struct.pack(fmt, value)

    def int32(self, v: int) -> None:
        self._pack("<i", 4, v)

    def uint32(self, v: int) -> None:
        self._pack("<I", 4, v)

    def float32(self, v: float) -> None:
        self._pack("<f", 4, v)

    def float64(self, v: float) -> None:
        self._pack("<d", 8, v)

    def string(self, s: str) -> None:
        raw = s.encode("utf-8")
        if b"\x00" in raw:
            raise CdrError(f"string {s!r} contains a NUL byte")
        self.uint32(len(raw) + 1)
        self._b += raw + b"\x00"

    def int8_sequence(self, data: bytes) -> None:
        self.uint32(len(data))
        self._b += data

    def finish(self) -> bytes:
        return CDR_LE_HEADER + bytes(self._b)


class CdrReader:
    """Reads what :class:`CdrWriter` writes; every failure names the byte offset."""

    def __init__(self, data: bytes, what: str = "message") -> None:
        if len(data) < 4 or data[:4] != CDR_LE_HEADER:
            raise CdrError(f"{what}: not little-endian CDR (header {data[:4].hex() or 'empty'})")
        self._b = memoryview(data)[4:]
        self._pos = 0
        self._what = what

    def _take(self, n: int, align: int) -> memoryview:
        self._pos += -self._pos % align
        end = self._pos + n
        if end > len(self._b):
            raise CdrError(
                f"{self._what}: truncated at byte {self._pos + 4} (need {n} more bytes, "
                f"have {max(len(self._b) - self._pos, 0)})"
            )
        out = self._b[self._pos : end]
        self._pos = end
        return out

    def _unpack(self, fmt: str, size: int) -> float | int:
        return struct.unpack(fmt, self._take(size, size))[0]  # type: ignore[no-any-return]

    def int32(self) -> int:
        return int(self._unpack("<i", 4))

    def uint32(self) -> int:
        return int(self._unpack("<I", 4))

    def float32(self) -> float:
        return float(self._unpack("<f", 4))

    def float64(self) -> float:
        return float(self._unpack("<d", 8))

    def string(self) -> str:
        n = self.uint32()
        at = self._pos + 4
        raw = bytes(self._take(n, 1))
        if n == 0 or raw[-1] != 0:
            raise CdrError(f"{self._what}: string at byte {at} is not NUL-terminated")
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError as e:
            raise CdrError(f"{self._what}: string at byte {at} is not UTF-8: {e}") from e

    def int8_sequence(self) -> bytes:
        n = self.uint32()
        return bytes(self._take(n, 1))

    def end(self) -> None:
        """Only alignment padding may follow the last field."""
        rest = bytes(self._b[self._pos :])
        if len(rest) > 7 or any(rest):
            raise CdrError(
                f"{self._what}: {len(rest)} unexpected bytes after the message at byte "
                f"{self._pos + 4}"
            )
