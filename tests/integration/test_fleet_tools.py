"""The person-facing tools (inspect, watch, get-map, drive) against real zenoh sessions on
loopback: a stand-in robot and server publish through the real keys, the tools run their
real main()."""

from __future__ import annotations

import json
import threading
from importlib.metadata import entry_points
from pathlib import Path

import pytest
import zenoh

from fleetmap.cli import main
from fleetmap.devtools.loopback import wait_until
from protocol.gridcodec import MapStreamEncoder
from protocol.keys import Keys
from protocol.mapfile import read_map
from protocol.messages import (
    Pose,
    RobotEntry,
    RobotStatus,
    ServerStatus,
    Transform,
    VelocityCommand,
)
from protocol.session import declare_publisher
from tests.conftest import SessionFactory
from tests.support import CallbackErrors

DATA = Path(__file__).resolve().parents[1] / "data" / "maps"
KEYS = Keys()


class Publisher(threading.Thread):
    """Publishes status/transform/server status at 10 Hz until stopped."""

    def __init__(self, session: zenoh.Session) -> None:
        super().__init__(daemon=True)
        self.session = session
        self.halt = threading.Event()

    def run(self) -> None:
        st = declare_publisher(self.session, KEYS, "robot.status", "r1")
        tf = declare_publisher(self.session, KEYS, "global.transform", "r1")
        gs = declare_publisher(self.session, KEYS, "global.status")
        while not self.halt.wait(0.1):
            st.put(
                RobotStatus(
                    "r1",
                    1.0,
                    "mapping",
                    3.0,
                    "0.1.0",
                    scan_rate_hz=5.5,
                    slam_ms=2.0,
                    motor_state="driving",
                ).to_json()
            )
            tf.put(Transform("r1", "r1", True, 1.0, 0.5, -0.25, 0.1, 1.0, "reference").to_json())
            gs.put(
                ServerStatus(
                    1.0, 3.0, "0.1.0", "r1", (RobotEntry("r1", True, True, 4),), 7
                ).to_json()
            )


def test_inspect_shows_robots_status_and_placement(
    open_session: SessionFactory,
    router: zenoh.Session,
    router_endpoint: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    robot = open_session(mode="client", connect=[router_endpoint])
    token = robot.liveliness().declare_token(KEYS.key("robot.alive", "r1"))
    server_token = router.liveliness().declare_token(KEYS.key("global.alive"))
    pub = Publisher(robot)
    pub.start()
    try:
        assert main(["inspect", "--connect", router_endpoint, "--wait", "1.0", "--json"]) == 0
    finally:
        pub.halt.set()
        pub.join()
    report = json.loads(capsys.readouterr().out)
    assert report["server"]["alive"] and report["server"]["reference"] == "r1"
    (r1,) = report["robots"]
    assert r1["robot"] == "r1" and r1["alive"] and r1["mode"] == "mapping"
    assert r1["placed"] and r1["transform"] == [0.5, -0.25, 0.1]
    del token, server_token


def test_inspect_and_others_fail_cleanly_without_a_fleet(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["inspect", "--connect", "tcp/127.0.0.1:9", "--wait", "0"]) == 1
    assert "cannot reach the fleet at tcp/127.0.0.1:9" in capsys.readouterr().err
    assert main(["get-map", "BAD/ID", "-o", "x.yaml"]) == 2
    assert "invalid robot id" in capsys.readouterr().err
    assert main(["drive", "r1", "--vx", "100"]) == 2
    assert "cmd_vel.vx" in capsys.readouterr().err


def test_get_map_writes_the_answered_map(
    open_session: SessionFactory,
    router: zenoh.Session,
    router_endpoint: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    grid = read_map(DATA / "aws_bookstore" / "map.yaml")
    enc = MapStreamEncoder("global", "00000000000000aa")
    enc.update(grid, 0.0)

    def on_query(q: zenoh.Query) -> None:
        with q:
            q.reply(KEYS.key("global.map"), enc.snapshot(1.0).encode())

    robot = open_session(mode="client", connect=[router_endpoint])
    robot.declare_queryable(KEYS.key("global.map"), on_query, complete=True)
    out = tmp_path / "global.yaml"
    assert main(["get-map", "global", "-o", str(out), "--connect", router_endpoint]) == 0
    assert read_map(out).equals(grid)
    assert json.loads(capsys.readouterr().out)["seq"] == 1
    # nobody answers for r9
    assert (
        main(
            [
                "get-map",
                "r9",
                "-o",
                str(tmp_path / "r9.yaml"),
                "--connect",
                router_endpoint,
                "--timeout",
                "1",
            ]
        )
        == 1
    )
    assert "no map answered" in capsys.readouterr().err


def test_drive_repeats_then_stops(
    open_session: SessionFactory,
    router: zenoh.Session,
    router_endpoint: str,
    capsys: pytest.CaptureFixture[str],
    callback_errors: CallbackErrors,
) -> None:
    robot = open_session(mode="client", connect=[router_endpoint])
    got: list[VelocityCommand] = []
    listening = threading.Event()
    listening.set()

    def on_command(s: zenoh.Sample) -> None:
        if listening.is_set():
            got.append(VelocityCommand.decode(s.payload.to_bytes()))

    robot.declare_subscriber(KEYS.key("robot.cmd_vel", "r1"), callback_errors.guard(on_command))
    # the robot's status counts the commands it received, as the agent's does
    status = declare_publisher(robot, KEYS, "robot.status", "r1")
    halt = threading.Event()

    def report() -> None:
        while not halt.wait(0.1):
            counters = {"cmd_vel_received": len(got)}
            status.put(RobotStatus("r1", 0.0, "mapping", 1.0, "t", counters=counters).to_json())

    reporter = threading.Thread(target=report, daemon=True)
    reporter.start()
    probe = open_session(mode="client", connect=[router_endpoint])
    pub = probe.declare_publisher(KEYS.key("robot.cmd_vel", "r1"))
    assert wait_until(lambda: pub.matching_status.matching)
    argv = ["drive", "r1", "--vx", "0.2", "--wz", "-0.5", "--duration", "0.6", "--rate", "20"]
    try:
        assert main([*argv, "--connect", router_endpoint]) == 0
        assert wait_until(lambda: len(got) >= 8 and got[-1].vx == 0.0)
        moving = [c for c in got if c.vx != 0.0]
        assert len(moving) >= 5 and all((c.vx, c.wz) == (0.2, -0.5) for c in moving)
        assert (got[-1].vx, got[-1].vy, got[-1].wz) == (0.0, 0.0, 0.0)
        assert json.loads(capsys.readouterr().out)["received"] >= 5
        # a robot that reports but does not take the commands: drive fails and says so
        listening.clear()
        assert main([*argv, "--connect", router_endpoint]) == 1
        assert "no command reached r1: not allowed, or not listening" in capsys.readouterr().err
    finally:
        halt.set()
        reporter.join(5)
    # and one that does not even report
    assert main(["drive", "r2", "--duration", "0.2", "--connect", router_endpoint]) == 1
    assert "no status from r2" in capsys.readouterr().err


def test_watch_prints_decoded_samples(
    open_session: SessionFactory,
    router: zenoh.Session,
    router_endpoint: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    robot = open_session(mode="client", connect=[router_endpoint])
    pub = declare_publisher(robot, KEYS, "robot.pose", "r1")
    halt = threading.Event()

    def spam() -> None:
        while not halt.wait(0.05):
            pub.put(Pose("r1", 1.0, 1.0, 2.0, 0.5).to_json())
            pub.put(b"garbage")

    t = threading.Thread(target=spam, daemon=True)
    t.start()
    try:
        assert (
            main(
                [
                    "watch",
                    "fleet/robot/*/pose",
                    "--count",
                    "4",
                    "--duration",
                    "10",
                    "--connect",
                    router_endpoint,
                ]
            )
            == 0
        )
    finally:
        halt.set()
        t.join()
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(lines) == 4
    good = [x for x in lines if "error" not in x]
    bad = [x for x in lines if "error" in x]
    assert good and bad
    assert good[0]["x"] == 1.0 and good[0]["robot"] == "r1"
    assert "pose" in bad[0]["error"]


def test_zenoh_cli_decoder_plugin_is_registered_and_decodes() -> None:
    (ep,) = [e for e in entry_points(group="zenoh_cli.codecs.decoders") if e.name == "fleetmap"]
    decode = ep.load()
    out = json.loads(decode("lab/robot/r2/pose", Pose("r2", 1.0, 3.0, 4.0, 0.0).encode()))
    assert out["x"] == 3.0 and out["robot"] == "r2"
    # zenoh-cli passes the sample's KeyExpr, not a str
    pose = Pose("r2", 1.0, 3.0, 4.0, 0.0).encode()
    assert json.loads(decode(zenoh.KeyExpr("lab/robot/r2/pose"), pose))["x"] == 3.0
    # a map stream's first message is a snapshot, not a delta
    enc = MapStreamEncoder("r2", "00000000000000bb")
    enc.update(read_map(DATA / "aws_bookstore" / "map.yaml"), 0.0)
    snap = json.loads(decode(zenoh.KeyExpr("lab/robot/r2/map/delta"), enc.snapshot(1.0).encode()))
    assert snap["type"] == "map_snapshot" and "error" not in snap, snap
    assert "not a fleet key" in decode("other/thing", b"x")
