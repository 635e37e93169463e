"""Fleet samples -> ROS messages (pure), and the MCAP/bag files' error paths."""

from __future__ import annotations

import math
import struct
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.rosbag2 import Reader

from fleetmap.ros2.bag import BagError, BagWriter, read_bag
from fleetmap.ros2.fleetview import GLOBAL, FleetToRos, robot_topic
from fleetmap.ros2.mcap import McapError, McapReader, McapWriter
from fleetmap.ros2.msgs import OccupancyGridMsg, PoseStampedMsg, TFMessageMsg
from protocol.grid import OccupancyGrid
from protocol.gridcodec import MapStreamEncoder
from protocol.keys import Keys
from protocol.messages import Pose, Transform

KEYS = Keys()


def _grid(fill: int) -> OccupancyGrid:
    data = np.full((8, 12), -1, np.int8)
    data[2:5, 3:9] = fill
    return OccupancyGrid(data, 0.1, 1.0, 2.0, 0.0)


def test_global_map_stream_becomes_occupancy_grids_and_gaps_ask_for_a_snapshot() -> None:
    view = FleetToRos(KEYS)
    enc = MapStreamEncoder("global", "00000000000000c3")
    first = enc.update(_grid(0), time.time())
    second = enc.update(_grid(100), time.time())
    assert first is not None and second is not None
    key = KEYS.key("global.map_delta")
    assert view.on_sample(key, second.encode()) == []  # a delta with nothing to apply on
    assert view.wants_snapshot == {GLOBAL}
    out = view.on_sample(KEYS.key("global.map"), enc.snapshot(time.time()).encode())
    assert view.wants_snapshot == set()
    assert [o.topic for o in out] == ["map"]
    msg = out[0].msg
    assert isinstance(msg, OccupancyGridMsg) and msg.header.frame_id == "map"
    assert np.array_equal(np.frombuffer(msg.data, np.int8).reshape(8, 12), _grid(100).data)
    third = enc.update(_grid(50), time.time())
    assert third is not None
    (o,) = view.on_sample(key, third.encode())
    assert isinstance(o.msg, OccupancyGridMsg)
    assert o.msg.data == _grid(50).data.tobytes()


def test_robot_maps_only_when_asked() -> None:
    enc = MapStreamEncoder("r-2", "00000000000000c4")
    snap = enc.update(_grid(0), time.time())
    assert snap is not None
    key = KEYS.key("robot.map_delta", "r-2")
    assert FleetToRos(KEYS, robot_maps=False).on_sample(key, snap.encode()) == []
    (o,) = FleetToRos(KEYS, robot_maps=True).on_sample(key, snap.encode())
    assert o.topic == "r_2/map"
    assert isinstance(o.msg, OccupancyGridMsg) and o.msg.header.frame_id == "r-2/map"


def test_poses_and_transforms() -> None:
    view = FleetToRos(KEYS)
    now = 1797153984.5
    (o,) = view.on_sample(
        KEYS.key("global.pose", "r1"), Pose("r1", now, 1.0, 2.0, 0.5, frame="fleet").to_json()
    )
    assert o.topic == "r1/pose" and isinstance(o.msg, PoseStampedMsg)
    assert o.msg.header.frame_id == "map" and o.msg.position == (1.0, 2.0, 0.0)
    assert math.isclose(2 * math.atan2(o.msg.orientation[2], o.msg.orientation[3]), 0.5)
    # a map-frame pose on the fleet stream is not a fleet pose
    assert view.on_sample(KEYS.key("global.pose", "r1"), Pose("r1", now, 1, 2, 0).to_json()) == []
    placed = Transform("r1", "r0", True, now, 3.0, 4.0, -1.0).to_json()
    (tf,) = view.on_sample(KEYS.key("global.transform", "r1"), placed)
    assert isinstance(tf.msg, TFMessageMsg) and tf.topic == "tf"
    (t,) = tf.msg.transforms
    assert (t.header.frame_id, t.child_frame_id, t.translation) == ("map", "r1/map", (3, 4, 0))
    unplaced = Transform("r1", "r0", False, now).to_json()
    assert view.on_sample(KEYS.key("global.transform", "r1"), unplaced) == []
    (rp,) = view.on_sample(KEYS.key("robot.pose", "r1"), Pose("r1", now, 5, 6, 0).to_json())
    assert isinstance(rp.msg, TFMessageMsg)
    assert rp.msg.transforms[0].child_frame_id == "r1/base_link"
    assert rp.msg.transforms[0].header.frame_id == "r1/map"


def test_bad_samples_are_counted_not_raised() -> None:
    view = FleetToRos(KEYS)
    assert view.on_sample(KEYS.key("global.map_delta"), b"\x00garbage") == []
    assert view.on_sample(KEYS.key("robot.pose", "r1"), b"{}") == []
    assert view.on_sample("elsewhere/entirely", b"x") == []  # not a fleet key: ignored
    assert view.bad == 2


@pytest.mark.parametrize(
    ("rid", "topic"), [("r1", "r1/pose"), ("a-b", "a_b/pose"), ("7", "robot_7/pose")]
)
def test_robot_topics_are_ros_names(rid: str, topic: str) -> None:
    assert robot_topic(rid, "pose") == topic


def test_mcap_round_trip_and_errors(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    w = McapWriter(path)
    sid = w.add_schema("pkg/msg/T", "ros2msg", b"int32 a\n")
    cid = w.add_channel("/t", "cdr", sid, {"k": "v"})
    raw = w.add_channel("fleet/robot/r1/pose", "json", 0, {})
    w.write(cid, 10, b"\x00\x01\x00\x00abcd")
    w.write(raw, 11, b"{}")
    w.close()
    got = list(McapReader(path).messages())
    assert [(m.channel.topic, m.log_time, m.data) for m in got] == [
        ("/t", 10, b"\x00\x01\x00\x00abcd"),
        ("fleet/robot/r1/pose", 11, b"{}"),
    ]
    assert got[0].channel.schema_name == "pkg/msg/T" and got[0].channel.metadata == {"k": "v"}
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: data.rindex(b"{}") + 1])  # killed mid-write
    with pytest.raises(McapError, match=r"without a footer|truncated"):
        list(McapReader(tmp_path / "cut.mcap").messages())
    partial = McapReader(tmp_path / "cut.mcap", partial=True)
    assert [m.log_time for m in partial.messages()] == [10]  # what a killed recorder wrote
    assert partial.truncated_at is not None
    (tmp_path / "bad.mcap").write_bytes(b"NOTMCAP!" + data[8:])
    with pytest.raises(McapError, match="bad magic"):
        list(McapReader(tmp_path / "bad.mcap").messages())
    chunk = data[:8] + struct.pack("<BQ", 0x06, 0) + data[8:]
    (tmp_path / "chunk.mcap").write_bytes(chunk)
    with pytest.raises(McapError, match="chunked MCAP"):
        list(McapReader(tmp_path / "chunk.mcap").messages())


def test_bag_refuses_to_overwrite_and_reports_missing(tmp_path: Path) -> None:
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "other.txt").write_text("x")
    with pytest.raises(BagError, match="already exists"):
        BagWriter(tmp_path / "busy")
    with pytest.raises(BagError, match="no such bag"):
        list(read_bag(tmp_path / "nothing"))
    with pytest.raises(BagError, match=r"no \.mcap file"):
        list(read_bag(tmp_path / "busy"))


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 3), st.binary(max_size=64), st.integers(0, 10**6)),
        min_size=1,
        max_size=30,
    )
)
def test_mcap_files_read_the_same_with_rosbags(msgs: list[tuple[int, bytes, int]]) -> None:
    """Our writer's files, read by rosbags' MCAP reader (an independent implementation)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "x.mcap"
        w = McapWriter(path)
        sid = w.add_schema("pkg/msg/T", "ros2msg", b"uint8[] data\n")
        topics = ["/a", "/b/c", "fleet/robot/r1/pose", "fleet/global/status"]
        chans = [
            w.add_channel(t, "cdr" if t.startswith("/") else "json", sid if i < 2 else 0, {})
            for i, t in enumerate(topics)
        ]
        t = 1_700_000_000_000_000_000
        expected = []
        for ch, data, dt in msgs:
            t += dt
            w.write(chans[ch], t, data)
            expected.append((topics[ch], t, data))
        w.close()
        with Reader(path) as r:
            got = [(c.topic, ts, bytes(d)) for c, ts, d in r.messages()]
            types = {c.topic: c.msgtype for c in r.connections}
        assert got == expected
        assert types["/a"] == "pkg/msg/T"
        assert [
            (m.channel.topic, m.log_time, m.data) for m in McapReader(path).messages()
        ] == expected
