"""The README's Deployment steps 2-6 run as written, on one host that is both the laptop and
robot r1 (simulated hardware).

As root, in private namespaces (``unshare``: mounts, network, processes): the live installs
change only copies of /etc and /opt, the router takes zenoh's port 7447 on a loopback of its
own, and ``fleet-server.local`` (the name of the shipped client configs) resolves through an
/etc/hosts line, as avahi would resolve it on a LAN. The commands are read from README.md:
step 3's certificate command and install lines, step 4's ``fleetmap acl``, step 6's commands
(all but the zenoh-cli ones) run verbatim. What differs from a deployment, and why: the
installs get ``--python``/``--lock`` (a small lock: no numpy download; the daemons find the
test environment's packages through PYTHONPATH), the daemons run as processes of the service
user rather than as units (no systemd here), and robot.toml chooses the simulator.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sysconfig
from pathlib import Path

import pytest

from tests.deploy.fleet import ROOT
from tests.deploy.test_install import SYSTEM_PYTHON, can_unshare, small_lock

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl"),
    pytest.mark.skipif(SYSTEM_PYTHON is None, reason="needs a system Python >= 3.11 with venv"),
    pytest.mark.skipif(not can_unshare(), reason="needs root and unshare"),
]


AS_SERVICE = "setpriv --reuid fleetmap --regid fleetmap --init-groups --"


def deployment_steps() -> dict[int, str]:
    section = ROOT.joinpath("README.md").read_text().split("\n## Deployment\n", 1)[1]
    section = section.split("\n## ", 1)[0]
    steps = {}
    for part in re.split(r"\n(?=\d\. \*\*)", section):
        m = re.match(r"(\d)\. \*\*", part)
        if m:
            steps[int(m[1])] = part
    return steps


def code_lines(step: str) -> list[str]:
    """The commands of a step's code blocks (indented 7), continuation lines joined."""
    out, cur = [], ""
    for line in step.splitlines():
        if not line.startswith("       ") or not line.strip():
            continue
        text = line.strip()
        if text.endswith("\\"):
            cur += text[:-1].rstrip() + " "
            continue
        out.append(cur + text)
        cur = ""
    return out


def unsudo(command: str) -> str:
    assert command.startswith("sudo "), command
    return command[len("sudo ") :]


def test_the_readme_deployment_commands_work_as_written(tmp_path: Path) -> None:
    steps = deployment_steps()
    certs_cmd = [c for c in code_lines(steps[3]) if "make-fleet-certs.sh" in c]
    assert len(certs_cmd) == 1, code_lines(steps[3])
    installs = re.findall(r"`(sudo deploy/install-(?:server|robot)\.sh --certs [^`]+)`", steps[3])
    assert sorted(installs) == [
        "sudo deploy/install-robot.sh --certs ~/fleet-certs/r1",
        "sudo deploy/install-server.sh --certs ~/fleet-certs/merge-server",
    ]
    (acl,) = [c for c in code_lines(steps[4]) if "fleetmap acl" in c]
    look = [c for c in code_lines(steps[6]) if not c.startswith("zenoh ")]
    assert any(c.startswith("fleetmap drive r1") for c in look), look

    src = tmp_path / "src"
    for name in ("protocol", "robot_agent", "merge_server", "fleetmap", "deploy", "requirements"):
        shutil.copytree(
            ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info")
        )
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    (tmp_path / "opt").mkdir(mode=0o755)
    (tmp_path / "home").mkdir()
    subprocess.run(["cp", "-a", "/etc", str(tmp_path / "etc")], check=True)
    assert SYSTEM_PYTHON is not None
    test_flags = shlex.join(
        ["--python", SYSTEM_PYTHON, "--lock", str(small_lock(src)), "--pip-arg=--quiet"]
    )
    t = shlex.quote(str(tmp_path))

    def retried(command: str) -> str:  # the router needs a moment for the first global map
        return f"n=0; until {command}; do n=$((n+1)); [ $n -lt 90 ] || exit 1; sleep 1; done"

    script = [
        "set -eux",
        "mount --make-rprivate /",
        f"mount --bind {t}/etc /etc",
        f"mount --bind {t}/opt /opt",
        "mount -t tmpfs tmpfs /run",
        "mount -t tmpfs tmpfs /var/lib",
        "ip link set lo up",
        "echo '127.0.0.1 fleet-server.local fleet-server' >> /etc/hosts",
        f"cd {shlex.quote(str(src))}",
        "# step 3",
        certs_cmd[0],
        *(
            f"{unsudo(c)} {test_flags}" + (" --extras ''" if "robot" in c else "")
            for c in sorted(installs, reverse=True)  # the server first
        ),
        "# step 4",
        unsudo(acl),
        "# step 5: an unedited robot.toml is refused; then the edits the step names",
        f"if /opt/fleetmap/venv/bin/robot-agent --config /etc/fleetmap/robot.toml"
        f" 2> {t}/unedited.err; then exit 1; fi",
        "cat > /etc/fleetmap/robot.toml <<'TOML'",
        '[robot]\nid = "r1"\n[zenoh]\nconfig_file = "/etc/fleetmap/zenoh/robot-tls.json5"',
        '[lidar]\ndriver = "sim"\n[motors]\nbackend = "sim"\n[sim]\nlidar_link = "direct"',
        "TOML",
        "cat > /etc/fleetmap/server.toml <<'TOML'",
        '[zenoh]\nconfig_file = "/etc/fleetmap/zenoh/router-tls.json5"',
        "TOML",
        "install -d -o fleetmap -g fleetmap -m 0750 /var/lib/fleetmap",
        "cd /var/lib/fleetmap",
        # setpriv execs the daemon itself as the service user (as systemd does), so that
        # SIGTERM reaches it and its exit status is the daemon's
        f"{AS_SERVICE} /opt/fleetmap/venv/bin/merge-server --config"
        f" /etc/fleetmap/server.toml > {t}/server.log 2>&1 & SERVER=$!",
        f"{AS_SERVICE} /opt/fleetmap/venv/bin/robot-agent --config"
        f" /etc/fleetmap/robot.toml > {t}/robot.log 2>&1 & ROBOT=$!",
        retried(f"grep -q 'robot r1 is up' {t}/server.log"),
        f"cd {shlex.quote(str(src))}",
        "# step 6",
        *(retried(c) if c.startswith("fleetmap get-map") else c for c in look),
        "# the viewer may not drive: drive says so",
        f"if fleetmap drive r1 --vx 0.2 --duration 1 --zenoh-config viewer-tls.json5"
        f" 2> {t}/viewer-drive.err; then exit 1; fi",
        "kill -TERM $ROBOT $SERVER",
        "wait $ROBOT",
        "wait $SERVER",
    ]
    env = dict(
        os.environ,
        HOME=str(tmp_path / "home"),
        PYTHONPATH=sysconfig.get_paths()["purelib"],
    )
    done = subprocess.run(
        [
            "unshare",
            "--mount",
            "--net",
            "--pid",
            "--fork",
            "--kill-child",
            "--mount-proc",
            "bash",
            "-c",
            "\n".join(script),
        ],
        capture_output=True,
        text=True,
        check=False,
        timeout=900,
        env=env,
    )
    (tmp_path / "script.out").write_text(done.stdout + "\n--- stderr\n" + done.stderr)
    logs = {
        name: (tmp_path / name).read_text() if (tmp_path / name).exists() else ""
        for name in ("server.log", "robot.log", "unedited.err", "viewer-drive.err")
    }
    assert done.returncode == 0, (done.stdout[-6000:], done.stderr[-6000:], logs)
    assert "[lidar] driver and [motors] backend not set" in logs["unedited.err"]
    assert '"received"' in done.stdout  # the operator's drive reached r1
    assert "no command reached r1: not allowed, or not listening" in logs["viewer-drive.err"]
    assert (tmp_path / "home" / "fleet-certs" / "fleet.yaml").exists()
    assert "state saved" in logs["server.log"] and "state saved" in logs["robot.log"]
    # the bundles did not overwrite each other, and the configs point at them
    etc = tmp_path / "etc" / "fleetmap"
    for kind, bundle in (("robot", "r1"), ("server", "merge-server")):
        installed = (etc / "tls" / kind / "cert.pem").read_bytes()
        assert installed == (tmp_path / "home" / "fleet-certs" / bundle / "cert.pem").read_bytes()
