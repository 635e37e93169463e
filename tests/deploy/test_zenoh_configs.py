"""The shipped zenoh json5 configs: zenoh parses each one, and each carries the common
settings, the short robot lease and the locked-down router. The example ACL blocks are exactly
what ``fleetmap acl`` generates for robots r1 and r2 (so they never drift from the generator)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from fleetmap.cli import main as fleetmap_main
from protocol.session import ZenohSettings, build_config
from tests.deploy.fleet import ZENOH_DIR

CONFIGS = sorted(p.name for p in ZENOH_DIR.glob("*.json5"))


def get(conf: zenoh.Config, key: str) -> object:
    return json.loads(conf.get_json(key))


def test_every_variant_is_shipped() -> None:
    assert [
        f"{role}-{net}.json5"
        for role in ("operator", "robot", "router", "viewer")
        for net in ("lan", "tls")
    ] == CONFIGS


@pytest.mark.parametrize("name", CONFIGS)
def test_common_settings(name: str) -> None:
    conf = build_config(ZenohSettings(config_file=str(ZENOH_DIR / name), multicast_scouting=None))
    role, net = name.removesuffix(".json5").split("-")
    assert get(conf, "mode") == ("router" if role == "router" else "client")
    assert get(conf, "scouting/multicast/enabled") is False
    assert get(conf, "transport/shared_memory/enabled") is False
    wait = get(conf, "transport/link/tx/queue/congestion_control/block/wait_before_close")
    assert wait == 30_000_000  # µs; zenoh's 5 s default closes links under big BLOCK maps
    endpoints = get(conf, "listen/endpoints" if role == "router" else "connect/endpoints")
    assert isinstance(endpoints, list) and len(endpoints) == 1
    assert str(endpoints[0]).startswith("tcp/" if net == "lan" else "tls/")
    if role != "router":
        assert get(conf, "listen/endpoints") == []
        assert str(endpoints[0]).endswith("/fleet-server.local:7447")
    if net == "tls":
        tls = get(conf, "transport/link/tls")
        assert isinstance(tls, dict) and tls["enable_mtls"] is True
        assert tls["root_ca_certificate"]
        side = "listen" if role == "router" else "connect"
        assert tls[f"{side}_certificate"] and tls[f"{side}_private_key"]


@pytest.mark.parametrize("net", ["lan", "tls"])
def test_robots_announce_a_short_lease(net: str) -> None:
    conf = zenoh.Config.from_file(str(ZENOH_DIR / f"robot-{net}.json5"))
    assert get(conf, "transport/link/tx/lease") == 3000
    assert get(conf, "transport/link/tx/keep_alive") == 4


@pytest.mark.parametrize(("net", "auth"), [("lan", "usrpwd"), ("tls", "tls")])
def test_the_router_is_locked_down(net: str, auth: str) -> None:
    conf = zenoh.Config.from_file(str(ZENOH_DIR / f"router-{net}.json5"))
    assert get(conf, "adminspace") == {
        "enabled": True,
        "permissions": {"read": True, "write": False},
    }
    assert get(conf, "access_control/enabled") is True
    assert get(conf, "access_control/default_permission") == "deny"
    if auth == "usrpwd":
        assert get(conf, "transport/auth/usrpwd/dictionary_file") == "/etc/fleetmap/zenoh/users.txt"


@pytest.mark.parametrize(("net", "auth"), [("lan", "usrpwd"), ("tls", "tls")])
def test_shipped_acl_blocks_are_what_the_generator_writes(
    net: str, auth: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = ZENOH_DIR / f"router-{net}.json5"
    argv = ["acl", "--auth", auth, "--robots", "r1,r2", "--config", str(path), "--check"]
    assert fleetmap_main(argv) == 0, capsys.readouterr().err
    stale = ["acl", "--auth", auth, "--robots", "r1,r2,r3", "--config", str(path), "--check"]
    assert fleetmap_main(stale) == 1
    assert "out of date" in capsys.readouterr().err


def test_the_client_configs_leave_credentials_to_the_user(tmp_path: Path) -> None:
    for who in ("operator", "viewer"):
        lan = zenoh.Config.from_file(str(ZENOH_DIR / f"{who}-lan.json5"))
        assert get(lan, "transport/auth/usrpwd/user") == who
        tls = zenoh.Config.from_file(str(ZENOH_DIR / f"{who}-tls.json5"))
        assert get(tls, "transport/link/tls/connect_certificate") == f"{who}/cert.pem"
    robot = zenoh.Config.from_file(str(ZENOH_DIR / "robot-lan.json5"))
    assert get(robot, "transport/auth/usrpwd/user") is None  # robot.toml [zenoh.overrides]
