"""deploy/systemd units: what the daemons rely on is there, and systemd itself accepts them.

``systemd-analyze verify`` refuses a unit whose ExecStart binary does not exist, so the
test installs the unit into a temporary directory with ExecStart pointing at a real
executable (what install-*.sh does with --prefix); a control run with a missing binary
shows that verify really checks. ``systemd-analyze security --offline`` scores the
hardening (lower is safer; deterministic for a given unit file and systemd version).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.deploy.fleet import ROOT

UNITS = ROOT / "deploy" / "systemd"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze not installed")


def settings(unit: Path) -> dict[str, list[str]]:
    """``key -> values`` of a unit file (keys may repeat), section names dropped."""
    out: dict[str, list[str]] = {}
    for line in unit.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";", "[")):
            continue
        key, sep, value = line.partition("=")
        assert sep, f"{unit.name}: not a key=value line: {line!r}"
        out.setdefault(key, []).append(value)
    return out


def installed_copy(unit: Path, tmp: Path, binary: Path | None) -> Path:
    """The unit as install-*.sh writes it, with the binaries of ExecStart/ExecStopPost
    replaced by ``binary`` (a missing path when None)."""
    text = unit.read_text()
    target = binary if binary is not None else tmp / "missing" / "daemon"
    text, n = re.subn(
        r"^(ExecStart|ExecStopPost)=(-?)/opt/fleetmap/venv/bin/\S+",
        rf"\g<1>=\g<2>{target}",
        text,
        flags=re.M,
    )
    assert n >= 1
    out = tmp / unit.name
    out.write_text(text)
    return out


def fake_daemon(tmp: Path) -> Path:
    exe = tmp / "bin" / "daemon"
    exe.parent.mkdir(parents=True, exist_ok=True)
    exe.write_text("#!/bin/sh\nexit 0\n")
    exe.chmod(0o755)
    return exe


@pytest.mark.parametrize(
    ("name", "daemon", "config"),
    [
        ("robot-agent.service", "robot-agent", "/etc/fleetmap/robot.toml"),
        ("merge-server.service", "merge-server", "/etc/fleetmap/server.toml"),
    ],
)
def test_units_have_what_the_daemons_rely_on(name: str, daemon: str, config: str) -> None:
    s = settings(UNITS / name)
    one = {k: v[-1] for k, v in s.items()}
    assert one["Type"] == "notify" and one["NotifyAccess"] == "main"
    assert one["ExecStart"] == f"/opt/fleetmap/venv/bin/{daemon} --config {config}"
    assert re.fullmatch(r"\d+s", one["WatchdogSec"])
    assert one["Restart"] == "on-failure" and one["RestartSec"].endswith("s")
    assert one["RestartPreventExitStatus"] == "2"  # a bad config: no restart loop
    assert one["User"] == "fleetmap" and one["Group"] == "fleetmap"
    assert one["StateDirectory"] == "fleetmap" and one["ConfigurationDirectory"] == "fleetmap"
    assert one["KillMode"] == "mixed" and one["TimeoutStopSec"].endswith("s")
    for key in ("NoNewPrivileges", "ProtectHome", "PrivateTmp", "ProtectKernelTunables"):
        assert one[key] == "yes", key
    assert one["ProtectSystem"] == "strict"
    assert one["CapabilityBoundingSet"] == ""
    assert one["WantedBy"] == "multi-user.target"
    if daemon == "robot-agent":
        assert one["DevicePolicy"] == "closed"
        allowed = set(s["DeviceAllow"])
        assert {"char-ttyUSB rw", "char-gpiochip rw"} <= allowed
        assert "PrivateDevices" not in s  # it would hide the lidar and the GPIO chips
        assert one["ExecStopPost"] == (
            "-/opt/fleetmap/venv/bin/fleetmap motors --config /etc/fleetmap/robot.toml off"
        )
    else:
        assert one["PrivateDevices"] == "yes"


@needs_analyze
@pytest.mark.parametrize(
    "name", ["robot-agent.service", "merge-server.service", "fleetmap-view.service"]
)
def test_systemd_analyze_verify_accepts_the_units(name: str, tmp_path: Path) -> None:
    assert ANALYZE is not None
    unit = installed_copy(UNITS / name, tmp_path, fake_daemon(tmp_path))
    done = subprocess.run(
        [ANALYZE, "verify", "--man=no", str(unit)],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    # verify exits 0 on unknown keys and bad values but warns on stderr: both must be clean
    assert done.returncode == 0 and done.stderr.strip() == "", done.stderr

    control_dir = tmp_path / "control"
    control_dir.mkdir()
    broken = installed_copy(UNITS / name, control_dir, None)
    failed = subprocess.run(
        [ANALYZE, "verify", "--man=no", str(broken)],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    assert failed.returncode != 0 and "not executable" in failed.stderr


@needs_analyze
@pytest.mark.parametrize(
    "name", ["robot-agent.service", "merge-server.service", "fleetmap-view.service"]
)
def test_hardening_scores_ok(name: str, tmp_path: Path) -> None:
    assert ANALYZE is not None
    unit = installed_copy(UNITS / name, tmp_path, fake_daemon(tmp_path))
    done = subprocess.run(
        [ANALYZE, "security", "--offline=yes", "--no-pager", str(unit)],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    if "--offline" in done.stderr and "unrecognized" in done.stderr:
        pytest.skip("this systemd-analyze has no offline security check (systemd < 250)")
    found = re.search(r"Overall exposure level for \S+: (\d+\.\d)", done.stdout)
    assert found, done.stdout + done.stderr
    assert float(found.group(1)) <= 2.0, done.stdout  # "OK"; a bare unit scores 9.6 UNSAFE


def test_the_view_unit_serves_localhost_with_a_token_and_the_operator_identity() -> None:
    one = {k: v[-1] for k, v in settings(UNITS / "fleetmap-view.service").items()}
    assert one["Type"] == "notify" and re.fullmatch(r"\d+s", one["WatchdogSec"])
    args = one["ExecStart"].split()
    assert args[:2] == ["/opt/fleetmap/venv/bin/fleetmap", "view"]
    opts = dict(zip(args[2::2], args[3::2], strict=True))
    assert opts["--listen"] == "127.0.0.1:8080"
    assert opts["--token-file"] == "/etc/fleetmap/view-token"
    assert opts["--zenoh-config"] == "/etc/fleetmap/zenoh/operator-lan.json5"
    assert (ROOT / "deploy" / "zenoh" / "operator-lan.json5").exists()
    assert "merge-server.service" in one["After"]
    assert one["User"] == "fleetmap" and one["PrivateDevices"] == "yes"


def test_udev_rule_names_the_rplidar() -> None:
    rules = ROOT / "deploy" / "udev" / "99-rplidar.rules"
    lines = [ln for ln in rules.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    assert len(lines) == 1
    pairs = re.findall(r'([A-Z_]+(?:\{[A-Za-z_]+\})?)(==|\+=|=)"([^"]*)"', lines[0])
    assert ", ".join(f'{k}{op}"{v}"' for k, op, v in pairs) == lines[0].strip()
    match = {k: v for k, op, v in pairs if op == "=="}
    assign = {k: (op, v) for k, op, v in pairs if op != "=="}
    assert match == {"SUBSYSTEM": "tty", "ATTRS{idVendor}": "10c4", "ATTRS{idProduct}": "ea60"}
    assert assign["SYMLINK"] == ("+=", "rplidar")
    assert assign["GROUP"] == ("=", "dialout") and assign["MODE"] == ("=", "0660")
    text = rules.read_text()
    assert "ATTRS{serial}" in text and "ID_PATH" in text  # how to pin one of several CP210x
