"""Listening to a fleet: every sample (or the streams the ROS side needs), liveliness
changes, and map snapshots fetched when a map stream has a gap.

Callbacks never run here: subscribers feed bounded FIFO channels that the owner's loop
drains with :meth:`FleetTap.poll`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import zenoh

from fleetmap.ros2.fleetview import GLOBAL, FleetToRos, RosOut
from protocol.errors import ProtocolError
from protocol.keys import STREAMS, Keys
from protocol.session import drain

__all__ = ["ROS_STREAMS", "FleetTap", "Tapped", "stream_encoding"]

log = logging.getLogger(__name__)

# what fleetmap ros2 listens to (record listens to everything)
ROS_STREAMS = ("global.map_delta", "global.pose", "global.transform", "robot.pose")
SNAPSHOT_RETRY_S = 2.0


@dataclass(frozen=True)
class Tapped:
    """One thing heard on the fleet: a sample, a query reply or a liveliness change."""

    key: str
    encoding: str
    payload: bytes
    kind: str  # "sample" | "reply" | "liveliness"
    time_ns: int


def _tapped(sample: zenoh.Sample, kind: str) -> Tapped:
    if kind == "liveliness":
        alive = sample.kind == zenoh.SampleKind.PUT
        payload = b'{"alive":true}' if alive else b'{"alive":false}'
        return Tapped(str(sample.key_expr), "application/json", payload, kind, time.time_ns())
    return Tapped(
        str(sample.key_expr),
        str(sample.encoding),
        sample.payload.to_bytes(),
        kind,
        time.time_ns(),
    )


class FleetTap:
    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        *,
        everything: bool = False,
        robot_maps: bool = False,
        queue: int = 1024,
    ) -> None:
        self.session = session
        self.keys = keys
        self.view = FleetToRos(keys, robot_maps=robot_maps or everything)
        self.view.wants_snapshot.add(GLOBAL)
        self._subs: list[zenoh.Subscriber[zenoh.Handler[zenoh.Sample]]] = []
        if everything:
            patterns = [keys.everything()]
        else:
            names = ROS_STREAMS + (("robot.map_delta",) if robot_maps else ())
            patterns = [keys.wildcard(n) for n in names]
        for p in patterns:
            self._subs.append(session.declare_subscriber(p, zenoh.handlers.FifoChannel(queue)))
        self._alive = (
            session.liveliness().declare_subscriber(
                keys.everything(), zenoh.handlers.FifoChannel(queue), history=True
            )
            if everything
            else None
        )
        self._asked: dict[str, float] = {}

    def poll(self) -> list[Tapped]:
        """Everything heard since the last call (never blocks), plus the replies of the map
        snapshots the view asked for (this one blocks up to the query timeout)."""
        out = [_tapped(s, "sample") for sub in self._subs for s in drain(sub)]
        if self._alive is not None:
            for s in drain(self._alive):
                t = _tapped(s, "liveliness")
                out.append(t)
                self._on_alive(t)
        return out

    def _on_alive(self, t: Tapped) -> None:
        """A robot that (re)appears: fetch its map now instead of waiting for a change."""
        try:
            stream, rid = self.keys.parse(t.key)
        except ProtocolError:
            return
        if stream == "robot.alive" and rid and self.view.robot_maps and b"true" in t.payload:
            self.view.wants_snapshot.add(rid)

    def snapshots(self, now: float, timeout: float = 3.0) -> list[Tapped]:
        """Fetch the snapshot of every map source with a gap (at most every 2 s each)."""
        out: list[Tapped] = []
        for source in sorted(self.view.wants_snapshot):
            if now - self._asked.get(source, -1e9) < SNAPSHOT_RETRY_S:
                continue
            self._asked[source] = now
            key = (
                self.keys.key("global.map")
                if source == GLOBAL
                else self.keys.key("robot.map", source)
            )
            try:
                for reply in self.session.get(key, timeout=timeout):
                    if reply.ok is not None:
                        out.append(_tapped(reply.ok, "reply"))
            except zenoh.ZError as e:
                log.warning("snapshot query %s failed: %s", key, e)
        return out

    def to_ros(self, t: Tapped) -> list[RosOut]:
        if t.kind == "liveliness":
            return []
        return self.view.on_sample(t.key, t.payload)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
        if self._alive is not None:
            self._alive.undeclare()  # type: ignore[no-untyped-call]


def stream_encoding(keys: Keys, key: str, fallback: str) -> str:
    """The table's encoding of the stream ``key`` belongs to (zenoh's own may be empty)."""
    try:
        stream, _ = keys.parse(key)
    except ProtocolError:
        return fallback
    return STREAMS[stream].encoding or fallback
