"""``fleetmap replay``: publish a recording's fleetmap streams back into a fleet, at the
recorded pace (or faster), so that e.g. a merge server can be rerun on a recorded mission.

What is replayed: every raw sample (on its recorded key, moved to another prefix if asked),
the robots' and the server's liveliness tokens (declared and undeclared when they were),
and the map queryables: ``robot/<id>/map`` and ``global/map`` answer with the latest map the
replay has reached (rebuilt from the recorded snapshots and deltas, same map id and
sequence number), so a receiver that joins mid-stream or misses a delta recovers the way it
would from the real robot.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

import zenoh

from fleetmap.ros2.mcap import McapMessage
from protocol.errors import ProtocolError
from protocol.gridcodec import MapReceiver, encode_snapshot
from protocol.keys import STREAMS, Keys
from protocol.messages import MapDelta, decode_map_message
from protocol.session import drain, finish_query, qos

__all__ = ["Replayer"]

log = logging.getLogger(__name__)
SLICE_S = 0.02


@dataclass
class Replayer:
    session: zenoh.Session
    recorded: Keys  # the prefix the recording was made with
    target: Keys  # the prefix to publish on
    rate: float = 1.0  # 2.0 = twice as fast; 0 = as fast as possible
    robots_only: bool = False  # skip global/* (a merge server is producing those)
    counters: Counter[str] = field(default_factory=Counter)
    _maps: dict[tuple[str, str | None], MapReceiver] = field(default_factory=dict)
    _tokens: dict[str, zenoh.LivelinessToken] = field(default_factory=dict)
    _pubs: dict[str, zenoh.Publisher] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._queryables = [
            self.session.declare_queryable(
                self.target.wildcard(name), zenoh.handlers.FifoChannel(64), complete=False
            )
            for name in ("robot.map", "global.map")
            if not (self.robots_only and name == "global.map")
        ]

    def _wait(self, until: float, stop: threading.Event) -> bool:
        """Serve map queries until ``until`` (monotonic); False when stopping."""
        while True:
            self.serve_queries()
            left = until - time.monotonic()
            if left <= 0:
                return not stop.is_set()
            if stop.wait(min(left, SLICE_S)):
                return False

    def replay(self, messages: Iterable[McapMessage], stop: threading.Event) -> int:
        """Publish ``messages`` (a bag's, in log-time order); returns how many were sent."""
        t0_log: int | None = None
        t0 = time.monotonic()
        sent = 0
        for m in messages:
            if stop.is_set():
                break
            key = m.channel.metadata.get("fleetmap_key")
            if key is None:
                continue  # a ROS view: the raw stream carries the same information
            if t0_log is None:
                t0_log = m.log_time
            due = t0 + (m.log_time - t0_log) / 1e9 / self.rate if self.rate > 0 else 0.0
            if not self._wait(due, stop):
                break
            if self._one(key, m.data):
                sent += 1
        return sent

    def _one(self, key: str, data: bytes) -> bool:
        """Publish one recorded fleet message; what the key table says it is decides how
        (a sample, a liveliness change, or a recorded query reply that only updates what
        the replayed queryables answer)."""
        try:
            stream, rid = self.recorded.parse(key)
        except ProtocolError:
            self.counters["skipped_foreign_keys"] += 1
            return False
        if self.robots_only and stream.startswith("global."):
            return False
        spec = STREAMS[stream]
        if spec.kind == "liveliness":
            return self._liveliness(stream, rid, data)
        if spec.kind == "queryable":  # a recorded reply: update what our queryable answers
            if stream in ("robot.map", "global.map"):
                self._remember_map(stream, rid, data)
            return False
        if stream in ("robot.map_delta", "global.map_delta"):
            self._remember_map(stream, rid, data)
        if stream == "robot.cmd_vel":
            self.counters["skipped_cmd_vel"] += 1  # never drive a robot from a recording
            return False
        pub = self._pubs.get(key)
        if pub is None:
            pub = self.session.declare_publisher(self.target.key(stream, rid), **qos(stream))
            self._pubs[key] = pub
        try:
            pub.put(data)
        except zenoh.ZError as e:
            self.counters["publish_errors"] += 1
            log.warning("replaying %s failed: %s", key, e)
            return False
        self.counters[stream] += 1
        return True

    def _liveliness(self, stream: str, rid: str | None, data: bytes) -> bool:
        target = self.target.key(stream, rid)
        alive = b'"alive":true' in data
        tok = self._tokens.pop(target, None)
        if tok is not None:
            tok.undeclare()  # type: ignore[no-untyped-call]
        if alive:
            self._tokens[target] = self.session.liveliness().declare_token(target)
        self.counters["liveliness"] += 1
        return True

    def _remember_map(self, stream: str, rid: str | None, data: bytes) -> None:
        """Keep the latest map of each source: what the replayed map queryables answer."""
        name = "robot.map" if stream.startswith("robot.") else "global.map"
        rx = self._maps.setdefault((name, rid), MapReceiver())
        try:
            msg = decode_map_message(data)
            if isinstance(msg, MapDelta):
                rx.on_delta(msg)
            else:
                rx.on_snapshot(msg)
        except ProtocolError as e:
            self.counters["map_gaps"] += 1
            log.debug("replayed map %s %s: %s", name, rid, e)

    def serve_queries(self) -> None:
        """Answer waiting map queries with the latest replayed map of each source."""
        for q in self._queryables:
            for query in drain(q):
                try:
                    self._answer(query)
                finally:
                    finish_query(query)

    def _answer(self, query: zenoh.Query) -> None:
        for (name, rid), rx in self._maps.items():
            target = self.target.key(name, rid)
            if rx.grid is None or rx.map_id is None:
                continue
            if not zenoh.KeyExpr(target).intersects(query.key_expr):
                continue
            snap = encode_snapshot(
                rx.grid, source=rid or "global", map_id=rx.map_id, seq=rx.seq, stamp=time.time()
            )
            try:
                query.reply(target, snap.encode(), encoding="application/msgpack")
            except zenoh.ZError as e:
                log.warning("replying to %s failed: %s", query.key_expr, e)

    def close(self) -> None:
        for q in self._queryables:
            q.undeclare()  # type: ignore[no-untyped-call]
        for tok in self._tokens.values():
            tok.undeclare()  # type: ignore[no-untyped-call]
        for pub in self._pubs.values():
            pub.undeclare()  # type: ignore[no-untyped-call]
        self._tokens.clear()
        self._pubs.clear()
