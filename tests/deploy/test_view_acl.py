"""``fleetmap view`` under the fleet's access control (usrpwd identities, the shipped client
configs, the ACL that ``fleetmap acl`` writes): a view started with the viewer identity
cannot drive or stop a robot whatever a browser sends, even one holding the right token;
the same browser messages through a view with the operator identity arrive.

As in test_acl.py, "not delivered" is shown against a positive control: the viewer view's
session is flushed after its attempts, then the operator view's command travels the same
path to the robot; had the denied one passed, it would have arrived first.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from websockets.sync.client import connect

from fleetmap.devtools.loopback import wait_until
from fleetmap.view.command import RunningView, start_view
from protocol.messages import VelocityCommand
from protocol.session import finish_query
from tests.deploy.fleet import KEYS, SecureFleet, usrpwd_fleet

TOKEN = "view-acl-test-token-0123"


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[SecureFleet]:
    yield from usrpwd_fleet(tmp_path)


def browser_sends(view: RunningView, *messages: dict[str, object]) -> None:
    """An operator's browser (it has the token) sending ``messages``, then closing."""
    with connect(f"ws://127.0.0.1:{view.port}/ws") as ws:
        ws.send(json.dumps({"t": "hello", "token": TOKEN}))
        hello = json.loads(ws.recv(timeout=10))
        assert hello["t"] == "hello" and hello["role"] == "operator"
        for m in messages:
            ws.send(json.dumps(m))
        ws.send(json.dumps({"t": "ping", "at": 1}))  # answered after the messages before it
        while json.loads(ws.recv(timeout=10))["t"] != "pong":
            pass


def test_a_viewer_identity_view_cannot_steer_an_operator_one_can(fleet: SecureFleet) -> None:
    robot = fleet.client("r1")
    got: list[VelocityCommand] = []
    commands: list[str] = []
    lock = threading.Lock()

    def on_cmd_vel(s: zenoh.Sample) -> None:
        with lock:
            got.append(VelocityCommand.decode(s.payload.to_bytes()))

    def on_cmd(q: zenoh.Query) -> None:
        with lock:
            commands.append(str(q.key_expr))
        q.reply(str(q.key_expr), json.dumps({"ok": True}))
        finish_query(q)

    robot.declare_subscriber(KEYS.key("robot.cmd_vel", "r1"), on_cmd_vel)
    robot.declare_queryable(KEYS.pattern("robot.cmd", "r1"), on_cmd)
    viewer_session = fleet.client("viewer")
    as_viewer = start_view(viewer_session, KEYS, "127.0.0.1", 0, token=TOKEN)
    try:
        browser_sends(
            as_viewer,
            {"t": "drive", "robot": "r1", "vx": 0.27},
            {"t": "drive", "robot": "r1", "vx": 0.27},
            {"t": "cmd", "robot": "r1", "verb": "estop", "id": 1},
        )
        assert as_viewer.server.counters["cmd_estop"] == 1  # sent; the router refused it
        fleet.flush(viewer_session)
    finally:
        as_viewer.close()
    as_operator = start_view(fleet.client("operator"), KEYS, "127.0.0.1", 0, token=TOKEN)
    try:
        browser_sends(as_operator, {"t": "drive", "robot": "r1", "vx": 0.11})
        assert wait_until(lambda: any(c.vx == 0.11 for c in got), 5.0)
        with lock:
            assert got[0].vx == 0.11 and not any(c.vx == 0.27 for c in got)
            assert commands == []
        browser_sends(as_operator, {"t": "cmd", "robot": "r1", "verb": "estop", "id": 2})
        assert wait_until(lambda: commands == [KEYS.key("robot.cmd", "r1", "estop")], 5.0)
    finally:
        as_operator.close()
