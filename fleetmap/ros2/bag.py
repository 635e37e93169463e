"""A rosbag2 directory (``metadata.yaml`` + one MCAP file) of a fleet's traffic.

Two kinds of channels:

- **ROS 2 topics** (``/map``, ``/<robot>/map``, ``/<robot>/pose``, ``/tf``): CDR with the
  ``ros2msg`` schema of their type, the offered QoS and the type hash in the channel
  metadata, and listed in ``metadata.yaml``, so ``ros2 bag info/play``, rosbags, Foxglove and
  Lichtblick read them.
- **fleetmap streams as they travel**: one channel per zenoh key (no leading ``/``: they are
  not ROS names), message encoding ``json`` or ``msgpack`` as on the wire, no schema, the key
  and what it was (``sample``, ``reply``, ``liveliness``) in the channel metadata. They are
  what ``fleetmap replay`` publishes. They are deliberately **not** listed in
  ``metadata.yaml``: rosbag2 would look for a ``json``/``msgpack`` converter plugin and stop;
  Foxglove shows the ``json`` ones from the MCAP file.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from fleetmap.ros2.fleetview import RosMsg
from fleetmap.ros2.mcap import McapError, McapMessage, McapReader, McapWriter
from fleetmap.ros2.msgs import TYPES, OccupancyGridMsg, type_hash

__all__ = ["BagError", "BagWriter", "RawKind", "read_bag"]

log = logging.getLogger(__name__)
BAG_VERSION = 8  # rosbag2 metadata version of Jazzy (type_description_hash, ros_distro)
RawKind = str  # "sample" | "reply" | "liveliness"
_ENCODINGS = {"application/json": "json", "application/msgpack": "msgpack"}


class BagError(OSError):
    """A bag directory that cannot be written or read (names the path)."""


def _qos_yaml(durability: int, depth: int) -> str:
    """rosbag2 (v8) ``offered_qos_profiles``: reliable, keep_last(depth), no deadlines."""
    zero = "\n    sec: 0\n    nsec: 0"
    return (
        f"- history: 1\n  depth: {depth}\n  reliability: 1\n  durability: {durability}\n"
        f"  deadline:{zero}\n  lifespan:{zero}\n  liveliness: 1\n"
        f"  liveliness_lease_duration:{zero}\n  avoid_ros_namespace_conventions: false"
    )


@dataclass
class _Topic:
    channel: int
    name: str
    type: str
    qos: str
    type_hash: str
    count: int = 0


@dataclass
class BagWriter:
    """Write with :meth:`write_ros` and :meth:`write_raw`; :meth:`close` writes
    ``metadata.yaml``. Log times are nanoseconds since the epoch and kept non-decreasing."""

    out: Path
    distro: str = "jazzy"
    _mcap: McapWriter = field(init=False)
    _topics: dict[str, _Topic] = field(default_factory=dict, init=False)
    _raw: dict[tuple[str, str], int] = field(default_factory=dict, init=False)
    _schemas: dict[str, int] = field(default_factory=dict, init=False)
    _first: int | None = field(default=None, init=False)
    _last: int = field(default=0, init=False)
    raw_count: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if self.out.exists() and (not self.out.is_dir() or any(self.out.iterdir())):
            raise BagError(f"{self.out}: already exists and is not an empty directory")
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            self.file = self.out / f"{self.out.name}_0.mcap"
            self._mcap = McapWriter(self.file)
        except OSError as e:
            raise BagError(f"{self.out}: cannot create the bag: {e}") from e

    def _time(self, log_time: int | None) -> int:
        t = max(time.time_ns() if log_time is None else log_time, self._last)
        self._last = t
        if self._first is None:
            self._first = t
        return t

    def write_ros(self, topic: str, msg: RosMsg, log_time: int | None = None) -> None:
        """``topic`` is a fully qualified ROS name (``/map``)."""
        t = self._topics.get(topic)
        if t is None:
            rtype = TYPES[msg.TYPE]
            sid = self._schemas.get(rtype.name)
            if sid is None:
                sid = self._mcap.add_schema(rtype.name, "ros2msg", rtype.definition.encode("utf-8"))
                self._schemas[rtype.name] = sid
            latched = isinstance(msg, OccupancyGridMsg)
            qos = _qos_yaml(1 if latched else 2, 1 if latched else 10)
            thash = type_hash(rtype.name, self.distro)
            meta = {"offered_qos_profiles": qos, "topic_type_hash": thash}
            cid = self._mcap.add_channel(topic, "cdr", sid, meta)
            t = self._topics[topic] = _Topic(cid, topic, rtype.name, qos, thash)
        self._mcap.write(t.channel, self._time(log_time), msg.encode())
        t.count += 1

    def write_raw(
        self,
        key: str,
        encoding: str,
        payload: bytes,
        kind: RawKind = "sample",
        log_time: int | None = None,
    ) -> None:
        """A fleetmap sample exactly as it travelled on zenoh key ``key``."""
        enc = _ENCODINGS.get(encoding, encoding or "octet-stream")
        cid = self._raw.get((key, kind))
        if cid is None:
            meta = {"fleetmap_key": key, "fleetmap_kind": kind, "zenoh_encoding": encoding}
            cid = self._raw[(key, kind)] = self._mcap.add_channel(key, enc, 0, meta)
        self._mcap.write(cid, self._time(log_time), payload)
        self.raw_count += 1

    def topic_counts(self) -> dict[str, int]:
        return {t.name: t.count for t in self._topics.values()}

    def close(self) -> None:
        self._mcap.close()
        start = self._first or 0
        duration = self._last - start if self._first is not None else 0
        count = sum(t.count for t in self._topics.values())
        q = json.dumps  # a JSON string is a valid YAML double-quoted scalar
        lines = [
            "rosbag2_bagfile_information:",
            f"  version: {BAG_VERSION}",
            "  storage_identifier: mcap",
            "  relative_file_paths:",
            f"    - {q(self.file.name)}",
            "  duration:",
            f"    nanoseconds: {duration}",
            "  starting_time:",
            f"    nanoseconds_since_epoch: {start}",
            f"  message_count: {count}",
            "  topics_with_message_count:" + ("" if self._topics else " []"),
        ]
        for t in self._topics.values():
            lines += [
                "    - topic_metadata:",
                f"        name: {q(t.name)}",
                f"        type: {q(t.type)}",
                "        serialization_format: cdr",
                f"        offered_qos_profiles: {q(t.qos)}",
                f"        type_description_hash: {q(t.type_hash)}",
                f"      message_count: {t.count}",
            ]
        lines += [
            '  compression_format: ""',
            '  compression_mode: ""',
            "  files:",
            f"    - path: {q(self.file.name)}",
            "      starting_time:",
            f"        nanoseconds_since_epoch: {start}",
            "      duration:",
            f"        nanoseconds: {duration}",
            f"      message_count: {count}",
            "  custom_data:",
            f"    fleetmap.raw_messages: {q(str(self.raw_count))}",
            f"  ros_distro: {self.distro}",
        ]
        try:
            (self.out / "metadata.yaml").write_text("\n".join(lines) + "\n", encoding="utf-8")
        except OSError as e:
            raise BagError(f"{self.out}: cannot write metadata.yaml: {e}") from e


def read_bag(path: Path, *, partial: bool = False) -> Iterator[McapMessage]:
    """Every message of a bag directory's MCAP files (or of one ``.mcap`` file); with
    ``partial``, what a file cut short holds (logged) instead of an error."""
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise BagError(f"{path}: no .mcap file in this directory")
    elif path.is_file():
        files = [path]
    else:
        raise BagError(f"{path}: no such bag")
    for f in files:
        reader = McapReader(f, partial=partial)
        try:
            yield from reader.messages()
        except McapError as e:
            raise BagError(str(e)) from e
        if reader.truncated_at is not None:
            log.warning(
                "%s is cut short at byte %d: replaying what it holds", f, reader.truncated_at
            )
