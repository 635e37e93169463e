"""Publishing on the ROS 2 side's zenoh network, in one of two layouts.

- :class:`BridgePublisher`: for zenoh-bridge-ros2dds (any ROS 2 desktop, any DDS RMW). Key =
  the ROS name without its leading ``/``; payload = CDR with its header; no attachment.
- :class:`RmwPublisher`: for rmw_zenoh (Jazzy and newer). Key = ``<domain>/<name>/<dds
  type>/<RIHS01 hash>``; every sample carries the 33-byte attachment; a node token and one
  ``MP`` liveliness token per publisher make the topics visible to ``ros2 topic list``.

In both, maps (``nav_msgs/OccupancyGrid``) go through zenoh's AdvancedPublisher with a
one-sample cache, publisher detection and sporadic heartbeats: what rmw_zenoh does for a
RELIABLE + TRANSIENT_LOCAL publisher, so RViz's map display (TRANSIENT_LOCAL) gets the map
when it subscribes, not at the next change.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Protocol

import zenoh
from zenoh import ext

from fleetmap.ros2.fleetview import RosOut
from fleetmap.ros2.msgs import TYPES, OccupancyGridMsg, type_hash
from fleetmap.ros2.rmw import Attachment, RmwQos, gid_for
from protocol.keys import RosKeys

__all__ = ["BridgePublisher", "RmwPublisher", "RosPublisher", "declare_latched"]

log = logging.getLogger(__name__)

HEARTBEAT_S = 0.5  # rmw_zenoh's SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD
MAP_QOS = RmwQos(durability="transient_local", depth=1)
TF_QOS = RmwQos(depth=100)
POSE_QOS = RmwQos(depth=10)


class RosPublisher(Protocol):
    def publish(self, out: RosOut) -> None: ...

    def close(self) -> None: ...


AnyPublisher = zenoh.Publisher | ext.AdvancedPublisher


def declare_latched(session: zenoh.Session, key: str, depth: int = 1) -> ext.AdvancedPublisher:
    """An AdvancedPublisher whose last ``depth`` samples a late AdvancedSubscriber with
    history gets (TRANSIENT_LOCAL in ROS terms)."""
    return ext.declare_advanced_publisher(
        session,
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        cache=ext.CacheConfig(max_samples=depth),
        publisher_detection=True,
        sample_miss_detection=ext.MissDetectionConfig(
            heartbeat=None, sporadic_heartbeat=HEARTBEAT_S
        ),
    )


def _undeclare(pub: AnyPublisher) -> None:
    try:
        pub.undeclare()  # type: ignore[no-untyped-call]
    except zenoh.ZError as e:
        log.debug("undeclare failed: %s", e)


class BridgePublisher:
    """zenoh-bridge-ros2dds layout."""

    def __init__(self, session: zenoh.Session, keys: RosKeys) -> None:
        self.session = session
        self.keys = keys
        self._pubs: dict[str, AnyPublisher] = {}

    def key(self, topic: str) -> str:
        return self.keys.bridge(topic)

    def publish(self, out: RosOut) -> None:
        pub = self._pubs.get(out.topic)
        if pub is None:
            key = self.key(out.topic)
            if isinstance(out.msg, OccupancyGridMsg):
                pub = declare_latched(self.session, key)
            else:
                pub = self.session.declare_publisher(key)
            self._pubs[out.topic] = pub
        pub.put(out.msg.encode())

    def close(self) -> None:
        for pub in self._pubs.values():
            _undeclare(pub)
        self._pubs.clear()


@dataclass
class _RmwEntity:
    publisher: AnyPublisher
    token: zenoh.LivelinessToken
    gid: bytes
    seq: int = 0


class RmwPublisher:
    """rmw_zenoh layout: one node (``node_name``) owning one publisher per topic."""

    NODE_ID = 0

    def __init__(
        self,
        session: zenoh.Session,
        keys: RosKeys,
        distro: str = "jazzy",
        node_name: str = "fleetmap",
    ) -> None:
        self.session = session
        self.keys = keys
        self.distro = distro
        self.node_name = node_name
        self.zid = str(session.zid())
        self._node = session.liveliness().declare_token(
            keys.rmw_node_token(self.zid, self.NODE_ID, node_name)
        )
        self._entities: dict[str, _RmwEntity] = {}
        self._next_id = 1

    def key(self, topic: str, type_name: str) -> str:
        rtype = TYPES[type_name]
        return self.keys.rmw(topic, rtype.dds_name, type_hash(type_name, self.distro))

    def token(self, topic: str, type_name: str, entity_id: int, qos: RmwQos) -> str:
        rtype = TYPES[type_name]
        return self.keys.rmw_entity_token(
            "MP",
            self.zid,
            self.NODE_ID,
            entity_id,
            self.node_name,
            topic,
            rtype.dds_name,
            type_hash(type_name, self.distro),
            qos.keyexpr(),
        )

    def _entity(self, out: RosOut) -> _RmwEntity:
        ent = self._entities.get(out.topic)
        if ent is not None:
            return ent
        latched = isinstance(out.msg, OccupancyGridMsg)
        qos = MAP_QOS if latched else TF_QOS if out.topic == "tf" else POSE_QOS
        key = self.key(out.topic, out.msg.TYPE)
        pub: AnyPublisher = (
            declare_latched(self.session, key, qos.depth)
            if latched
            else self.session.declare_publisher(key)
        )
        tok = self.token(out.topic, out.msg.TYPE, self._next_id, qos)
        self._next_id += 1
        ent = _RmwEntity(pub, self.session.liveliness().declare_token(tok), gid_for(tok))
        self._entities[out.topic] = ent
        return ent

    def publish(self, out: RosOut) -> None:
        ent = self._entity(out)
        ent.seq += 1
        att = Attachment(ent.seq, time.time_ns(), ent.gid).encode()
        ent.publisher.put(out.msg.encode(), attachment=att)

    def close(self) -> None:
        for ent in self._entities.values():
            _undeclare(ent.publisher)
            ent.token.undeclare()  # type: ignore[no-untyped-call]
        self._entities.clear()
        self._node.undeclare()  # type: ignore[no-untyped-call]
