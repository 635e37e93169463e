"""Every ROS 2 message fleetmap encodes is byte-identical to what rosbags (an independent
CDR implementation) serialises for the same values, decodes back with rosbags and with our
own reader; the type hashes and schema texts match rosbags' RIHS01 for each distro."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from fleetmap.ros2.cdr import CDR_LE_HEADER, CdrError
from fleetmap.ros2.fleetview import grid_message
from fleetmap.ros2.msgs import (
    DISTROS,
    TYPES,
    Header,
    OccupancyGridMsg,
    PoseStampedMsg,
    Stamp,
    TFMessageMsg,
    TransformStampedMsg,
    quaternion_from_yaw,
    type_hash,
)
from protocol.grid import OccupancyGrid

STORE = get_typestore(Stores.ROS2_JAZZY)
DISTRO_STORES = {
    "humble": Stores.ROS2_HUMBLE,
    "jazzy": Stores.ROS2_JAZZY,
    "kilted": Stores.ROS2_KILTED,
    "rolling": Stores.LATEST,
}


def _rb_header(h: Header) -> object:
    T = STORE.types
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=h.stamp.sec, nanosec=h.stamp.nanosec),
        frame_id=h.frame_id,
    )


def _rb(msg: OccupancyGridMsg | PoseStampedMsg | TFMessageMsg) -> object:
    """The same values as a rosbags message object, built field by field."""
    T = STORE.types
    point = T["geometry_msgs/msg/Point"]
    quat = T["geometry_msgs/msg/Quaternion"]
    if isinstance(msg, OccupancyGridMsg):
        info = T["nav_msgs/msg/MapMetaData"](
            map_load_time=T["builtin_interfaces/msg/Time"](
                sec=msg.map_load_time.sec, nanosec=msg.map_load_time.nanosec
            ),
            resolution=msg.resolution,
            width=msg.width,
            height=msg.height,
            origin=T["geometry_msgs/msg/Pose"](
                position=point(*msg.origin_position), orientation=quat(*msg.origin_orientation)
            ),
        )
        return T[msg.TYPE](
            header=_rb_header(msg.header),
            info=info,
            data=np.frombuffer(msg.data, dtype=np.int8),
        )
    if isinstance(msg, PoseStampedMsg):
        pose = T["geometry_msgs/msg/Pose"](
            position=point(*msg.position), orientation=quat(*msg.orientation)
        )
        return T[msg.TYPE](header=_rb_header(msg.header), pose=pose)
    vec = T["geometry_msgs/msg/Vector3"]
    return T[msg.TYPE](
        transforms=[
            T["geometry_msgs/msg/TransformStamped"](
                header=_rb_header(t.header),
                child_frame_id=t.child_frame_id,
                transform=T["geometry_msgs/msg/Transform"](
                    translation=vec(*t.translation), rotation=quat(*t.rotation)
                ),
            )
            for t in msg.transforms
        ]
    )


def _check(msg: OccupancyGridMsg | PoseStampedMsg | TFMessageMsg) -> None:
    ours = msg.encode()
    theirs = bytes(STORE.serialize_cdr(_rb(msg), msg.TYPE))
    assert ours == theirs
    assert ours[:4] == CDR_LE_HEADER
    back = STORE.deserialize_cdr(ours, msg.TYPE)
    assert bytes(STORE.serialize_cdr(back, msg.TYPE)) == ours
    mine = type(msg).decode(ours)
    assert mine.encode() == ours
    if isinstance(msg, OccupancyGridMsg):  # resolution travels as float32
        assert math.isclose(mine.resolution, msg.resolution, rel_tol=1e-7)
        msg = OccupancyGridMsg(**{**msg.__dict__, "resolution": mine.resolution})
    assert mine == msg


def _grid(w: int, h: int, frame: str, stamp: float, yaw: float) -> OccupancyGridMsg:
    rng = np.random.default_rng(w * 31 + h)
    cells = rng.choice(np.array([-1, 0, 100, 37], np.int8), size=(h, w))
    return grid_message(OccupancyGrid(cells, 0.05, -12.5, 3.25, yaw), frame, stamp)


@pytest.mark.parametrize(
    ("w", "h", "frame", "yaw"),
    [(0, 0, "map", 0.0), (3, 2, "map", 0.3), (7, 5, "r1/map", -2.9), (1, 1, "ünïcode/map", 1.0)],
)
def test_occupancy_grid_is_byte_identical_to_rosbags(
    w: int, h: int, frame: str, yaw: float
) -> None:
    _check(_grid(w, h, frame, 1797153984.765291714, yaw))


def test_occupancy_grid_decoded_by_rosbags_has_our_values() -> None:
    grid = OccupancyGrid(np.array([[-1, 0, 100], [50, 0, 0]], np.int8), 0.05, -1.5, 2.0, 0.3)
    back = STORE.deserialize_cdr(grid_message(grid, "map", 12.5).encode(), OccupancyGridMsg.TYPE)
    assert (back.info.width, back.info.height) == (3, 2)
    assert back.data.tolist() == [-1, 0, 100, 50, 0, 0]  # row 0 first, like nav_msgs
    assert back.info.origin.position.x == -1.5 and back.info.origin.position.y == 2.0
    q = back.info.origin.orientation
    assert math.isclose(2 * math.atan2(q.z, q.w), 0.3)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (12, 500_000_000)


finite = st.floats(-1e6, 1e6, allow_nan=False)
frames = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=12)
stamps = st.builds(Stamp, st.integers(-(2**31), 2**31 - 1), st.integers(0, 999_999_999))
headers = st.builds(Header, stamps, frames)
vec3 = st.tuples(finite, finite, finite)
quat = st.tuples(finite, finite, finite, finite)
transforms = st.builds(TransformStampedMsg, headers, frames, vec3, quat)


@settings(max_examples=60, deadline=None)
@given(headers, vec3, quat)
def test_pose_stamped_is_byte_identical_to_rosbags(
    h: Header, p: tuple[float, float, float], q: tuple[float, float, float, float]
) -> None:
    _check(PoseStampedMsg(h, p, q))


@settings(max_examples=60, deadline=None)
@given(st.lists(transforms, max_size=4))
def test_tf_message_is_byte_identical_to_rosbags(ts: list[TransformStampedMsg]) -> None:
    _check(TFMessageMsg(tuple(ts)))


@pytest.mark.parametrize("distro", DISTROS)
@pytest.mark.parametrize("name", sorted(TYPES))
def test_type_hashes_match_rosbags_for_each_distro(distro: str, name: str) -> None:
    rosbags_hash = get_typestore(DISTRO_STORES[distro]).hash_rihs01(name)
    if distro == "humble":  # Humble's rmw_zenoh has no type hashes: it sends a placeholder
        assert type_hash(name, distro) == "TypeHashNotSupported"
        assert rosbags_hash == TYPES[name].hashes["jazzy"]  # same definition as later distros
    else:
        assert type_hash(name, distro) == rosbags_hash


@pytest.mark.parametrize("name", sorted(TYPES))
def test_schema_text_defines_the_hashed_types(name: str) -> None:
    """The ros2msg text we put in MCAP schemas, parsed by rosbags, hashes to the real type."""
    store = get_typestore(Stores.EMPTY)
    text = TYPES[name].definition
    parts = text.split("=" * 80 + "\n")
    types = dict(get_types_from_msg(parts[0], name))
    for part in parts[1:]:
        head, _, body = part.partition("\n")
        pkg, short = head.removeprefix("MSG: ").split("/")
        types.update(get_types_from_msg(body, f"{pkg}/msg/{short}"))
    store.register(types)
    assert store.hash_rihs01(name) == TYPES[name].hashes["jazzy"]


def test_dds_names() -> None:
    assert TYPES[OccupancyGridMsg.TYPE].dds_name == "nav_msgs::msg::dds_::OccupancyGrid_"
    assert TYPES[TFMessageMsg.TYPE].dds_name == "tf2_msgs::msg::dds_::TFMessage_"


def test_stamp_and_yaw_helpers() -> None:
    assert Stamp.from_seconds(1.25) == Stamp(1, 250_000_000)
    assert Stamp.from_seconds(1.9999999999) == Stamp(2, 0)
    x, y, z, w = quaternion_from_yaw(math.pi / 2)
    assert (x, y) == (0.0, 0.0) and math.isclose(z, w)


def test_bad_cdr_names_the_problem() -> None:
    good = _grid(3, 2, "map", 1.0, 0.0).encode()
    with pytest.raises(CdrError, match="not little-endian CDR"):
        OccupancyGridMsg.decode(b"\x00\x00\x00\x00" + good[4:])
    with pytest.raises(CdrError, match=r"truncated at byte \d+"):
        OccupancyGridMsg.decode(good[:-3])
    with pytest.raises(CdrError, match="unexpected bytes after the message"):
        OccupancyGridMsg.decode(good + b"\x01")
    with pytest.raises(CdrError, match="6 cells for a 2x2 grid"):
        OccupancyGridMsg(
            Header(Stamp(0, 0), "map"), Stamp(0, 0), 0.05, 2, 2, (0, 0, 0), (0, 0, 0, 1), b"\0" * 6
        ).encode()
    with pytest.raises(CdrError, match="NUL"):
        PoseStampedMsg(Header(Stamp(0, 0), "a\x00b"), (0, 0, 0), (0, 0, 0, 1)).encode()
    with pytest.raises(ValueError, match="unknown ROS 2 distro"):
        type_hash(OccupancyGridMsg.TYPE, "iron")
