"""CPU and memory of one robot-agent process on simulated hardware, over a long run.

    .venv/bin/python benchmarks/agent_resources.py [--duration 1800] [--link emulator]

The agent runs as its own process (simulated A1 at 5.5 Hz through the byte-exact emulator
and the real driver, the real SLAM, drive and zenoh publishing) against a zenoh router in
this process. Every 10 s the agent's CPU time and resident memory are sampled from /proc.
Prints the CPU share of one core (median over 10-s windows, and over the whole run), the
RSS after warm-up and at the end, and the RSS slope (MB per hour, least squares after the
first 2 minutes). The same agent with the simulated lidar fed directly (no serial
emulation) is the baseline when --baseline is given, measured in the same run.
Targets: under 15 % of one core; flat memory over 30 minutes. A Pi 4 core is ~3-4x slower.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fleetmap.devtools.loopback import free_port
from fleetmap.devtools.procstat import proc_usage
from fleetmap.devtools.progress import Progress
from protocol.session import ZenohSettings, close_quietly, open_session


def run(link: str, duration: float, tmp: Path, endpoint: str) -> dict[str, float]:
    cfg = tmp / f"robot-{link}.toml"
    cfg.write_text(
        f'[robot]\nid = "bench"\nstate_dir = "{tmp / link}"\nresume = false\n'
        f'[zenoh]\nconnect = ["{endpoint}"]\nshared_memory = false\n'
        '[lidar]\ndriver = "sim"\n[motors]\nbackend = "sim"\n'
        f'[sim]\nseed = 7\nlidar_link = "{link}"\n'
    )
    with (tmp / f"agent-{link}.log").open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "robot_agent", "--config", str(cfg), "--log-level", "WARNING"],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    samples: list[tuple[float, float, float]] = []
    try:
        t0 = time.monotonic()
        with Progress(int(duration), f"agent ({link})") as bar:
            while (elapsed := time.monotonic() - t0) < duration:
                time.sleep(min(10.0, duration - elapsed))
                u = proc_usage(proc.pid)
                if u is None or proc.poll() is not None:
                    raise RuntimeError(f"the agent exited early; see {tmp}/agent-{link}.log")
                samples.append((time.monotonic() - t0, u.cpu_s, u.rss_mb))
                bar.n = int(time.monotonic() - t0)
                bar.update(0, f"rss {u.rss_mb:.0f} MB")
    finally:
        proc.terminate()
        proc.wait(15)
    t = np.array([s[0] for s in samples])
    cpu = np.array([s[1] for s in samples])
    rss = np.array([s[2] for s in samples])
    window = 100.0 * np.diff(cpu) / np.diff(t)
    warm = t >= min(120.0, t[-1] / 2)
    slope = float(np.polyfit(t[warm] / 3600.0, rss[warm], 1)[0]) if warm.sum() >= 3 else 0.0
    return {
        "cpu_pct_median": round(float(statistics.median(window)), 2),
        "cpu_pct_overall": round(100.0 * (cpu[-1] - cpu[0]) / (t[-1] - t[0]), 2),
        "rss_mb_after_warmup": round(float(rss[warm][0]), 1),
        "rss_mb_end": round(float(rss[-1]), 1),
        "rss_slope_mb_per_hour": round(slope, 2),
        "seconds": round(float(t[-1]), 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1800.0)
    ap.add_argument("--link", choices=("emulator", "direct"), default="emulator")
    ap.add_argument("--baseline", action="store_true", help="also run with lidar_link=direct")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohSettings(mode="router", listen=(endpoint,), shared_memory=False))
    sub = router.declare_subscriber("fleet/**", zenoh.handlers.RingChannel(1))
    results = {}
    try:
        with tempfile.TemporaryDirectory() as d:
            links = [args.link] + (["direct"] if args.baseline and args.link != "direct" else [])
            for link in links:
                results[link] = run(link, args.duration, Path(d), endpoint)
    finally:
        del sub
        close_quietly(router)
    for link, r in results.items():
        print(f"{link}: " + ", ".join(f"{k} {v}" for k, v in r.items()))
    if "direct" in results and args.link != "direct":
        ratio = results[args.link]["cpu_pct_median"] / max(
            results["direct"]["cpu_pct_median"], 1e-9
        )
        print(f"CPU with the serial emulator + real driver vs direct: {ratio:.2f}x")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
