"""The ROS 2 messages fleetmap speaks, encoded with :mod:`fleetmap.ros2.cdr`.

Four message types (plus the ones nested in them): ``nav_msgs/msg/OccupancyGrid``,
``geometry_msgs/msg/PoseStamped``, ``geometry_msgs/msg/TransformStamped`` inside
``tf2_msgs/msg/TFMessage``. Each dataclass encodes to exactly the bytes a ROS 2 node would
send (tests compare with ``rosbags``, an independent implementation) and decodes them back.

:data:`TYPES` holds, per type, its DDS name, its ``ros2msg`` definition (what an MCAP schema
and ``ros2 bag`` carry) and its REP-2016 type hash (RIHS01) per distro. The definitions
and hashes are the ROS 2 interface definitions, written here so that nothing is fetched at
run time; ``tests/ros2`` checks every hash against rosbags' ``hash_rihs01`` for that distro.
Humble predates type hashes (rmw_zenoh sends the placeholder ``TypeHashNotSupported``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Self

from fleetmap.ros2.cdr import CdrError, CdrReader, CdrWriter

__all__ = [
    "DISTROS",
    "TYPES",
    "Header",
    "OccupancyGridMsg",
    "PoseStampedMsg",
    "RosType",
    "Stamp",
    "TFMessageMsg",
    "TransformStampedMsg",
    "quaternion_from_yaw",
    "type_hash",
]

DISTROS = ("humble", "jazzy", "kilted", "rolling")
NO_TYPE_HASH = "TypeHashNotSupported"

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def quaternion_from_yaw(yaw: float) -> Quat:
    """A rotation about z by ``yaw`` radians as (x, y, z, w)."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


@dataclass(frozen=True)
class Stamp:
    """``builtin_interfaces/msg/Time``."""

    sec: int
    nanosec: int

    @classmethod
    def from_seconds(cls, t: float) -> Stamp:
        ns = round(t * 1e9)
        return cls(ns // 1_000_000_000, ns % 1_000_000_000)

    def seconds(self) -> float:
        return self.sec + self.nanosec * 1e-9

    def nanoseconds(self) -> int:
        return self.sec * 1_000_000_000 + self.nanosec

    def write(self, w: CdrWriter) -> None:
        w.int32(self.sec)
        w.uint32(self.nanosec)

    @classmethod
    def read(cls, r: CdrReader) -> Stamp:
        return cls(r.int32(), r.uint32())


@dataclass(frozen=True)
class Header:
    """``std_msgs/msg/Header``."""

    stamp: Stamp
    frame_id: str

    def write(self, w: CdrWriter) -> None:
        self.stamp.write(w)
        w.string(self.frame_id)

    @classmethod
    def read(cls, r: CdrReader) -> Header:
        return cls(Stamp.read(r), r.string())


def _write_floats(w: CdrWriter, values: tuple[float, ...]) -> None:
    for v in values:
        w.float64(v)


def _vec3(r: CdrReader) -> Vec3:
    return (r.float64(), r.float64(), r.float64())


def _quat(r: CdrReader) -> Quat:
    return (r.float64(), r.float64(), r.float64(), r.float64())


class _Msg:
    TYPE: ClassVar[str]

    def write(self, w: CdrWriter) -> None:
        raise TypeError(f"{type(self).__name__} cannot be written")

    def encode(self) -> bytes:
        """CDR little-endian with the encapsulation header: the bytes on the wire."""
        w = CdrWriter()
        self.write(w)
        return w.finish()

    @classmethod
    def read(cls, r: CdrReader) -> Self:
        raise TypeError(f"{cls.__name__} cannot be read")

    @classmethod
    def decode(cls, data: bytes) -> Self:
        r = CdrReader(data, cls.TYPE)
        msg = cls.read(r)
        r.end()
        return msg


@dataclass(frozen=True)
class PoseStampedMsg(_Msg):
    """``geometry_msgs/msg/PoseStamped``."""

    TYPE: ClassVar[str] = "geometry_msgs/msg/PoseStamped"
    header: Header
    position: Vec3
    orientation: Quat

    def write(self, w: CdrWriter) -> None:
        self.header.write(w)
        _write_floats(w, self.position)
        _write_floats(w, self.orientation)

    @classmethod
    def read(cls, r: CdrReader) -> Self:
        return cls(Header.read(r), _vec3(r), _quat(r))


@dataclass(frozen=True)
class TransformStampedMsg(_Msg):
    """``geometry_msgs/msg/TransformStamped``: ``child_frame_id`` in ``header.frame_id``."""

    TYPE: ClassVar[str] = "geometry_msgs/msg/TransformStamped"
    header: Header
    child_frame_id: str
    translation: Vec3
    rotation: Quat

    def write(self, w: CdrWriter) -> None:
        self.header.write(w)
        w.string(self.child_frame_id)
        _write_floats(w, self.translation)
        _write_floats(w, self.rotation)

    @classmethod
    def read(cls, r: CdrReader) -> Self:
        return cls(Header.read(r), r.string(), _vec3(r), _quat(r))


@dataclass(frozen=True)
class TFMessageMsg(_Msg):
    """``tf2_msgs/msg/TFMessage``."""

    TYPE: ClassVar[str] = "tf2_msgs/msg/TFMessage"
    transforms: tuple[TransformStampedMsg, ...]

    def write(self, w: CdrWriter) -> None:
        w.uint32(len(self.transforms))
        for t in self.transforms:
            t.write(w)

    @classmethod
    def read(cls, r: CdrReader) -> Self:
        n = r.uint32()
        if n > 1_000_000:
            raise CdrError(f"{cls.TYPE}: implausible transform count {n}")
        return cls(tuple(TransformStampedMsg.read(r) for _ in range(n)))


@dataclass(frozen=True)
class OccupancyGridMsg(_Msg):
    """``nav_msgs/msg/OccupancyGrid``; ``data`` is row-major int8, row 0 at the origin."""

    TYPE: ClassVar[str] = "nav_msgs/msg/OccupancyGrid"
    header: Header
    map_load_time: Stamp
    resolution: float
    width: int
    height: int
    origin_position: Vec3
    origin_orientation: Quat
    data: bytes

    def write(self, w: CdrWriter) -> None:
        if len(self.data) != self.width * self.height:
            raise CdrError(
                f"{self.TYPE}: {len(self.data)} cells for a {self.width}x{self.height} grid"
            )
        self.header.write(w)
        self.map_load_time.write(w)
        w.float32(self.resolution)
        w.uint32(self.width)
        w.uint32(self.height)
        _write_floats(w, self.origin_position)
        _write_floats(w, self.origin_orientation)
        w.int8_sequence(self.data)

    @classmethod
    def read(cls, r: CdrReader) -> Self:
        header = Header.read(r)
        load = Stamp.read(r)
        res, width, height = r.float32(), r.uint32(), r.uint32()
        pos, quat = _vec3(r), _quat(r)
        data = r.int8_sequence()
        if len(data) != width * height:
            raise CdrError(f"{cls.TYPE}: {len(data)} cells for a {width}x{height} grid")
        return cls(header, load, res, width, height, pos, quat, data)


@dataclass(frozen=True)
class RosType:
    """What the wire and a bag need to know about one message type."""

    name: str  # nav_msgs/msg/OccupancyGrid
    definition: str  # ros2msg text: the type, then each nested type after a ==== line
    hashes: dict[str, str]  # distro -> RIHS01_...

    @property
    def dds_name(self) -> str:
        """``nav_msgs::msg::dds_::OccupancyGrid_`` (what rmw_zenoh puts in its keys)."""
        pkg, kind, short = self.name.split("/")
        return f"{pkg}::{kind}::dds_::{short}_"


_SEP = "=" * 80 + "\n"
_DEFS = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/msg/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/msg/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/msg/PoseStamped": "std_msgs/Header header\nPose pose\n",
    "geometry_msgs/msg/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    ),
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "nav_msgs/msg/MapMetaData": (
        "builtin_interfaces/Time map_load_time\nfloat32 resolution\nuint32 width\n"
        "uint32 height\ngeometry_msgs/Pose origin\n"
    ),
    "nav_msgs/msg/OccupancyGrid": "std_msgs/Header header\nMapMetaData info\nint8[] data\n",
}
_NESTED = {
    "nav_msgs/msg/OccupancyGrid": (
        "std_msgs/msg/Header",
        "builtin_interfaces/msg/Time",
        "nav_msgs/msg/MapMetaData",
        "geometry_msgs/msg/Pose",
        "geometry_msgs/msg/Point",
        "geometry_msgs/msg/Quaternion",
    ),
    "geometry_msgs/msg/PoseStamped": (
        "std_msgs/msg/Header",
        "builtin_interfaces/msg/Time",
        "geometry_msgs/msg/Pose",
        "geometry_msgs/msg/Point",
        "geometry_msgs/msg/Quaternion",
    ),
    "tf2_msgs/msg/TFMessage": (
        "geometry_msgs/msg/TransformStamped",
        "std_msgs/msg/Header",
        "builtin_interfaces/msg/Time",
        "geometry_msgs/msg/Transform",
        "geometry_msgs/msg/Vector3",
        "geometry_msgs/msg/Quaternion",
    ),
}


def _definition(name: str) -> str:
    parts = [_DEFS[name]]
    for dep in _NESTED[name]:
        pkg, _, short = dep.split("/")
        parts.append(f"{_SEP}MSG: {pkg}/{short}\n{_DEFS[dep]}")
    return "".join(parts)


def _hashes(jazzy: str) -> dict[str, str]:
    # These definitions have not changed since Iron: one hash for every distro that has them.
    return {"humble": NO_TYPE_HASH, "jazzy": jazzy, "kilted": jazzy, "rolling": jazzy}


TYPES: dict[str, RosType] = {
    t.name: t
    for t in (
        RosType(
            OccupancyGridMsg.TYPE,
            _definition(OccupancyGridMsg.TYPE),
            _hashes("RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7"),
        ),
        RosType(
            PoseStampedMsg.TYPE,
            _definition(PoseStampedMsg.TYPE),
            _hashes("RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"),
        ),
        RosType(
            TFMessageMsg.TYPE,
            _definition(TFMessageMsg.TYPE),
            _hashes("RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"),
        ),
    )
}


def type_hash(type_name: str, distro: str) -> str:
    """The RIHS01 hash of ``type_name`` for ``distro`` (``TypeHashNotSupported`` on Humble)."""
    if distro not in DISTROS:
        raise ValueError(f"unknown ROS 2 distro {distro!r}; expected one of {DISTROS}")
    try:
        return TYPES[type_name].hashes[distro]
    except KeyError:
        raise ValueError(f"fleetmap does not speak {type_name!r}; known: {sorted(TYPES)}") from None
