"""The fleet under load: a rogue zenoh client floods r1's cmd_vel at 1 kHz, puts one 50 MB
payload on r1's map key, and asks for r1's and the global map 100 times a second. Measured
against a run with a harmless process burning the same CPU (so the figure is the defence,
not the two cores) and a quiet run: r1's scan-to-publish rate (poses received per second,
one per scan), its scan rate, whether its watchdog stops the wheels once the flood ends, and
whether the server keeps merging; the daemons' counters show what was dropped.

    .venv/bin/python -m benchmarks.chaos_load --out /tmp/chaos-load --phase-s 40
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from fleetmap.devtools.faults import Daemon
from fleetmap.devtools.loopback import free_port
from fleetmap.devtools.procstat import proc_usage
from protocol.errors import DecodeError
from protocol.keys import Keys
from protocol.messages import RobotStatus, ServerStatus, VelocityCommand
from protocol.session import ZenohSettings, close_quietly, open_session

KEYS = Keys()


def _session(endpoint: str) -> zenoh.Session:
    return open_session(
        ZenohSettings(
            mode="client", connect=(endpoint,), multicast_scouting=False, shared_memory=False
        )
    )


def rogue(endpoint: str, seconds: float) -> int:
    """The attacker: cmd_vel at 1 kHz, one 50 MB put on a map key, 100 map queries/s."""
    s = _session(endpoint)
    stop = time.monotonic() + seconds
    pub = s.declare_publisher(KEYS.key("robot.cmd_vel", "r1"))

    def queries() -> None:
        keys = [KEYS.key("robot.map", "r1"), KEYS.key("global.map")]
        i = 0
        while time.monotonic() < stop:
            s.get(keys[i % 2], lambda _r: None, timeout=1.0)
            i += 1
            time.sleep(0.01)

    threading.Thread(target=queries, daemon=True).start()
    # BLOCK: with the default DROP, zenoh's own send queue drops a 50 MB put
    big = os.urandom(50 * 1024 * 1024)
    s.put(KEYS.key("robot.map_delta", "r1"), big, congestion_control=zenoh.CongestionControl.BLOCK)
    seq = 0
    while time.monotonic() < stop:
        pub.put(VelocityCommand(0.3, 0.0, 0.5, time.time(), "rogue", seq).encode())
        seq += 1
        time.sleep(0.001)
    close_quietly(s)
    print(json.dumps({"cmd_vel_sent": seq, "map_put_bytes": len(big)}))
    return 0


def burn(share: float, seconds: float) -> int:
    """The harmless twin: burns ``share`` of one core (duty cycle in 10 ms slices)."""
    stop = time.monotonic() + seconds
    while (now := time.monotonic()) < stop:
        busy_until = now + 0.01 * share
        while time.monotonic() < busy_until:
            pass
        time.sleep(0.01 * (1 - share))
    return 0


class Watch:
    def __init__(self, s: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.poses: list[float] = []
        self.robot: list[RobotStatus] = []
        self.server: list[ServerStatus] = []
        s.declare_subscriber(KEYS.key("robot.pose", "r1"), self._pose)
        s.declare_subscriber(KEYS.key("robot.status", "r1"), self._rs)
        s.declare_subscriber(KEYS.key("global.status"), self._ss)

    def _pose(self, _s: zenoh.Sample) -> None:
        with self.lock:
            self.poses.append(time.monotonic())

    def _rs(self, s: zenoh.Sample) -> None:
        try:
            st = RobotStatus.decode(s.payload.to_bytes())
        except DecodeError:
            return
        with self.lock:
            self.robot.append(st)

    def _ss(self, s: zenoh.Sample) -> None:
        try:
            st = ServerStatus.decode(s.payload.to_bytes())
        except DecodeError:
            return
        with self.lock:
            self.server.append(st)

    def mark(self) -> tuple[int, int, int, float]:
        with self.lock:
            return len(self.poses), len(self.robot), len(self.server), time.monotonic()


def _phase(w: Watch, start: tuple[int, int, int, float]) -> dict[str, Any]:
    with w.lock:
        poses = w.poses[start[0] :]
        robot = w.robot[start[1] :]
        server = w.server[start[2] :]
    secs = time.monotonic() - start[3]
    first, last = (robot[0], robot[-1]) if robot else (None, None)
    counters: dict[str, int] = {}
    if first is not None and last is not None:
        counters = {
            k: last.counters.get(k, 0) - first.counters.get(k, 0)
            for k in sorted(set(last.counters) | set(first.counters))
            if last.counters.get(k, 0) != first.counters.get(k, 0)
        }
    srv_counters: dict[str, int] = {}
    if len(server) >= 2:
        a, b = server[0], server[-1]
        srv_counters = {
            k: b.counters.get(k, 0) - a.counters.get(k, 0)
            for k in sorted(b.counters)
            if b.counters.get(k, 0) != a.counters.get(k, 0)
        }
    return {
        "seconds": round(secs, 1),
        "pose_hz": round(len(poses) / secs, 2),
        "scan_rate_hz_median": round(statistics.median([r.scan_rate_hz for r in robot]), 2)
        if robot
        else None,
        "global_updates": (server[-1].global_seq - server[0].global_seq) if len(server) > 1 else 0,
        "robot_counters": counters,
        "server_counters": srv_counters,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("chaos-load-out"))
    p.add_argument("--phase-s", type=float, default=40.0)
    p.add_argument("--rogue", help=argparse.SUPPRESS)
    p.add_argument("--burn", type=float, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.rogue:
        return rogue(args.rogue, args.phase_s)
    if args.burn is not None:
        return burn(args.burn, args.phase_s)
    out: Path = args.out.resolve()
    if out.exists():
        shutil.rmtree(out)
    (out / "logs").mkdir(parents=True)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    (out / "server.toml").write_text(
        f'[server]\nstate_dir = "{out / "server"}"\nreference = "r1"\n'
        f'[zenoh]\nlisten = ["{ep}"]\nshared_memory = false\n'
    )
    (out / "r1.toml").write_text(
        f'[robot]\nid = "r1"\nstate_dir = "{out / "r1"}"\nresume = false\n'
        f'[zenoh]\nconnect = ["{ep}"]\nshared_memory = false\n'
        '[lidar]\ndriver = "sim"\n[motors]\nbackend = "sim"\n[sim]\nseed = 3\n'
    )
    server = Daemon("merge-server", "merge_server", out / "server.toml", out / "logs" / "s.log")
    robot = Daemon("r1", "robot_agent", out / "r1.toml", out / "logs" / "r1.log")
    server.start()
    time.sleep(2.0)
    s = None
    result: dict[str, Any] = {}
    try:
        for _ in range(100):
            try:
                s = _session(ep)
                break
            except ConnectionError:
                time.sleep(0.3)
        assert s is not None, "no server"
        w = Watch(s)
        robot.start()
        time.sleep(args.phase_s / 2)  # warm up: the robot maps, the server places it
        result["quiet"] = _phase(w, _mark_wait(w, args.phase_s))
        m = w.mark()
        attacker = subprocess.Popen(
            [sys.executable, __file__, "--rogue", ep,
             "--phase-s", str(args.phase_s)],
            stdout=subprocess.PIPE,
        )  # fmt: skip
        cpu0 = time.monotonic()
        peak = 0.0
        while attacker.poll() is None:
            u = proc_usage(attacker.pid)
            if u is not None:
                peak = max(peak, u.cpu_s)
            time.sleep(0.2)
        share = min(1.0, peak / max(time.monotonic() - cpu0, 1e-3))
        result["flood"] = _phase(w, m)
        assert attacker.stdout is not None
        result["flood"]["rogue_sent"] = json.loads(attacker.stdout.read() or b"{}")
        result["flood"]["attacker_cpu_share"] = round(share, 2)
        time.sleep(1.0)
        with w.lock:
            after = w.robot[-1] if w.robot else None
        result["flood"]["motor_state_after"] = after.motor_state if after else None
        m = w.mark()
        subprocess.run(
            [sys.executable, __file__, "--burn", str(share),
             "--phase-s", str(args.phase_s)],
            check=True,
        )  # fmt: skip
        result["same_cpu"] = _phase(w, m)
        result["daemons_alive"] = {"merge-server": server.alive(), "r1": robot.alive()}
    finally:
        if s is not None:
            close_quietly(s)
        robot.stop()
        server.stop()
    q, f, c = result["quiet"], result["flood"], result["same_cpu"]
    result["flood_vs_same_cpu_pose_rate"] = round(f["pose_hz"] / max(c["pose_hz"], 1e-9), 3)
    (out / "chaos_load.json").write_text(json.dumps(result, indent=1))
    for name, r in (("quiet", q), ("flood", f), ("same CPU", c)):
        print(
            f"{name:<9} poses {r['pose_hz']:5.2f}/s  scan {r['scan_rate_hz_median']} Hz  "
            f"global updates {r['global_updates']}  robot {r['robot_counters']}  "
            f"server {r['server_counters']}"
        )
    print(
        f"flood / same-CPU scan-to-publish rate: {result['flood_vs_same_cpu_pose_rate']:.3f} "
        f"(attacker {f['attacker_cpu_share']:.0%} of a core); wheels after the flood: "
        f"{f['motor_state_after']}; daemons alive: {result['daemons_alive']}; "
        f"the rogue sent {f['rogue_sent']}"
    )
    return 0


def _mark_wait(w: Watch, seconds: float) -> tuple[int, int, int, float]:
    m = w.mark()
    time.sleep(seconds)
    return m


if __name__ == "__main__":
    sys.exit(main())
