"""deploy/certs/make-fleet-certs.sh and the mutual-TLS variant of the zenoh configs.

The certificates come from the real script (openssl); the router runs the shipped
router-tls.json5 with its ACL block from ``fleetmap acl --auth tls``; robots and tools use
robot-tls.json5 / operator-tls.json5 / viewer-tls.json5 with the bundle paths a deployment
would have.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from fleetmap.devtools.loopback import wait_until
from protocol.messages import Pose, VelocityCommand
from protocol.session import SessionError, qos
from robot_agent.transport import AgentTransport
from tests.deploy.fleet import KEYS, ROOT, SecureFleet, open_fleet, tls_paths

SCRIPT = ROOT / "deploy" / "certs" / "make-fleet-certs.sh"
pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


def make_certs(out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", str(SCRIPT), "--out", str(out), *args],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )


def x509(path: Path, *args: str) -> str:
    return subprocess.run(
        ["openssl", "x509", "-in", str(path), "-noout", *args],
        capture_output=True,
        text=True,
        check=True,
    ).stdout


def digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fleet-certs")
    done = make_certs(out, "--robots", "r1,r2", "--host", "localhost")
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture
def fleet(tmp_path: Path, certs: Path) -> Iterator[SecureFleet]:
    f = open_fleet(
        tmp_path,
        "tls",
        tls_paths(certs / "merge-server", "listen"),
        lambda who: tls_paths(certs / who, "connect"),
        scheme="tls",
        host="localhost",
    )
    try:
        yield f
    finally:
        f.close()


def test_the_script_makes_a_ca_and_one_bundle_per_node(certs: Path) -> None:
    for name in ("merge-server", "r1", "r2", "operator", "viewer"):
        bundle = certs / name
        assert {p.name for p in bundle.iterdir()} >= {"ca.pem", "cert.pem", "key.pem"}
        assert f"CN = {name}" in x509(bundle / "cert.pem", "-subject")
        assert (bundle / "key.pem").stat().st_mode & 0o077 == 0, "private key readable by others"
        verify = subprocess.run(
            [
                "openssl",
                "verify",
                "-CAfile",
                str(certs / "ca" / "ca.pem"),
                str(bundle / "cert.pem"),
            ],
            capture_output=True,
            text=True,
            check=False,
        )
        assert verify.returncode == 0, verify.stdout + verify.stderr
    server = x509(certs / "merge-server" / "cert.pem", "-ext", "subjectAltName,extendedKeyUsage")
    assert "DNS:localhost" in server and "IP Address:127.0.0.1" in server
    assert "TLS Web Server Authentication" in server
    robot = x509(certs / "r1" / "cert.pem", "-ext", "extendedKeyUsage,basicConstraints")
    assert "TLS Web Client Authentication" in robot and "CA:FALSE" in robot
    assert "PRIVATE KEY" in (certs / "r1" / "key.pem").read_text()  # PKCS#8, what rustls reads


def test_the_script_is_idempotent_and_grows_with_the_fleet(tmp_path: Path) -> None:
    out = tmp_path / "certs"
    assert make_certs(out, "--robots", "r1").returncode == 0
    before = digests(out)
    again = make_certs(out, "--robots", "r1")
    assert again.returncode == 0 and "issued" not in again.stdout
    assert digests(out) == before

    grown = make_certs(out, "--robots", "r1,r2", "--renew", "viewer")
    assert grown.returncode == 0, grown.stderr
    after = digests(out)
    changed = {k for k in after if before.get(k) != after[k]}
    assert changed == {
        "r2/ca.pem",
        "r2/cert.pem",
        "r2/cert.spec",
        "r2/key.pem",
        "viewer/cert.pem",
    }, changed

    moved = make_certs(out, "--robots", "r1,r2", "--host", "laptop.local")
    assert "issued   server merge-server (subject or SANs changed)" in moved.stdout
    assert "DNS:laptop.local" in x509(out / "merge-server" / "cert.pem", "-ext", "subjectAltName")
    assert digests(out)["merge-server/key.pem"] == before["merge-server/key.pem"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--robots", "R1"], "invalid robot name 'R1'"),
        (["--robots", "r1", "--viewers", "r1"], "'r1' is listed twice"),
        (["--key", "dsa"], "--key must be ec or rsa"),
        (["--days", "soon"], "--days must be a positive integer"),
    ],
)
def test_the_script_names_bad_arguments(tmp_path: Path, args: list[str], message: str) -> None:
    done = make_certs(tmp_path / "certs", *args)
    assert done.returncode == 2 and message in done.stderr


def test_the_script_never_replaces_half_a_ca(tmp_path: Path) -> None:
    out = tmp_path / "certs"
    assert make_certs(out).returncode == 0
    (out / "ca" / "ca.key").unlink()
    done = make_certs(out)
    assert done.returncode == 2 and "refusing to replace a CA" in done.stderr
    assert (out / "ca" / "ca.pem").exists()


def test_a_trusted_robot_connects_and_its_cn_is_its_identity(fleet: SecureFleet) -> None:
    r1 = fleet.client("r1")
    assert wait_until(
        lambda: any(link.auth_identifier == "r1" for link in fleet.router.info.links())
    )
    assert r1.info.routers_zid() == [fleet.router.zid()]
    fleet.flush(r1)


def test_no_cert_a_rogue_cert_or_plain_tcp_cannot_connect(
    fleet: SecureFleet, certs: Path, tmp_path: Path
) -> None:
    rogue = tmp_path / "rogue"  # another CA minting the same names
    assert make_certs(rogue, "--robots", "r1", "--host", "localhost").returncode == 0
    selfsigned = tmp_path / "selfsigned"
    selfsigned.mkdir()
    subprocess.run(
        [
            "openssl",
            "req",
            "-x509",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:P-256",
            "-nodes",
            "-subj",
            "/CN=r1",
            "-days",
            "30",
            "-keyout",
            str(selfsigned / "key.pem"),
            "-out",
            str(selfsigned / "cert.pem"),
        ],
        capture_output=True,
        check=True,
    )
    attempts = {
        "self-signed certificate with CN=r1": {
            "transport/link/tls/connect_certificate": str(selfsigned / "cert.pem"),
            "transport/link/tls/connect_private_key": str(selfsigned / "key.pem"),
        },
        "no client certificate": {
            "transport/link/tls/enable_mtls": False,
            "transport/link/tls/connect_certificate": None,
            "transport/link/tls/connect_private_key": None,
        },
        "certificate from a rogue CA": {
            **tls_paths(rogue / "r1", "connect"),
            "transport/link/tls/root_ca_certificate": str(certs / "ca" / "ca.pem"),
        },
    }
    # control: the same clients get into a router that does not demand client certificates,
    # so what keeps them out of the fleet is the router's mTLS check, not their own config
    lax_dir = tmp_path / "lax"
    lax_dir.mkdir()
    lax = open_fleet(
        lax_dir,
        "tls",
        {**tls_paths(certs / "merge-server", "listen"), "transport/link/tls/enable_mtls": False},
        fleet.client_overrides,
        scheme="tls",
        host="localhost",
    )
    try:
        for what, overrides in attempts.items():
            assert lax.client("r1", **overrides).info.routers_zid() == [lax.router.zid()]
            with pytest.raises(SessionError):
                fleet.client("r1", **overrides)
                pytest.fail(f"{what}: connected")
    finally:
        lax.close()
    plain = fleet.host_endpoint.replace("tls/", "tcp/")
    with pytest.raises(SessionError):
        fleet.client("r1", **{"connect/endpoints": [plain]})
    fleet.flush(fleet.client("r1"))  # while the real r1 still gets in


def test_the_acl_sees_certificate_common_names(fleet: SecureFleet) -> None:
    r1 = AgentTransport(fleet.client("r1"), KEYS, "r1")
    r2 = fleet.client("r2")
    viewer = fleet.client("viewer")
    operator = fleet.client("operator")
    poses = fleet.router.declare_subscriber(
        KEYS.wildcard("robot.pose"), zenoh.handlers.FifoChannel(16)
    )
    r2.put(KEYS.key("robot.pose", "r1"), Pose("r1", 1.0, 9.0, 9.0, 0.0).to_json())
    fleet.flush(r2)
    r1.publish_pose(Pose("r1", 1.0, 1.0, 1.0, 0.0))
    first = poses.recv()
    assert Pose.decode(first.payload.to_bytes()).x == 1.0  # r1's own, not r2's spoof

    probe = operator.declare_publisher(KEYS.key("robot.cmd_vel", "r1"), **qos("robot.cmd_vel"))
    assert wait_until(lambda: probe.matching_status.matching)
    viewer.put(
        KEYS.key("robot.cmd_vel", "r1"),
        VelocityCommand(1.0, 0.0, 0.0, 1.0, "viewer").encode(),
        **qos("robot.cmd_vel"),
    )
    fleet.flush(viewer)
    probe.put(VelocityCommand(0.1, 0.0, 0.0, 1.0, "operator").encode())
    cmds: list[VelocityCommand] = []
    assert wait_until(lambda: (c := r1.latest_command()) is not None and cmds.append(c) is None)
    assert [c.source for c in cmds] == ["operator"]
    assert r1.snapshot_counters()["cmd_vel_received"] == 1


def test_rsa_keys_work_too(tmp_path: Path) -> None:
    certs = tmp_path / "rsa"
    done = make_certs(
        certs,
        "--key",
        "rsa",
        "--robots",
        "r1",
        "--host",
        "localhost",
        "--operators",
        "",
        "--viewers",
        "",
    )
    assert done.returncode == 0, done.stderr
    assert (
        "Private-Key: (2048 bit"
        in subprocess.run(
            ["openssl", "pkey", "-in", str(certs / "r1" / "key.pem"), "-noout", "-text"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )
    f = open_fleet(
        tmp_path,
        "tls",
        tls_paths(certs / "merge-server", "listen"),
        lambda who: tls_paths(certs / who, "connect"),
        scheme="tls",
        host="localhost",
    )
    try:
        f.flush(f.client("r1"))
        assert any(link.auth_identifier == "r1" for link in f.router.info.links())
    finally:
        f.close()
