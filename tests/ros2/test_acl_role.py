"""The ros2 gateway's identity under the fleet's access control (``fleetmap acl --ros2``):
it reads the fleet and fetches maps like a viewer, and what it tries to publish into the
fleet is dropped (against a positive control: the operator's identical put arrives)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import zenoh

from fleetmap.acl import AclError, FleetIdentities, access_control
from fleetmap.cli import main as fleetmap_main
from fleetmap.devtools.loopback import free_port, wait_until
from fleetmap.user_dictionary import read_users
from protocol.messages import VelocityCommand
from protocol.session import ZenohSettings, close_quietly, open_session
from tests.deploy.fleet import FAST_FAIL, FLUSH_REPLY, KEYS, ZENOH_DIR


def test_ros2_identity_reads_but_cannot_drive(tmp_path: Path) -> None:
    cfg = tmp_path / "router-lan.json5"
    shutil.copy(ZENOH_DIR / cfg.name, cfg)
    users = tmp_path / "users.txt"
    argv = ["acl", "--auth", "usrpwd", "--robots", "r1", "--ros2", "ros2-gw"]
    assert fleetmap_main([*argv, "--config", str(cfg), "--users", str(users)]) == 0
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(
        ZenohSettings(
            config_file=str(cfg),
            listen=(ep,),
            overrides={"transport/auth/usrpwd/dictionary_file": str(users)},
        )
    )
    opened = [router]

    def client(who: str, kind: str) -> zenoh.Session:
        s = open_session(
            ZenohSettings(
                config_file=str(ZENOH_DIR / f"{kind}-lan.json5"),
                connect=(ep,),
                overrides={
                    **FAST_FAIL,
                    "transport/auth/usrpwd/user": who,
                    "transport/auth/usrpwd/password": read_users(users)[who],
                },
            )
        )
        opened.append(s)
        return s

    try:
        router.declare_queryable(
            KEYS.key("global.map"), lambda q: q.reply(KEYS.key("global.map"), FLUSH_REPLY)
        )
        drives: list[bytes] = []
        router.declare_subscriber(
            KEYS.wildcard("robot.cmd_vel"), lambda s: drives.append(s.payload.to_bytes())
        )
        gw = client("ros2-gw", "viewer")
        operator = client("operator", "operator")
        heard: list[str] = []
        gw.declare_subscriber(KEYS.everything(), lambda s: heard.append(str(s.key_expr)))
        status = KEYS.key("global.status")
        assert wait_until(lambda: (router.put(status, b"{}"), bool(heard))[1], step=0.1)
        replies = [
            r.ok.payload.to_bytes() for r in gw.get(KEYS.key("global.map"), timeout=5.0) if r.ok
        ]
        assert replies == [FLUSH_REPLY]

        cmd = VelocityCommand(0.1, 0.0, 0.0).to_json()
        key = KEYS.key("robot.cmd_vel", "r1")
        gw.put(key, b"from the gateway")
        # flush: a BACKGROUND query on the same link is answered after the put was handled
        list(gw.get(KEYS.key("global.map"), timeout=5.0, priority=zenoh.Priority.BACKGROUND))
        operator.put(key, cmd)
        assert wait_until(lambda: drives == [cmd]), drives  # the gateway's put never arrived
    finally:
        for s in reversed(opened):
            close_quietly(s)


def test_ros2_role_is_read_only_and_absent_unless_named() -> None:
    acl = access_control(FleetIdentities(robots=("r1",), ros2=("gw",)), auth="usrpwd")
    policy = next(p for p in acl["policies"] if p["id"] == "ros2-gw")
    assert policy["rules"] == ["read", "query-data", "deliver"]
    assert {"id": "ros2-gw", "usernames": ["gw"]} in acl["subjects"]
    default = access_control(FleetIdentities(robots=("r1",)))
    assert not [p for p in default["policies"] if p["id"].startswith("ros2-")]
    with pytest.raises(AclError, match="listed twice"):
        FleetIdentities(robots=("r1",), viewers=("gw",), ros2=("gw",))
