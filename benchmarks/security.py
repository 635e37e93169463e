"""What the fleet's security costs: plain TCP vs usrpwd + ACL vs mTLS (with and without ACL).

    .venv/bin/python benchmarks/security.py [--rtt 400] [--maps 150] [--json out.json]

Every setup is the shipped router / robot / operator json5 (deploy/zenoh/) on loopback with
shared memory off, the router being the merge server's session; the ACL is what
`fleetmap acl` generates, the certificates what make-fleet-certs.sh makes. The baseline,
measured in the same run, is the same router config with authentication and access control
switched off. Per setup:

- open: median time to open a robot's client session (the TCP/TLS + auth handshake);
- rtt: median and 90th percentile round trip operator -> router -> robot -> router ->
  operator (a velocity command out, a pose back);
- maps: throughput of 100 KB map deltas (congestion control BLOCK) from a robot to the
  merge server's own subscriber.
Ratios are setup / baseline. Loopback has no Wi-Fi latency: the ratios show the CPU cost of
TLS and of the ACL checks, which a real link mostly hides.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import ROOT
from fleetmap.cli import main as fleetmap_main
from fleetmap.devtools.loopback import free_port, wait_until
from fleetmap.devtools.progress import progress
from fleetmap.user_dictionary import read_users
from protocol.keys import Keys
from protocol.messages import Pose, VelocityCommand
from protocol.session import ZenohSettings, close_quietly, open_session, qos

ZENOH = ROOT / "deploy" / "zenoh"
KEYS = Keys()


class Setup:
    def __init__(self, name: str, work: Path, certs: Path) -> None:
        self.name = name
        self.tls = name.startswith("mtls")
        acl = name.endswith("+acl")
        net = "tls" if self.tls else "lan"
        cfg = work / name / f"router-{net}.json5"
        cfg.parent.mkdir()
        shutil.copy(ZENOH / cfg.name, cfg)
        users = cfg.parent / "users.txt"
        argv = ["acl", "--auth", "tls" if self.tls else "usrpwd", "--robots", "r1"]
        assert fleetmap_main([*argv, "--config", str(cfg), "--users", str(users)]) == 0
        self.users = read_users(users)
        self.certs = certs
        port = free_port()
        scheme = "tls" if self.tls else "tcp"
        self.endpoint = f"{scheme}/{'localhost' if self.tls else '127.0.0.1'}:{port}"
        over: dict[str, Any] = {"access_control/enabled": acl}
        if self.tls:
            over |= self._tls(certs / "merge-server", "listen")
        elif acl:
            over["transport/auth/usrpwd/dictionary_file"] = str(users)
        else:
            over["transport/auth/usrpwd/dictionary_file"] = None
        self.router = open_session(
            ZenohSettings(
                config_file=str(cfg), listen=(f"{scheme}/127.0.0.1:{port}",), overrides=over
            )
        )
        self.usrpwd = acl and not self.tls

    @staticmethod
    def _tls(bundle: Path, side: str) -> dict[str, Any]:
        return {
            "transport/link/tls/root_ca_certificate": str(bundle / "ca.pem"),
            f"transport/link/tls/{side}_certificate": str(bundle / "cert.pem"),
            f"transport/link/tls/{side}_private_key": str(bundle / "key.pem"),
        }

    def settings(self, who: str) -> ZenohSettings:
        kind = "robot" if who == "r1" else "operator"
        over: dict[str, Any] = {}
        if self.tls:
            over = self._tls(self.certs / who, "connect")
        elif self.usrpwd:
            over = {
                "transport/auth/usrpwd/user": who,
                "transport/auth/usrpwd/password": self.users[who],
            }
        else:
            over = {"transport/auth/usrpwd/user": None, "transport/auth/usrpwd/password": None}
        net = "tls" if self.tls else "lan"
        return ZenohSettings(
            config_file=str(ZENOH / f"{kind}-{net}.json5"),
            connect=(self.endpoint,),
            overrides=over,
        )

    def close(self) -> None:
        close_quietly(self.router)


def measure_open(setup: Setup, repeat: int) -> float:
    times = []
    for _ in range(repeat + 1):
        t0 = time.perf_counter()
        s = open_session(setup.settings("r1"))
        times.append(time.perf_counter() - t0)
        close_quietly(s)
    return statistics.median(times[1:])


def measure_rtt(setup: Setup, n: int) -> tuple[float, float]:
    robot = open_session(setup.settings("r1"))
    operator = open_session(setup.settings("operator"))
    try:
        cmds = robot.declare_subscriber(
            KEYS.key("robot.cmd_vel", "r1"), zenoh.handlers.FifoChannel(16)
        )
        pose_pub = robot.declare_publisher(KEYS.key("robot.pose", "r1"), **qos("robot.pose"))
        poses = operator.declare_subscriber(
            KEYS.key("robot.pose", "r1"), zenoh.handlers.FifoChannel(16)
        )
        cmd_pub = operator.declare_publisher(
            KEYS.key("robot.cmd_vel", "r1"), **qos("robot.cmd_vel")
        )
        if not wait_until(
            lambda: cmd_pub.matching_status.matching and pose_pub.matching_status.matching, 10
        ):
            raise SystemExit(f"{setup.name}: operator and robot never matched")
        stop = threading.Event()

        def echo() -> None:
            pose = Pose("r1", 1.0, 0.5, 0.5, 0.0).to_json()
            while not stop.is_set():
                try:
                    cmds.recv()
                except zenoh.ZError:
                    return
                pose_pub.put(pose)

        worker = threading.Thread(target=echo, daemon=True)
        worker.start()
        cmd = VelocityCommand(0.1, 0.0, 0.0, 1.0, "operator").encode()
        rtts = []
        for i in range(n + 20):
            t0 = time.perf_counter()
            cmd_pub.put(cmd)
            poses.recv()
            if i >= 20:
                rtts.append(time.perf_counter() - t0)
        stop.set()
        cmd_pub.put(cmd)
        worker.join(timeout=5)
        rtts.sort()
        return statistics.median(rtts), rtts[int(0.9 * len(rtts))]
    finally:
        close_quietly(operator)
        close_quietly(robot)


def measure_maps(setup: Setup, n: int, size: int = 100_000) -> float:
    robot = open_session(setup.settings("r1"))
    got = [0]
    done = threading.Event()

    def count(_: zenoh.Sample) -> None:
        got[0] += 1
        if got[0] == n:
            done.set()

    sub = setup.router.declare_subscriber(KEYS.wildcard("robot.map_delta"), count)
    try:
        pub = robot.declare_publisher(KEYS.key("robot.map_delta", "r1"), **qos("robot.map_delta"))
        if not wait_until(lambda: pub.matching_status.matching, 10):
            raise SystemExit(f"{setup.name}: no map subscriber matched")
        payload = bytes(size)
        t0 = time.perf_counter()
        for _ in range(n):
            pub.put(payload)
        if not done.wait(60):
            raise SystemExit(f"{setup.name}: {got[0]}/{n} maps arrived")
        return n * size / (time.perf_counter() - t0) / 1e6
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
        close_quietly(robot)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rtt", type=int, default=400, help="round trips per setup and round")
    ap.add_argument("--maps", type=int, default=150, help="100 KB map deltas per setup and round")
    ap.add_argument("--opens", type=int, default=7, help="session opens per setup and round")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; medians reported")
    ap.add_argument("--json", type=Path, help="also write the numbers here")
    args = ap.parse_args()
    names = ["plain", "usrpwd+acl", "mtls", "mtls+acl"]
    runs: dict[str, list[dict[str, float]]] = {n: [] for n in names}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        subprocess.run(
            [
                "bash",
                str(ROOT / "deploy" / "certs" / "make-fleet-certs.sh"),
                "--out",
                str(work / "certs"),
                "--robots",
                "r1",
                "--host",
                "localhost",
            ],
            check=True,
            capture_output=True,
        )
        with contextlib.redirect_stderr(io.StringIO()):
            setups = [Setup(name, work, work / "certs") for name in names]
        try:
            jobs = [(r, s) for r in range(args.rounds) for s in setups]
            for _, setup in progress(jobs, label="security"):
                rtt, p90 = measure_rtt(setup, args.rtt)
                runs[setup.name].append(
                    {
                        "open_ms": measure_open(setup, args.opens) * 1e3,
                        "rtt_median_ms": rtt * 1e3,
                        "rtt_p90_ms": p90 * 1e3,
                        "maps_mb_s": measure_maps(setup, args.maps),
                    }
                )
        finally:
            for setup in setups:
                setup.close()
    results = {
        name: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for name, rs in runs.items()
    }
    base = results["plain"]
    print(f"medians of {args.rounds} rounds; ratios are setup / plain")
    print(f"{'setup':<12} {'open ms':>9} {'rtt ms':>8} {'p90 ms':>8} {'maps MB/s':>10}   ratios")
    for name, r in results.items():
        open_x = r["open_ms"] / base["open_ms"]
        rtt_x = r["rtt_median_ms"] / base["rtt_median_ms"]
        maps_x = r["maps_mb_s"] / base["maps_mb_s"]
        print(
            f"{name:<12} {r['open_ms']:9.2f} {r['rtt_median_ms']:8.3f} {r['rtt_p90_ms']:8.3f} "
            f"{r['maps_mb_s']:10.1f}   open x{open_x:.2f}  rtt x{rtt_x:.2f}  maps x{maps_x:.2f}"
        )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
