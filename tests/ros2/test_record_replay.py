"""fleetmap record / replay with the real merge server (its main(), the router, in a
thread) and a stand-in robot on loopback: the bag opens with rosbags (directory reader,
MCAP reader, its own schemas), its last OccupancyGrid is the server's global map, and
replaying the robot streams into a fresh fleet makes a second merge server build the same
global map."""

from __future__ import annotations

import argparse
import threading
from pathlib import Path

import cv2
import numpy as np
import zenoh
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from fleetmap.devtools.loopback import free_port, wait_until
from fleetmap.ros2.bag import BagWriter
from fleetmap.ros2.commands import RecordCommand, ReplayCommand
from fleetmap.ros2.fleetview import GLOBAL
from fleetmap.ros2.gateway import Recorder
from fleetmap.ros2.msgs import type_hash
from fleetmap.ros2.tap import FleetTap
from protocol.grid import OccupancyGrid
from protocol.gridcodec import decode_snapshot
from protocol.keys import Keys
from protocol.mapfile import grid_to_image
from protocol.messages import MapSnapshot
from tests.conftest import SessionFactory
from tests.fleet_support import FakeRobot
from tests.integration.test_merge_server import PAIR, Server, _client

KEYS = Keys()
STORE = get_typestore(Stores.ROS2_JAZZY)


def _global_map(session: zenoh.Session) -> OccupancyGrid | None:
    for r in session.get(KEYS.key("global.map"), timeout=3.0):
        if r.ok is not None:
            grid = decode_snapshot(MapSnapshot.decode(r.ok.payload.to_bytes()))
            return grid if grid.width else None
    return None


def _grid_of(msg: object) -> OccupancyGrid:
    info = msg.info  # type: ignore[attr-defined]
    q = info.origin.orientation
    yaw = float(2 * np.arctan2(q.z, q.w))
    data = np.asarray(msg.data, dtype=np.int8).reshape(info.height, info.width)  # type: ignore[attr-defined]
    return OccupancyGrid(
        data, float(info.resolution), info.origin.position.x, info.origin.position.y, yaw
    )


def _same(a: OccupancyGrid, b: OccupancyGrid) -> bool:
    """Same cells and geometry (resolution travels as float32 in ROS)."""
    return (
        a.data.shape == b.data.shape
        and np.array_equal(a.data, b.data)
        and np.isclose(a.resolution, b.resolution, rtol=1e-6)
        and np.allclose(
            [a.origin_x, a.origin_y, a.origin_yaw], [b.origin_x, b.origin_y, b.origin_yaw]
        )
    )


def test_record_then_replay_into_a_fresh_fleet(
    open_session: SessionFactory, tmp_path: Path
) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
    server = Server(tmp_path / "a", ep).start()
    bag_dir = tmp_path / "mission"
    robot = FakeRobot(_client(open_session, ep), KEYS, "r1")
    viewer = _client(open_session, ep)
    rec_session = _client(open_session, ep)
    tap = FleetTap(rec_session, KEYS, everything=True)
    bag = BagWriter(bag_dir)
    rec = Recorder(tap, bag)
    stop = threading.Event()
    errors: list[BaseException] = []

    def record() -> None:
        try:
            rec.run(stop)
        except BaseException as e:
            errors.append(e)

    thread = threading.Thread(target=record, daemon=True)
    try:
        thread.start()
        robot.update(PAIR.a, send=False)
        robot.come_up()  # the server and the recorder fetch r1's map through its queryable
        for i in range(3):
            robot.pose(0.1 * i, 0.2, 0.05)
        assert wait_until(lambda: _global_map(viewer) is not None, timeout=30, step=0.2)

        def recorded_final_map() -> bool:
            robot.pose(0.3, 0.2, 0.05)
            g, mine = _global_map(viewer), tap.view.grid(GLOBAL)
            return g is not None and mine is not None and g.equals(mine)

        assert wait_until(recorded_final_map, timeout=30, step=0.3)
        final = _global_map(viewer)
        assert final is not None
    finally:
        stop.set()
        thread.join(10)
        tap.close()
        bag.close()
        robot.close()
        assert server.halt() == 0
    assert not errors
    png = tmp_path / "global_map.png"
    assert rec.write_png(png)
    image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    assert image is not None and image.shape == final.data.shape
    assert np.array_equal(image, grid_to_image(final))

    # --- the bag, read by rosbags -----------------------------------------------------
    with Reader(bag_dir) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert {"/map", "/r1/map", "/r1/pose", "/tf"} <= set(topics)
        assert topics["/map"].msgtype == "nav_msgs/msg/OccupancyGrid"
        maps = [
            STORE.deserialize_cdr(raw, "nav_msgs/msg/OccupancyGrid")
            for _, _, raw in reader.messages([topics["/map"]])
        ]
        robot_maps = [
            STORE.deserialize_cdr(raw, "nav_msgs/msg/OccupancyGrid")
            for _, _, raw in reader.messages([topics["/r1/map"]])
        ]
        frames = {
            (t.header.frame_id, t.child_frame_id)
            for _, _, raw in reader.messages([topics["/tf"]])
            for t in STORE.deserialize_cdr(raw, "tf2_msgs/msg/TFMessage").transforms
        }
    assert _same(_grid_of(maps[-1]), final)
    assert maps[-1].header.frame_id == "map"
    assert _same(_grid_of(robot_maps[-1]), PAIR.a)
    assert robot_maps[-1].header.frame_id == "r1/map"
    assert frames == {("map", "r1/map"), ("r1/map", "r1/base_link")}

    # its own schemas are enough for a reader without ROS type definitions
    with AnyReader([bag_dir]) as any_reader:
        conn = next(c for c in any_reader.connections if c.topic == "/map")
        *_, (_, _, raw) = any_reader.messages([conn])
        assert _same(_grid_of(any_reader.deserialize(raw, conn.msgtype)), final)

    # the MCAP file also holds the fleetmap streams as they travelled
    with Reader(next(bag_dir.glob("*.mcap"))) as mcap:
        raw_topics = {c.topic: c.ext.serialization_format for c in mcap.connections}
    assert raw_topics["fleet/robot/r1/pose"] == "json"
    assert raw_topics["fleet/robot/r1/map"] == "msgpack"  # the snapshot reply
    assert raw_topics["fleet/robot/r1/alive"] == "json"  # liveliness

    # --- replay the robot streams into a fresh fleet with its own merge server --------
    ep2 = f"tcp/127.0.0.1:{free_port()}"
    server2 = Server(tmp_path / "b", ep2).start()
    viewer2 = _client(open_session, ep2)
    args = argparse.Namespace(
        bag=bag_dir,
        connect=[ep2],
        zenoh_config=None,
        prefix="fleet",
        recorded_prefix="fleet",
        rate=1.0,
        robots_only=True,
    )
    try:
        assert ReplayCommand.run(args) == 0
        assert wait_until(
            lambda: (g := _global_map(viewer2)) is not None and g.equals(final),
            timeout=30,
            step=0.3,
        )
    finally:
        assert server2.halt() == 0


def test_record_command_writes_a_bag_rosbags_opens(
    open_session: SessionFactory, tmp_path: Path
) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    open_session(mode="router", listen=[ep])
    robot = FakeRobot(_client(open_session, ep), KEYS, "r1")
    robot.update(PAIR.a, send=False)
    robot.come_up()
    out = tmp_path / "bag"
    args = argparse.Namespace(
        out=out, connect=[ep], zenoh_config=None, prefix="fleet", duration=1.5, distro="kilted"
    )
    try:
        assert RecordCommand.run(args) == 0
    finally:
        robot.close()
    with Reader(out) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert topics["/r1/map"].digest == type_hash("nav_msgs/msg/OccupancyGrid", "kilted")
        raw = [r for _, _, r in reader.messages([topics["/r1/map"]])]
    assert _same(_grid_of(STORE.deserialize_cdr(raw[-1], "nav_msgs/msg/OccupancyGrid")), PAIR.a)
    assert "ros_distro: kilted" in (out / "metadata.yaml").read_text()
    assert RecordCommand.run(args) == 2  # the bag exists now: a second record is refused
