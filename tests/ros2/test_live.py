"""fleetmap ros2 on loopback with real zenoh: a scripted fleet (a stand-in merge server
publishing a global map, transforms and poses; a robot publishing its pose) on one router,
the gateway as a client of it and of a second router standing in for the ROS side
(zenoh-bridge-ros2dds's or rmw_zenohd's). What arrives on the ROS side is decoded with
rosbags and checked against what the fleet sent."""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore
from zenoh import ext

from fleetmap.devtools.loopback import free_port, wait_until
from fleetmap.ros2.commands import Ros2Command
from fleetmap.ros2.gateway import Gateway
from fleetmap.ros2.msgs import TYPES, OccupancyGridMsg, PoseStampedMsg, TFMessageMsg, type_hash
from fleetmap.ros2.rmw import Attachment, gid_for
from fleetmap.ros2.rosside import BridgePublisher, RmwPublisher, RosPublisher
from fleetmap.ros2.tap import FleetTap
from protocol.grid import OccupancyGrid
from protocol.gridcodec import MapStreamEncoder
from protocol.keys import Keys, RosKeys
from protocol.messages import Pose, Transform
from protocol.session import declare_publisher, drain, finish_query
from tests.conftest import SessionFactory

KEYS = Keys()
STORE = get_typestore(Stores.ROS2_JAZZY)


def _grid(seed: int = 0) -> OccupancyGrid:
    rng = np.random.default_rng(seed)
    cells = rng.choice(np.array([-1, 0, 100], np.int8), size=(40, 60))
    return OccupancyGrid(cells, 0.05, -1.5, -1.0, 0.0)


class ScriptedServer:
    """The merge server's outputs, scripted: global map stream + queryable, transforms,
    fleet poses."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.enc = MapStreamEncoder("global", "00000000000000b7")
        self.grid = _grid()
        self.enc.update(self.grid, time.time())
        self.map_pub = declare_publisher(session, KEYS, "global.map_delta")
        self.tf_pub = declare_publisher(session, KEYS, "global.transform", "r1")
        self.pose_pub = declare_publisher(session, KEYS, "global.pose", "r1")
        self.robot_pose = declare_publisher(session, KEYS, "robot.pose", "r1")
        self.queries = session.declare_queryable(
            KEYS.key("global.map"), zenoh.handlers.FifoChannel(8), complete=True
        )
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._halt.wait(0.01):
            for q in drain(self.queries):
                q.reply(KEYS.key("global.map"), self.enc.snapshot(time.time()).encode())
                finish_query(q)

    def change_map(self) -> OccupancyGrid:
        data = self.grid.data.copy()
        data[5:9, 10:30] = 100
        self.grid = OccupancyGrid(data, 0.05, -1.5, -1.0, 0.0)
        msg = self.enc.update(self.grid, time.time())
        assert msg is not None
        self.map_pub.put(msg.encode())
        return self.grid

    def poses(self) -> None:
        now = time.time()
        self.tf_pub.put(Transform("r1", "r0", True, now, 2.0, -1.0, 0.5).to_json())
        self.pose_pub.put(Pose("r1", now, 3.0, 4.0, 0.25, frame="fleet").to_json())
        self.robot_pose.put(Pose("r1", now, 1.0, 2.0, -0.25).to_json())

    def close(self) -> None:
        self._halt.set()
        self._thread.join(2)


class Link:
    def __init__(self, tap: FleetTap, pub: RosPublisher) -> None:
        self.gw = Gateway(tap, pub)
        self.stop = threading.Event()
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.tap, self.pub = tap, pub
        self.thread.start()

    def _run(self) -> None:
        try:
            self.gw.run(self.stop)
        except BaseException as e:  # collected: a failing loop must fail the test
            self.errors.append(e)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)
        self.pub.close()
        self.tap.close()
        assert not self.errors


@pytest.fixture
def fleet(open_session: SessionFactory) -> Iterator[tuple[str, ScriptedServer]]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    open_session(mode="router", listen=[ep])
    server = ScriptedServer(open_session(mode="client", connect=[ep]))
    yield ep, server
    server.close()


def _link(
    open_session: SessionFactory, fleet_ep: str, bridge: bool, ns: str = ""
) -> tuple[Link, str]:
    ros_ep = f"tcp/127.0.0.1:{free_port()}"
    open_session(mode="router", listen=[ros_ep])  # the bridge's / rmw_zenohd's router
    fleet_side = open_session(mode="client", connect=[fleet_ep])
    ros_side = open_session(mode="client", connect=[ros_ep])
    names = RosKeys(ns)
    pub: RosPublisher = (
        BridgePublisher(ros_side, names) if bridge else RmwPublisher(ros_side, names, "jazzy")
    )
    return Link(FleetTap(fleet_side, KEYS), pub), ros_ep


def _late_subscriber(
    session: zenoh.Session, key: str, got: list[zenoh.Sample]
) -> ext.AdvancedSubscriber[None]:
    """What a TRANSIENT_LOCAL reader does (rmw_zenoh; the bridge for RViz's map display)."""
    return ext.declare_advanced_subscriber(
        session,
        key,
        got.append,
        history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=ext.RecoveryConfig(heartbeat=True),
    )


def _assert_grid(cdr: bytes, grid: OccupancyGrid, frame: str) -> None:
    msg = STORE.deserialize_cdr(cdr, OccupancyGridMsg.TYPE)
    assert msg.header.frame_id == frame
    assert (msg.info.width, msg.info.height) == (grid.width, grid.height)
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == (-1.5, -1.0)
    assert np.array_equal(msg.data.reshape(grid.height, grid.width), grid.data)


def test_bridge_late_joiner_gets_the_map_without_a_new_change(
    open_session: SessionFactory, fleet: tuple[str, ScriptedServer]
) -> None:
    ep, server = fleet
    link, ros_ep = _link(open_session, ep, bridge=True, ns="/lab")
    try:
        # the gateway fetches the global map snapshot at start and publishes it once
        assert wait_until(lambda: link.gw.counters["map"] >= 1, timeout=10)
        published = link.gw.counters["map"]
        viewer = open_session(mode="client", connect=[ros_ep])
        got: list[zenoh.Sample] = []
        sub = _late_subscriber(viewer, "lab/map", got)
        assert wait_until(lambda: len(got) >= 1, timeout=10), "late joiner got no map"
        assert link.gw.counters["map"] == published  # nothing was published again
        _assert_grid(got[0].payload.to_bytes(), server.grid, "map")
        assert got[0].attachment is None  # the bridge layout has no attachment
        # a change arrives live as well
        changed = server.change_map()
        assert wait_until(lambda: len(got) >= 2, timeout=10)
        _assert_grid(got[-1].payload.to_bytes(), changed, "map")
        sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        link.close()


def test_bridge_poses_and_tf(
    open_session: SessionFactory, fleet: tuple[str, ScriptedServer]
) -> None:
    ep, server = fleet
    link, ros_ep = _link(open_session, ep, bridge=True)
    viewer = open_session(mode="client", connect=[ros_ep])
    poses: list[zenoh.Sample] = []
    tfs: list[zenoh.Sample] = []
    viewer.declare_subscriber("r1/pose", poses.append)
    viewer.declare_subscriber("tf", tfs.append)
    try:

        def arrived() -> bool:
            server.poses()
            return bool(poses) and len(tfs) >= 2

        assert wait_until(arrived, timeout=10, step=0.2)
        p = STORE.deserialize_cdr(poses[-1].payload.to_bytes(), PoseStampedMsg.TYPE)
        assert p.header.frame_id == "map"
        assert (p.pose.position.x, p.pose.position.y) == (3.0, 4.0)
        frames = set()
        for s in tfs:
            for t in STORE.deserialize_cdr(s.payload.to_bytes(), TFMessageMsg.TYPE).transforms:
                frames.add((t.header.frame_id, t.child_frame_id))
                if t.child_frame_id == "r1/map":
                    assert (t.transform.translation.x, t.transform.translation.y) == (2.0, -1.0)
                else:
                    assert (t.transform.translation.x, t.transform.translation.y) == (1.0, 2.0)
        assert frames == {("map", "r1/map"), ("r1/map", "r1/base_link")}
    finally:
        link.close()


def test_rmw_zenoh_keys_attachment_and_graph_tokens(
    open_session: SessionFactory, fleet: tuple[str, ScriptedServer]
) -> None:
    ep, server = fleet
    link, ros_ep = _link(open_session, ep, bridge=False)
    ros_node = open_session(mode="client", connect=[ros_ep])  # what a ROS 2 node sees
    t = OccupancyGridMsg.TYPE
    map_key = RosKeys().rmw("map", TYPES[t].dds_name, type_hash(t, "jazzy"))
    pose_t = PoseStampedMsg.TYPE
    pose_key = RosKeys().rmw("r1/pose", TYPES[pose_t].dds_name, type_hash(pose_t, "jazzy"))
    poses: list[zenoh.Sample] = []
    ros_node.declare_subscriber(pose_key, poses.append)
    try:
        assert wait_until(lambda: link.gw.counters["map"] >= 1, timeout=10)
        got: list[zenoh.Sample] = []
        sub = _late_subscriber(ros_node, map_key, got)
        assert wait_until(lambda: len(got) >= 1, timeout=10), "TRANSIENT_LOCAL reader got no map"
        _assert_grid(got[0].payload.to_bytes(), server.grid, "map")
        assert got[0].attachment is not None
        att = Attachment.decode(got[0].attachment.to_bytes())
        assert att.sequence_number == 1
        assert abs(att.source_timestamp - time.time_ns()) < 60e9

        assert wait_until(lambda: (server.poses(), len(poses) >= 2)[1], timeout=10, step=0.2)
        seqs = [Attachment.decode(s.attachment.to_bytes()).sequence_number for s in poses]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        STORE.deserialize_cdr(poses[0].payload.to_bytes(), pose_t)

        # the graph: what `ros2 topic list` / `ros2 topic info -v` read
        tokens = [
            str(r.ok.key_expr)
            for r in ros_node.liveliness().get("@ros2_lv/0/**", timeout=3.0)
            if r.ok is not None
        ]
        zid = str(link.pub.session.zid())  # type: ignore[attr-defined]
        assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/fleetmap" in tokens
        map_tok = [x for x in tokens if "/MP/" in x and "%map/" in x]
        assert len(map_tok) == 1
        parts = map_tok[0].split("/")
        assert len(parts) == 13 and all(parts)
        assert parts[9:] == [
            "%map",
            "nav_msgs::msg::dds_::OccupancyGrid_",
            type_hash(t, "jazzy"),
            ":1:,1:,:,:,,",  # RELIABLE + TRANSIENT_LOCAL + KEEP_LAST(1)
        ]
        assert att.gid == gid_for(map_tok[0])
        assert any("/MP/" in x and "%r1%pose/" in x for x in tokens)
        assert any("/MP/" in x and "%tf/" in x for x in tokens)
        sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        link.close()

    def graph_empty() -> bool:  # the tokens go away with the gateway
        return not [r for r in ros_node.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok]

    assert wait_until(graph_empty, timeout=10, step=0.2)


@pytest.mark.parametrize("bridge", [True, False])
def test_fleetmap_ros2_command_holds_two_sessions(
    open_session: SessionFactory, fleet: tuple[str, ScriptedServer], bridge: bool
) -> None:
    ep, server = fleet
    ros_ep = f"tcp/127.0.0.1:{free_port()}"
    open_session(mode="router", listen=[ros_ep])
    viewer = open_session(mode="client", connect=[ros_ep])
    t = OccupancyGridMsg.TYPE
    key = (
        "lab/map"
        if bridge
        else RosKeys("/lab", 7).rmw("map", TYPES[t].dds_name, type_hash(t, "kilted"))
    )
    got: list[zenoh.Sample] = []
    sub = _late_subscriber(viewer, key, got)
    argv = ["--connect", ep, "--ros-connect", ros_ep, "--namespace", "/lab"]
    argv += ["--bridge-keys"] if bridge else ["--domain", "7", "--distro", "kilted"]
    p = argparse.ArgumentParser()
    Ros2Command.add_arguments(p)
    stop = threading.Event()
    rc: list[int] = []
    thread = threading.Thread(target=lambda: rc.append(Ros2Command.run(p.parse_args(argv), stop)))
    thread.start()
    try:
        assert wait_until(lambda: len(got) >= 1, timeout=15), "no map on the ROS side"
        _assert_grid(got[0].payload.to_bytes(), server.grid, "map")
        assert (got[0].attachment is None) == bridge
    finally:
        stop.set()
        thread.join(15)
        sub.undeclare()  # type: ignore[no-untyped-call]
    assert rc == [0]


def test_fleetmap_ros2_reports_an_unreachable_ros_side(
    fleet: tuple[str, ScriptedServer], capsys: pytest.CaptureFixture[str]
) -> None:
    ep, _ = fleet
    p = argparse.ArgumentParser()
    Ros2Command.add_arguments(p)
    dead = f"tcp/127.0.0.1:{free_port()}"
    assert Ros2Command.run(p.parse_args(["--connect", ep, "--ros-connect", dead])) == 1
    assert f"cannot reach the ROS side at {dead}" in capsys.readouterr().err


def test_fleetmap_ros2_refuses_a_bad_domain(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    p = argparse.ArgumentParser()
    Ros2Command.add_arguments(p)
    monkeypatch.setenv("ROS_DOMAIN_ID", "abc")
    assert Ros2Command.run(p.parse_args([])) == 2
    assert "ROS_DOMAIN_ID='abc' is not a number" in capsys.readouterr().err
    monkeypatch.setenv("ROS_DOMAIN_ID", "300")
    assert Ros2Command.run(p.parse_args([])) == 2
    assert "ROS_DOMAIN_ID must be 0..232" in capsys.readouterr().err
    monkeypatch.delenv("ROS_DOMAIN_ID")
    assert Ros2Command.run(p.parse_args(["--namespace", "a-b"])) == 2
    assert "invalid ROS 2 namespace 'a-b'" in capsys.readouterr().err
