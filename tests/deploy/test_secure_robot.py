"""The real robot agent (simulated hardware) logged into the secured router as robot r1
with the shipped robot-lan.json5: a viewer's velocity commands do not move it, an
operator's do, and it still maps and reports under deny-by-default."""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from fleetmap.cli import main as fleetmap_main
from fleetmap.devtools.loopback import wait_until
from fleetmap.user_dictionary import read_users
from protocol.messages import RobotStatus, VelocityCommand
from protocol.session import qos
from robot_agent.config import load_config
from robot_agent.runtime import AgentRuntime
from tests.deploy.fleet import KEYS, ZENOH_DIR, SecureFleet, usrpwd_fleet
from tests.support import CallbackErrors


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[SecureFleet]:
    yield from usrpwd_fleet(tmp_path)


def test_only_an_operator_moves_the_real_agent(
    fleet: SecureFleet, tmp_path: Path, callback_errors: CallbackErrors
) -> None:
    password = read_users(tmp_path / "users.txt")["r1"]
    cfg = tmp_path / "robot.toml"
    cfg.write_text(
        f'[robot]\nid = "r1"\nstate_dir = "{tmp_path / "state"}"\n'
        f'[zenoh]\nconfig_file = "{ZENOH_DIR / "robot-lan.json5"}"\n'
        f'connect = ["{fleet.endpoint}"]\n'
        "[zenoh.overrides]\n"
        f'"transport/auth/usrpwd/user" = "r1"\n"transport/auth/usrpwd/password" = "{password}"\n'
        '[lidar]\ndriver = "sim"\n[motors]\nbackend = "sim"\n'
        '[sim]\nseed = 4\nlidar_link = "direct"\nautopilot = false\n'
    )
    stop = threading.Event()
    rt = AgentRuntime.build(load_config(cfg), stop)
    assert rt.agent is not None and rt.hw is not None and rt.hw.sim is not None
    loop = threading.Thread(target=rt.agent.run, daemon=True)
    loop.start()
    try:
        sim = rt.hw.sim.sim
        viewer = fleet.client("viewer")
        statuses: list[RobotStatus] = []
        viewer.declare_subscriber(
            KEYS.key("robot.status", "r1"),
            callback_errors.guard(
                lambda s: statuses.append(RobotStatus.decode(s.payload.to_bytes()))
            ),
        )
        assert wait_until(lambda: bool(statuses) and statuses[-1].mode == "mapping", timeout=20)

        def spin(session_name: str, seconds_of_commands: int) -> float:
            s = fleet.client(session_name)
            pub = s.declare_publisher(KEYS.key("robot.cmd_vel", "r1"), **qos("robot.cmd_vel"))
            th0 = sim.pose[2]
            for i in range(seconds_of_commands * 10):
                pub.put(VelocityCommand(0.0, 0.0, 1.0, seq=i).encode())
                stop.wait(0.1)
            fleet.flush(s)
            return abs(math.remainder(sim.pose[2] - th0, 2 * math.pi))

        assert spin("viewer", 1) < 0.02  # denied: dropped at the router, the robot never turns
        assert rt.transport is not None
        assert rt.transport.snapshot_counters().get("cmd_vel_received", 0) == 0
        assert spin("operator", 1) > 0.3  # the positive control, same path
        assert rt.transport.snapshot_counters()["cmd_vel_received"] >= 5
    finally:
        stop.set()
        loop.join(10)
        rt.__exit__(None, None, None)


def test_drive_says_when_the_router_dropped_every_command(
    fleet: SecureFleet, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`fleetmap drive` as the viewer (the ACL drops its commands) fails and says so; as the
    operator it reports how many commands the robot counted."""
    users = read_users(tmp_path / "users.txt")
    cfg = tmp_path / "robot.toml"
    cfg.write_text(
        f'[robot]\nid = "r1"\nstate_dir = "{tmp_path / "state"}"\n'
        f'[zenoh]\nconfig_file = "{ZENOH_DIR / "robot-lan.json5"}"\n'
        f'connect = ["{fleet.endpoint}"]\n'
        "[zenoh.overrides]\n"
        f'"transport/auth/usrpwd/user" = "r1"\n"transport/auth/usrpwd/password" = "{users["r1"]}"\n'
        '[lidar]\ndriver = "sim"\n[motors]\nbackend = "sim"\n'
        '[sim]\nlidar_link = "direct"\nautopilot = false\n[publish]\nstatus_hz = 5.0\n'
    )
    # the shipped client configs with the password pasted in, as the README says
    tools = {}
    for who in ("viewer", "operator"):
        text = (ZENOH_DIR / f"{who}-lan.json5").read_text()
        placeholder = f"paste the {who} password from users.txt"
        assert placeholder in text
        tools[who] = tmp_path / f"{who}-lan.json5"
        tools[who].write_text(text.replace(placeholder, users[who]))
    stop = threading.Event()
    rt = AgentRuntime.build(load_config(cfg), stop)
    assert rt.agent is not None and rt.transport is not None
    loop = threading.Thread(target=rt.agent.run, daemon=True)
    loop.start()
    try:

        def drive(who: str) -> int:
            args = ["drive", "r1", "--wz", "0.5", "--duration", "0.5"]
            return fleetmap_main([*args, "--zenoh-config", str(tools[who]), "-e", fleet.endpoint])

        assert drive("viewer") == 1
        out, err = capsys.readouterr()
        assert "no command reached r1: not allowed, or not listening" in err and out == ""
        assert rt.transport.snapshot_counters().get("cmd_vel_received", 0) == 0
        assert drive("operator") == 0  # the positive control, same path
        report = json.loads(capsys.readouterr().out)
        assert report["received"] >= 1 and report["commands"] >= 3
        assert rt.transport.snapshot_counters()["cmd_vel_received"] >= report["received"]
    finally:
        stop.set()
        loop.join(10)
        rt.__exit__(None, None, None)
