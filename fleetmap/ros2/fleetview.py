"""The fleet as ROS 2 messages: fleet samples in, (topic, message) pairs out.

Frames (REP-105 names, one tree for the whole fleet)::

    map                      the fleet frame (the merge server's reference robot's map)
     +- <robot>/map          each placed robot's own map frame  (global/transform/<robot>)
         +- <robot>/base_link the robot in its own map           (robot/<robot>/pose)

Topics (relative; ``fleetmap ros2 --namespace`` puts them under a namespace)::

    map              nav_msgs/msg/OccupancyGrid       the merged global map, frame "map"
    <robot>/map      nav_msgs/msg/OccupancyGrid       a robot's own map, frame "<robot>/map"
    <robot>/pose     geometry_msgs/msg/PoseStamped    the robot in the fleet frame
    tf               tf2_msgs/msg/TFMessage           the two transforms above

A robot id may contain ``-``, which a ROS name may not: topics use ``_`` instead (frame ids
keep the id as it is). No I/O here: the callers own the sessions.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from fleetmap.ros2.msgs import (
    Header,
    OccupancyGridMsg,
    PoseStampedMsg,
    Stamp,
    TFMessageMsg,
    TransformStampedMsg,
    quaternion_from_yaw,
)
from protocol.errors import ProtocolError
from protocol.grid import OccupancyGrid
from protocol.gridcodec import MapReceiver
from protocol.keys import Keys
from protocol.messages import MapDelta, MapSnapshot, Pose, Transform, decode_map_message

__all__ = [
    "FLEET_FRAME",
    "GLOBAL",
    "FleetToRos",
    "RosOut",
    "grid_message",
    "robot_topic",
]

log = logging.getLogger(__name__)

FLEET_FRAME = "map"
GLOBAL = ""  # the map source of the merged global map (robots are keyed by their id)
RosMsg = OccupancyGridMsg | PoseStampedMsg | TFMessageMsg


@dataclass(frozen=True)
class RosOut:
    """One message for the ROS side: ``topic`` is relative (``map``, ``r1/pose``, ``tf``)."""

    topic: str
    msg: RosMsg


def robot_topic(robot_id: str, leaf: str) -> str:
    """``r-1`` + ``pose`` -> ``r_1/pose`` (a ROS name token is ``[A-Za-z_][A-Za-z0-9_]*``)."""
    token = robot_id.replace("-", "_")
    if token[0].isdigit():
        token = "robot_" + token
    return f"{token}/{leaf}"


def grid_message(grid: OccupancyGrid, frame_id: str, stamp: float) -> OccupancyGridMsg:
    """A fleetmap grid as ``nav_msgs/OccupancyGrid`` (same cell order, same origin)."""
    t = Stamp.from_seconds(stamp)
    return OccupancyGridMsg(
        header=Header(t, frame_id),
        map_load_time=t,
        resolution=grid.resolution,
        width=grid.width,
        height=grid.height,
        origin_position=(grid.origin_x, grid.origin_y, 0.0),
        origin_orientation=quaternion_from_yaw(grid.origin_yaw),
        data=grid.data.tobytes(),
    )


def _transform(
    parent: str, child: str, stamp: float, x: float, y: float, theta: float
) -> TransformStampedMsg:
    return TransformStampedMsg(
        Header(Stamp.from_seconds(stamp), parent),
        child,
        (x, y, 0.0),
        quaternion_from_yaw(theta),
    )


@dataclass
class FleetToRos:
    """Keeps what the ROS side needs (maps rebuilt from deltas) and turns every fleet sample
    into ROS messages. ``wants_snapshot`` lists map sources (:data:`GLOBAL` or a robot id) whose
    stream has a gap: the caller fetches their snapshot and feeds it to :meth:`on_sample`."""

    keys: Keys
    robot_maps: bool = True
    maps: dict[str, MapReceiver] = field(default_factory=dict)
    wants_snapshot: set[str] = field(default_factory=set)
    bad: int = 0

    def on_sample(self, key: str, payload: bytes) -> list[RosOut]:
        """ROS messages for one fleet sample (none for streams without a ROS view, or for a
        bad sample: counted in ``bad`` and logged)."""
        try:
            stream, rid = self.keys.parse(key)
        except ProtocolError:
            return []
        try:
            if stream in ("global.map_delta", "global.map"):
                return self._map(GLOBAL, payload)
            if stream in ("robot.map_delta", "robot.map") and rid and self.robot_maps:
                return self._map(rid, payload)
            if stream == "global.pose" and rid:
                return self._fleet_pose(Pose.decode(payload))
            if stream == "global.transform" and rid:
                return self._placement(Transform.decode(payload))
            if stream == "robot.pose" and rid:
                return self._robot_pose(Pose.decode(payload))
        except ProtocolError as e:
            self.bad += 1
            log.warning("dropped a bad sample on %s: %s", key, e)
        return []

    def grid(self, source: str) -> OccupancyGrid | None:
        rx = self.maps.get(source)
        return rx.grid if rx is not None else None

    def _map(self, source: str, payload: bytes) -> list[RosOut]:
        msg = decode_map_message(payload)
        rx = self.maps.setdefault(source, MapReceiver())
        if isinstance(msg, MapSnapshot):
            changed = rx.on_snapshot(msg)
            self.wants_snapshot.discard(source)
        else:
            changed = self._delta(source, rx, msg)
        if not changed or rx.grid is None:
            return []
        if source == GLOBAL:
            return [RosOut("map", grid_message(rx.grid, FLEET_FRAME, msg.stamp))]
        grid = grid_message(rx.grid, f"{source}/map", msg.stamp)
        return [RosOut(robot_topic(source, "map"), grid)]

    def _delta(self, source: str, rx: MapReceiver, msg: MapDelta) -> bool:
        try:
            return rx.on_delta(msg)
        except ProtocolError:
            self.wants_snapshot.add(source)
            return False

    def _fleet_pose(self, pose: Pose) -> list[RosOut]:
        if pose.frame != "fleet":
            return []
        msg = PoseStampedMsg(
            Header(Stamp.from_seconds(pose.stamp), FLEET_FRAME),
            (pose.x, pose.y, 0.0),
            quaternion_from_yaw(pose.theta),
        )
        return [RosOut(robot_topic(pose.robot_id, "pose"), msg)]

    def _placement(self, tf: Transform) -> list[RosOut]:
        if not tf.placed:
            return []
        t = _transform(FLEET_FRAME, f"{tf.robot_id}/map", tf.stamp, tf.x, tf.y, tf.theta)
        return [RosOut("tf", TFMessageMsg((t,)))]

    def _robot_pose(self, pose: Pose) -> list[RosOut]:
        if pose.frame != "map":
            return []
        rid = pose.robot_id
        t = _transform(f"{rid}/map", f"{rid}/base_link", pose.stamp, pose.x, pose.y, pose.theta)
        return [RosOut("tf", TFMessageMsg((t,)))]
