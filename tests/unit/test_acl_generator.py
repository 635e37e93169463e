"""``fleetmap acl``'s pieces without a network: identities, the table, the json5 block, the
usrpwd dictionary and the command's errors. (What the rules do on real sessions is proven in
tests/deploy/test_acl.py and test_tls.py.)"""

from __future__ import annotations

import json
import stat
from pathlib import Path

import pytest
import zenoh

from fleetmap.acl import MESSAGES, AclError, FleetIdentities, access_control
from fleetmap.acl_file import BEGIN, END, AclFileError, render_block, render_document, replace_block
from fleetmap.cli import main as fleetmap_main
from fleetmap.user_dictionary import UserDictionaryError, ensure_users, read_users

ROUTER = """{
  mode: "router",
  // before
  // >>> fleetmap acl
  access_control: { enabled: false },
  // <<< fleetmap acl
  // after
}
"""


def table(**kw: object) -> dict[str, object]:
    return access_control(FleetIdentities(robots=("r1", "r2")), **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("ids", "message"),
    [
        ({"robots": ("R1",)}, "invalid robot id 'R1'"),
        ({"robots": ("r/1",)}, "invalid robot id"),
        ({"robots": ("r1",), "viewers": ("r1",)}, "listed twice (as viewer and as robot)"),
        ({"robots": ("r1",), "operators": ("bob:admin",)}, "invalid operator identity"),
        ({"robots": ("r1",), "servers": ("",)}, "invalid server identity"),
    ],
)
def test_identities_are_validated(ids: dict[str, tuple[str, ...]], message: str) -> None:
    with pytest.raises(AclError, match=message.replace("(", r"\(").replace(")", r"\)")):
        FleetIdentities(**ids)


def test_the_table_has_one_subject_and_policy_per_identity() -> None:
    acl = table(auth="usrpwd")
    assert acl["default_permission"] == "deny"
    subjects = {s["id"]: s for s in acl["subjects"]}  # type: ignore[attr-defined]
    assert set(subjects) == {
        "server-merge-server",
        "operator-operator",
        "viewer-viewer",
        "robot-r1",
        "robot-r2",
    }
    assert subjects["robot-r1"] == {"id": "robot-r1", "usernames": ["r1"]}
    rules = {r["id"]: r for r in acl["rules"]}  # type: ignore[attr-defined]
    assert rules["robot-r1-own"]["key_exprs"] == ["fleet/robot/r1/**"]
    assert rules["robots-never-drive"]["permission"] == "deny"
    assert set(rules["deliver"]["messages"]) == set(MESSAGES)
    for p in acl["policies"]:  # type: ignore[attr-defined]
        assert all(r in rules for r in p["rules"]), p
    viewer = next(p for p in acl["policies"] if p["id"] == "viewer-viewer")  # type: ignore[attr-defined]
    allowed_in = {
        m for r in viewer["rules"] if "ingress" in rules[r]["flows"] for m in rules[r]["messages"]
    }
    assert allowed_in.isdisjoint(
        {"put", "delete", "reply", "declare_queryable", "liveliness_token"}
    )


def test_tls_subjects_are_certificate_common_names_and_prefixes_are_followed() -> None:
    acl = table(auth="tls", prefix="lab/fleet-a")
    r1 = next(s for s in acl["subjects"] if s["id"] == "robot-r1")  # type: ignore[attr-defined]
    assert r1 == {"id": "robot-r1", "cert_common_names": ["r1"], "link_protocols": ["tls"]}
    keys = {k for r in acl["rules"] for k in r["key_exprs"]}  # type: ignore[attr-defined]
    assert "lab/fleet-a/robot/*/cmd_vel" in keys and not any(k.startswith("fleet/") for k in keys)
    with pytest.raises(AclError, match="unknown auth"):
        table(auth="kerberos")


def test_the_rendered_document_is_the_table_for_zenoh() -> None:
    acl = table()
    text = render_document(acl, command="fleetmap acl --robots r1,r2", comments={"deliver": "x"})
    assert all(len(line) <= 100 for line in text.splitlines())
    parsed = json.loads(zenoh.Config.from_json5(text).get_json("access_control"))
    assert parsed["default_permission"] == "deny"
    assert [r["id"] for r in parsed["rules"]] == [r["id"] for r in acl["rules"]]  # type: ignore[attr-defined]
    assert [p["rules"] for p in parsed["policies"]] == [p["rules"] for p in acl["policies"]]  # type: ignore[attr-defined]


def test_replace_block_keeps_everything_around_it() -> None:
    block = render_block(table(), command="fleetmap acl --robots r1,r2")
    out = replace_block(ROUTER, block, path="router.json5")
    assert out.startswith('{\n  mode: "router",\n  // before\n')
    assert out.endswith("  // <<< fleetmap acl\n  // after\n}\n")
    assert "enabled: false" not in out
    assert replace_block(out, block, path="router.json5") == out  # idempotent
    conf = zenoh.Config.from_json5(out)
    assert json.loads(conf.get_json("access_control/enabled")) is True


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{ mode: "router" }', "no line starting with '// >>> fleetmap acl'"),
        (f"{{\n{BEGIN}\n}}\n", "no line starting with '// <<< fleetmap acl'"),
        (f"{{\n{END}\n{BEGIN}\n}}\n", "router.json5:2: end marker comes before"),
        (f"{{\n{BEGIN}\n{BEGIN}\n{END}\n}}\n", "marker repeated on lines 2, 3"),
        (f"{{\n  bogus: 1,\n  {BEGIN}\n  {END}\n}}\n", "zenoh rejects the config"),
    ],
)
def test_replace_block_names_what_is_wrong(text: str, message: str) -> None:
    with pytest.raises(AclFileError, match=message):
        replace_block(text, render_block(table(), command="c"), path="router.json5")


def test_users_get_random_passwords_once(tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    assert ensure_users(users, ["r1", "viewer"]) == ["r1", "viewer"]
    assert stat.S_IMODE(users.stat().st_mode) == 0o600
    first = read_users(users)
    assert set(first) == {"r1", "viewer"} and first["r1"] != first["viewer"]
    assert len(first["r1"]) >= 32
    users.chmod(0o640)
    before = users.read_bytes()
    assert ensure_users(users, ["viewer", "r1"]) == []
    assert users.read_bytes() == before
    assert ensure_users(users, ["r1", "r2"]) == ["r2"]
    assert users.read_bytes().startswith(before)
    assert read_users(users)["r1"] == first["r1"]
    assert stat.S_IMODE(users.stat().st_mode) == 0o640  # an installed file keeps its mode


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("r1:pw\nbroken\n", r"users.txt:2: expected 'user:password'"),
        ("r1:pw\n\nr1:other\n", r"users.txt:3: user 'r1' is listed twice"),
        ("r1 :pw\n", r"users.txt:1: spaces around 'r1'"),
        (":pw\n", r"users.txt:1: expected"),
    ],
)
def test_bad_dictionaries_name_the_line(tmp_path: Path, text: str, message: str) -> None:
    users = tmp_path / "users.txt"
    users.write_text(text)
    with pytest.raises(UserDictionaryError, match=message):
        ensure_users(users, ["r9"])
    assert users.read_text() == text  # nothing lost


def test_the_command_writes_and_checks_a_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "router.json5"
    cfg.write_text(ROUTER)
    cfg.chmod(0o640)
    users = tmp_path / "users.txt"
    argv = ["acl", "--auth", "usrpwd", "--robots", "r1", "--robots", "r2", "--config", str(cfg)]
    assert fleetmap_main([*argv, "--check"]) == 1
    assert fleetmap_main([*argv, "--users", str(users)]) == 0
    assert stat.S_IMODE(cfg.stat().st_mode) == 0o640
    assert "fleetmap acl --auth usrpwd --robots r1,r2" in cfg.read_text()
    assert fleetmap_main([*argv, "--check"]) == 0
    assert set(read_users(users)) == {"merge-server", "operator", "viewer", "r1", "r2"}
    err = capsys.readouterr().err
    assert "added r2 with a random password" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--robots", "R2D2"], "invalid robot id 'R2D2'"),
        (["--robots", ","], "--robots names no robot"),
        (["--robots", "r1", "--check"], "--check needs --config"),
        (["--robots", "r1", "--viewers", "r1"], "listed twice"),
        (["--robots", "r1", "--prefix", "a//b"], "invalid key prefix"),
        (["--robots", "r1", "--config", "/nonexistent/router.json5"], "cannot read"),
    ],
)
def test_the_command_names_bad_input(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert fleetmap_main(["acl", *argv]) == 2
    assert message in capsys.readouterr().err


def test_the_command_prints_a_document_by_default(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        fleetmap_main(["acl", "--robots", "r1", "--operators", "", "--viewers", "alice,bob"]) == 0
    )
    text = capsys.readouterr().out
    parsed = json.loads(zenoh.Config.from_json5(text).get_json("access_control"))
    assert [s["id"] for s in parsed["subjects"]] == [
        "server-merge-server",
        "viewer-alice",
        "viewer-bob",
        "robot-r1",
    ]
    assert "--operators '' --viewers alice,bob" in text  # how to regenerate it
