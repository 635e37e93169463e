"""The real merge-server (its main(), the router) on the shipped router-lan.json5 with the
ACL ``fleetmap acl`` writes: everything the server does with robots and viewers still works
under deny-by-default (presence, map streams and snapshot queries, global map, transforms,
status), and a viewer's velocity command still goes nowhere."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from fleetmap.devtools.loopback import free_port, wait_until
from fleetmap.user_dictionary import read_users
from merge_server.__main__ import main
from protocol.gridcodec import MapReceiver
from protocol.messages import (
    MapDelta,
    ServerStatus,
    Transform,
    VelocityCommand,
    decode_map_message,
)
from protocol.session import ZenohSettings, close_quietly, open_session, qos
from tests.deploy.fleet import FAST_FAIL, KEYS, ZENOH_DIR, generate_router_config
from tests.fleet_support import FakeRobot
from tests.support import CallbackErrors
from tests.unit.merging.helpers import willow_pair

PAIR = willow_pair(0.7, 3)


class SecureServer:
    def __init__(self, tmp: Path) -> None:
        self.router_cfg = generate_router_config(tmp, "usrpwd")
        self.users = tmp / "users.txt"
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        cfg = tmp / "server.toml"
        cfg.write_text(
            "[server]\n"
            f'state_dir = "{tmp / "state"}"\nloop_hz = 50\nreference = "r1"\n'
            "[zenoh]\n"
            f'config_file = "{self.router_cfg}"\n'
            f'listen = ["{self.endpoint}"]\n'
            "[zenoh.overrides]\n"
            f'"transport/auth/usrpwd/dictionary_file" = "{self.users}"\n'
            "[merging]\ninterval_s = 0.2\nmin_new_cells = 0\n"
        )
        self.stop = threading.Event()
        self.rc: list[int] = []
        args = ["--config", str(cfg), "--log-level", "WARNING"]
        self.thread = threading.Thread(
            target=lambda: self.rc.append(main(args, stop=self.stop)), daemon=True
        )
        self.sessions: list[zenoh.Session] = []

    def client(self, who: str) -> zenoh.Session:
        kind = "robot" if who.startswith("r") else who
        settings = ZenohSettings(
            config_file=str(ZENOH_DIR / f"{kind}-lan.json5"),
            connect=(self.endpoint,),
            overrides={
                **FAST_FAIL,
                "transport/auth/usrpwd/user": who,
                "transport/auth/usrpwd/password": read_users(self.users)[who],
            },
        )
        opened: list[zenoh.Session] = []

        def try_open() -> bool:
            try:
                opened.append(open_session(settings))
            except Exception:
                return False
            return True

        assert wait_until(try_open, timeout=15.0), f"{who} cannot reach the merge server"
        self.sessions.append(opened[0])
        return opened[0]

    def close(self) -> None:
        self.stop.set()
        self.thread.join(30)
        for s in reversed(self.sessions):
            close_quietly(s)


@pytest.fixture
def server(tmp_path: Path) -> Iterator[SecureServer]:
    s = SecureServer(tmp_path)
    s.thread.start()
    try:
        yield s
    finally:
        s.close()
    assert not s.thread.is_alive() and s.rc == [0]


def test_the_merge_server_works_through_its_own_acl(
    server: SecureServer, callback_errors: CallbackErrors
) -> None:
    viewer = server.client("viewer")
    transforms: dict[str, Transform] = {}
    statuses: list[ServerStatus] = []
    global_rx = MapReceiver()
    lock = threading.Lock()

    def on_tf(s: zenoh.Sample) -> None:
        tf = Transform.decode(s.payload.to_bytes())
        with lock:
            transforms[tf.robot_id] = tf

    def on_status(s: zenoh.Sample) -> None:
        with lock:
            statuses.append(ServerStatus.decode(s.payload.to_bytes()))

    def on_map(s: zenoh.Sample) -> None:
        msg = decode_map_message(s.payload.to_bytes())
        with lock:
            if isinstance(msg, MapDelta):
                global_rx.on_delta(msg)
            else:
                global_rx.on_snapshot(msg)

    # a sample that does not decode, or a gap in the global stream, raises in the callback:
    # callback_errors fails the test
    viewer.declare_subscriber(KEYS.wildcard("global.transform"), callback_errors.guard(on_tf))
    viewer.declare_subscriber(KEYS.key("global.status"), callback_errors.guard(on_status))
    viewer.declare_subscriber(KEYS.key("global.map_delta"), callback_errors.guard(on_map))

    robots = {rid: FakeRobot(server.client(rid), KEYS, rid) for rid in ("r1", "r2")}
    try:
        robots["r1"].update(PAIR.a, send=False)
        robots["r2"].update(PAIR.b, send=False)
        robots["r1"].come_up()
        robots["r2"].come_up()

        def placed() -> bool:
            with lock:
                tf = transforms.get("r2")
            return tf is not None and tf.placed and tf.reference_id == "r1"

        assert wait_until(placed, timeout=90.0), "r2 was never placed through the ACL"
        assert robots["r1"].queries >= 1 and robots["r2"].queries >= 1  # snapshot queries
        assert wait_until(lambda: global_rx.grid is not None, timeout=20.0)

        def all_placed() -> bool:
            with lock:
                last = statuses[-1] if statuses else None
            return last is not None and sorted(r.robot_id for r in last.robots) == ["r1", "r2"]

        assert wait_until(all_placed, timeout=10.0)

        # the viewer's velocity command never reaches r1; the operator's does
        cmd_vel = KEYS.key("robot.cmd_vel", "r1")
        got = robots["r1"].session.declare_subscriber(cmd_vel, zenoh.handlers.FifoChannel(8))
        operator = server.client("operator")
        probe = operator.declare_publisher(cmd_vel, **qos("robot.cmd_vel"))
        assert wait_until(lambda: probe.matching_status.matching)
        viewer.put(
            cmd_vel, VelocityCommand(1.0, 0, 0, 1.0, "viewer").encode(), **qos("robot.cmd_vel")
        )
        replies = list(
            viewer.get(KEYS.key("global.map"), timeout=5.0, priority=zenoh.Priority.BACKGROUND)
        )
        assert any(r.ok is not None for r in replies)  # the viewer reads the global map
        probe.put(VelocityCommand(0.1, 0, 0, 1.0, "operator").encode())
        first = got.recv()
        assert VelocityCommand.decode(first.payload.to_bytes()).source == "operator"
        assert got.try_recv() is None
    finally:
        for r in robots.values():
            r.close()
