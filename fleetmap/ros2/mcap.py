"""A minimal MCAP writer and reader (https://mcap.dev/spec): what a rosbag2 ``mcap``
storage file needs and nothing more.

The writer streams an unchunked, uncompressed file: header (profile ``ros2``), then each
schema and channel just before its first message, messages in log-time order, data end, and
on close a summary section (every schema and channel again, and the statistics: message
counts and time range, what ``ros2 bag info`` and Foxglove show without scanning) and the
footer. There are no chunk or message indexes: readers scan the data section (rosbags,
``ros2 bag`` and Foxglove do). CRCs are written as 0, which the spec defines as "not
computed". A file whose recorder was killed lacks summary and footer; readers that scan
(``fleetmap replay``) still get its messages.
The reader reads such files (and any unchunked MCAP) for ``fleetmap replay``.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

__all__ = ["McapError", "McapMessage", "McapReader", "McapWriter"]

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_STATISTICS, OP_DATA_END = 0x06, 0x0B, 0x0F


class McapError(ValueError):
    """A file that is not an MCAP this module can read (names the file and byte offset)."""


def _str(s: str) -> bytes:
    raw = s.encode("utf-8")
    return struct.pack("<I", len(raw)) + raw


def _map(m: Mapping[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in sorted(m.items()))
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


class McapWriter:
    """``add_schema`` / ``add_channel`` return ids; ``write`` appends one message."""

    def __init__(self, path: Path, library: str = "fleetmap") -> None:
        self.path = path
        self._f: BinaryIO = path.open("wb")
        self._f.write(MAGIC + _record(OP_HEADER, _str("ros2") + _str(library)))
        self._summary: list[bytes] = []  # schema and channel records, repeated in the summary
        self._seq: dict[int, int] = {}
        self._schemas = 0
        self._start: int | None = None
        self._end = 0
        self.message_count = 0
        self.closed = False

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        self._schemas += 1
        body = struct.pack("<H", self._schemas) + _str(name) + _str(encoding)
        rec = _record(OP_SCHEMA, body + struct.pack("<I", len(data)) + data)
        self._f.write(rec)
        self._summary.append(rec)
        return self._schemas

    def add_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: Mapping[str, str]
    ) -> int:
        cid = len(self._seq) + 1
        body = struct.pack("<HH", cid, schema_id) + _str(topic)
        rec = _record(OP_CHANNEL, body + _str(message_encoding) + _map(metadata))
        self._f.write(rec)
        self._summary.append(rec)
        self._seq[cid] = 0
        return cid

    def write(self, channel_id: int, log_time: int, data: bytes, publish_time: int = 0) -> None:
        seq = self._seq[channel_id] = self._seq[channel_id] + 1
        head = struct.pack("<HIQQ", channel_id, seq, log_time, publish_time or log_time)
        self._f.write(_record(OP_MESSAGE, head + data))
        self.message_count += 1
        self._start = log_time if self._start is None else min(self._start, log_time)
        self._end = max(self._end, log_time)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._f.write(_record(OP_DATA_END, struct.pack("<I", 0)))
        summary_start = self._f.tell()
        for rec in self._summary:
            self._f.write(rec)
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(self._seq.items()))
        stats = struct.pack(
            "<QHIIIIQQ",
            self.message_count,
            self._schemas,
            len(self._seq),
            0,
            0,
            0,
            self._start or 0,
            self._end,
        )
        self._f.write(_record(OP_STATISTICS, stats + struct.pack("<I", len(counts)) + counts))
        self._f.write(_record(OP_FOOTER, struct.pack("<QQI", summary_start, 0, 0)) + MAGIC)
        self._f.close()


@dataclass(frozen=True)
class McapChannel:
    id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]
    schema_name: str
    schema_encoding: str


@dataclass(frozen=True)
class McapMessage:
    channel: McapChannel
    log_time: int
    data: bytes


class _Cursor:
    def __init__(self, data: bytes, base: int, where: str) -> None:
        self.data, self.pos, self.base, self.where = data, 0, base, where

    def take(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise McapError(f"{self.where}: record truncated at byte {self.base + self.pos}")
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return int(struct.unpack("<H", self.take(2))[0])

    def u32(self) -> int:
        return int(struct.unpack("<I", self.take(4))[0])

    def u64(self) -> int:
        return int(struct.unpack("<Q", self.take(8))[0])

    def string(self) -> str:
        raw = self.take(self.u32())
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise McapError(f"{self.where}: bad UTF-8 at byte {self.base + self.pos}") from e

    def mapping(self) -> dict[str, str]:
        end = self.pos + self.u32()
        out: dict[str, str] = {}
        while self.pos < end:
            k = self.string()
            out[k] = self.string()
        return out


class McapReader:
    """Iterates the messages of an unchunked MCAP file in file order. With ``partial`` a
    file cut short (a recorder killed before it could close it) yields what it holds and
    sets ``truncated_at`` instead of raising."""

    def __init__(self, path: Path, *, partial: bool = False) -> None:
        self.path = path
        self.partial = partial
        self.truncated_at: int | None = None

    def _cut(self, at: int, what: str) -> None:
        if not self.partial:
            raise McapError(f"{self.path}: {what}")
        self.truncated_at = at

    def messages(self) -> Iterator[McapMessage]:
        schemas: dict[int, tuple[str, str]] = {}
        channels: dict[int, McapChannel] = {}
        where = str(self.path)
        try:
            f = self.path.open("rb")
        except OSError as e:
            raise McapError(f"{where}: cannot open: {e.strerror}") from e
        with f:
            if f.read(8) != MAGIC:
                raise McapError(f"{where}: not an MCAP file (bad magic)")
            while True:
                at = f.tell()
                head = f.read(9)
                if len(head) < 9:
                    self._cut(at, f"file ends at byte {at} without a footer")
                    return
                op, length = struct.unpack("<BQ", head)
                body = f.read(length)
                if len(body) != length:
                    self._cut(at, f"record at byte {at} truncated")
                    return
                c = _Cursor(body, at + 9, where)
                if op == OP_SCHEMA:
                    sid = c.u16()
                    schemas[sid] = (c.string(), c.string())
                elif op == OP_CHANNEL:
                    cid, sid = c.u16(), c.u16()
                    topic, enc = c.string(), c.string()
                    name, senc = schemas.get(sid, ("", ""))
                    channels[cid] = McapChannel(cid, topic, enc, c.mapping(), name, senc)
                elif op == OP_MESSAGE:
                    cid, _seq, log_time, _pub = c.u16(), c.u32(), c.u64(), c.u64()
                    if cid not in channels:
                        raise McapError(f"{where}: message at byte {at} on unknown channel {cid}")
                    yield McapMessage(channels[cid], log_time, body[c.pos :])
                elif op == OP_CHUNK:
                    raise McapError(
                        f"{where}: chunked MCAP (byte {at}) is not supported; fleetmap reads "
                        "the files fleetmap record writes"
                    )
                elif op in (OP_DATA_END, OP_FOOTER):
                    return  # the summary repeats what was read already
