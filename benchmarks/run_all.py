"""Every benchmark of the README's Numbers section, one after the other (``make bench``).

    .venv/bin/python benchmarks/run_all.py [--out bench-out] [--only NAME,...] [--quick]

Each script runs as its own process with its README arguments (``--quick``: shorter runs,
for a smoke test of the scripts, not for numbers); its stdout goes to ``OUT/NAME.txt`` and
is echoed, its progress bar stays on stderr. Benchmarks that need ../shared/data (real maps
and logs) are skipped with a message when it is missing. Exits 1 if any benchmark failed.
The agent's 30-minute memory run is not included (``agent_resources.py --duration 1800``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import SHARED

HERE = Path(__file__).resolve().parent

# name, arguments, quick arguments, needs the shared data
BENCHMARKS: list[tuple[str, list[str], list[str], bool]] = [
    ("codec", [], ["--repeat", "3"], True),
    ("lidar_decode", [], ["--samples", "40000", "--repeat", "3", "--seconds", "2"], False),
    ("drive", [], ["--trials", "30"], False),
    ("sim_speed", [], ["--seeds", "1", "--speed-seconds", "10", "--coverage-seconds", "30"], True),
    ("slam_sim", [], ["--duration", "30", "--seeds", "0", "--worlds", "small_house"], True),
    ("slam_logs", [], ["--only", "exp1"], True),
    ("merge", [], ["--per-map", "2"], True),
    (
        "agent_bandwidth",
        ["--duration", "90", "--seeds", "2"],
        ["--duration", "20", "--seeds", "1"],
        False,
    ),
    ("agent_resources", ["--duration", "300", "--baseline"], ["--duration", "30"], False),
    ("security", [], ["--maps", "20"], False),
    ("demo_fleet", [], ["--robots", "2", "--duration", "40"], False),
    ("view", [], ["--updates", "10", "--duration", "30", "--rounds", "1"], False),
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench-out"))
    ap.add_argument("--only", default="", help="comma-separated benchmark names")
    ap.add_argument("--quick", action="store_true", help="short runs (smoke test)")
    args = ap.parse_args(argv)
    only = {s for s in args.only.split(",") if s}
    unknown = only - {b[0] for b in BENCHMARKS}
    if unknown:
        ap.error(f"unknown benchmark(s): {', '.join(sorted(unknown))}")
    args.out.mkdir(parents=True, exist_ok=True)
    failed: list[str] = []
    for name, full, quick, needs_shared in BENCHMARKS:
        if only and name not in only:
            continue
        if needs_shared and not SHARED.is_dir():
            print(f"== {name}: skipped ({SHARED} not found; set FLEETMAP_SHARED_DATA)")
            continue
        cmd = [sys.executable, str(HERE / f"{name}.py"), *(quick if args.quick else full)]
        if name in ("slam_sim", "merge", "slam_logs", "sim_speed", "demo_fleet"):
            cmd += ["--out", str(args.out / name)]
        print(f"== {name}: {' '.join(cmd[1:])}", flush=True)
        t0 = time.monotonic()
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)
        (args.out / f"{name}.txt").write_text(proc.stdout)
        sys.stdout.write(proc.stdout)
        print(f"== {name}: exit {proc.returncode} after {time.monotonic() - t0:.0f} s", flush=True)
        if proc.returncode != 0:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
