"""``fleetmap demo`` for fleets of 2, 4 and 8 robots: the report's numbers side by side.

    .venv/bin/python benchmarks/demo_fleet.py [--robots 2,4,8] [--duration 120] [--out DIR]

For each fleet size the whole demo runs (merge server + N robot agents as processes on
loopback, every robot at a random start pose in the bundled small_house world) and its
report.json is read (each run in a new folder under --out, so nothing is restored from an
earlier run): per-robot ATE and merge transform error against the simulator's truth,
time until every robot was placed, map bytes per robot per second, robot -> global map
latency, and the merge server's CPU share and peak memory. Medians over robots.
Targets: every robot placed within 60 s of overlapping another's map, ATE < 5 cm, transform
errors < 1 deg and 5 cm, latency < 1 s, map streams < 5 KB/s per robot. Transform errors
leave out the reference robot (zero by definition); "worst" columns are the largest robot's.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="2,4,8")
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--out", type=Path, default=Path("bench-out/demo"))
    args = ap.parse_args(argv)
    rows = []
    for n in (int(v) for v in args.robots.split(",")):
        args.out.mkdir(parents=True, exist_ok=True)
        out = Path(tempfile.mkdtemp(prefix=f"robots-{n}-", dir=args.out))  # fresh state
        print(f"demo_fleet: {n} robots into {out}", file=sys.stderr)
        cmd = [
            sys.executable,
            "-m",
            "fleetmap.cli",
            "demo",
            "--robots",
            str(n),
            "--duration",
            str(args.duration),
            "--out",
            str(out),
            "--keep-going",
        ]
        rc = subprocess.call(cmd)
        report = json.loads((out / "report.json").read_text())
        robots = report["robots"]

        def med(key: str, robots: list[dict[str, float]] = robots) -> float:
            """Median over robots; transform errors without the reference (0 by definition)."""
            vals = [
                r[key]
                for r in robots
                if r.get(key) is not None
                and not (key.startswith("transform") and r.get("method") == "reference")
            ]
            return round(statistics.median(vals), 3) if vals else float("nan")

        def worst(key: str, robots: list[dict[str, float]] = robots) -> float:
            vals = [r[key] for r in robots if r.get(key) is not None]
            return round(max(vals), 3) if vals else float("nan")

        server = report.get("processes", {}).get("merge-server", {})
        rows.append(
            [
                n,
                rc,
                report["merged"],
                report["all_placed_after_s"],
                med("ate_rms_m"),
                worst("ate_rms_m"),
                med("ate_aligned_m"),
                med("transform_error_deg"),
                worst("transform_error_deg"),
                med("transform_error_m"),
                med("map_bytes_per_s"),
                report["latency_ms_median"],
                server.get("cpu_pct"),
                server.get("peak_rss_mb"),
            ]
        )
    head = [
        "robots",
        "exit",
        "merged",
        "all placed s",
        "ATE m",
        "worst ATE m",
        "aligned ATE m",
        "tf err deg",
        "worst tf deg",
        "tf err m",
        "map B/s",
        "latency ms",
        "server cpu %",
        "server peak MB",
    ]
    print(" | ".join(head))
    for r in rows:
        print(" | ".join(str(v) for v in r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
