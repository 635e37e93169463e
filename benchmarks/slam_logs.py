"""SLAM accuracy and speed on real logs and on a simulated RPLIDAR, against a Hector-like baseline.

    .venv/bin/python benchmarks/slam_logs.py [--out bench-out/slam] [--json F] [--only NAME]
                                             [--graph]

Cases (each also run with the baseline in the same process, on the same scans):
1. CARMEN logs of ../shared/data/logs/radish_corrected (aces, freiburg-079), WITHOUT
   odometry: relative pose error against the logs' corrected poses for scan pairs 1, 5 and
   20 apart (mean translational m, mean rotational deg; Kümmerle et al. 2009), ATE RMS.
   Their scans are 0.1-1.5 m / up to 1.4 rad apart: the recovery search's hard test. aces
   is also run with ``motion_model = "constant_step"`` (GMapping kept one scan per metre,
   so the motion per scan, not per second, is what stays constant).
2. BreezySLAM's exp1.dat (Hokuyo URG-04LX, 682 beams) with its wheel odometry as prior,
   and without. No ground truth: speed, recoveries, and the map.
3. A simulated RPLIDAR A1 (360 samples per turn, 5.5 Hz, 12 m, 1 cm noise, each beam at
   its own time) driving 0.5 m/s through a synthetic office with turns up to 1.5 and
   2.5 rad/s: ATE RMS against the truth and the per-scan time of 360-sample scans.
4. Peak memory of a SLAM whose map covers 100 m x 100 m.

With ``--graph`` each case also runs the graph SLAM (submaps, loop closure, pose graph;
synchronous) on the same scans: its RPE is of the final optimized trajectory, its time the
local step alone (the loop-closure search and the optimization are reported apart).

Baseline: "Hector-like", fleetmap's SLAM with hector_mapping's choices where they differ:
the last pose as the start (no prediction, no prior), no de-skew, no recovery or gap search, no
odometry, fixed 4/4/6 iterations coarse to fine, map update after 0.4 m or 0.06 rad, no
lower log-odds clamp. It is NOT hector_mapping: it keeps fleetmap's heading fan on the
coarsest level, matches each scan at the middle of its beams' times and carries the pose on
to the stamp with the measured velocity (stamp extrapolation), uses the correct gradient
weights (hector's code swaps them), fleetmap's 3-level growing grid with each cell updated
once per scan and its range limits (the grazing, outline and tail filters are off, and
Gauss-Newton reads free space as free, as in hector).
Per-scan time is ``update()`` (match + map update), wall clock, medians;
the machine is shared, so compare the ratio measured in the same run. Writes each case's
map and trajectory (PNG + data) under --out.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import dataclasses
import json
import sys
import tracemalloc
from collections.abc import Iterable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import SHARED
from fleetmap.devtools.progress import Progress
from fleetmap.devtools.synthetic.slam_world import OFFICE_TOUR, drive, lidar_scan, office
from robot_agent.replay import Replay, replay, slam_config_for, write_outputs
from robot_agent.replay.graph import graph_replay, graph_summary
from robot_agent.scanlog import ScanRecord, open_log
from robot_agent.slam.config import SlamConfig
from robot_agent.slam.graph_config import GraphConfig
from robot_agent.slam.hector import HectorSlam

LOGS = SHARED / "logs"


def hector_baseline(cfg: SlamConfig) -> SlamConfig:
    """What hector_mapping does (mapping_default.launch), on the same grid and scans."""
    return dataclasses.replace(
        cfg,
        motion_model="constant_position",
        deskew=False,
        recovery=False,
        coarse_skip=1.0,
        max_iterations_coarse=4,
        max_iterations_fine=6,
        converge_cells=1e-9,
        converge_angle=1e-12,
        converge_cells_coarse=1e-9,
        converge_angle_coarse=1e-12,
        update_distance=0.4,
        update_angle=0.06,
        log_odds_min=-50.0,
        log_odds_max=50.0,
        grazing_cells=0.0,
        outline_gap=0.0,
        gap_search=False,  # hector has no search over a long gap
        tail_cells=0.0,
        match_occupied_only=False,
    )


def run(
    name: str,
    records: list[ScanRecord],
    cfg: SlamConfig,
    odometry: bool,
    out: Path | None,
    graph: bool = False,
) -> dict[str, Any]:
    extra: dict[str, Any] = {"case": name}
    with Progress(len(records), name) as bar:
        if graph:
            g = graph_replay(
                records, GraphConfig(slam=cfg, odometry=odometry), on_scan=lambda: bar.update(1)
            )
            result: Replay = g
            extra.update(graph_summary(g))
        else:
            slam = HectorSlam(cfg)
            result = replay(records, slam, odometry=odometry, on_scan=lambda r: bar.update(1))
    slug = "".join(ch if ch.isalnum() or ch in ".-" else "-" for ch in name.lower()).strip("-")
    if out is None:
        return {**result.summary(), **extra}
    return write_outputs(out / slug, result, extra)


def row(name: str, s: dict[str, Any]) -> str:
    rpe = s.get("rpe", {})

    def cell(d: str) -> str:
        e = rpe.get(d)
        return f"{e['trans_mean_m']:.3f} m {e['rot_mean_deg']:.2f}°" if e else "-"

    ate = f"{s['ate_rms_m']:.3f}" if "ate_rms_m" in s else "-"
    return (
        f"{name:<34} {s['scans']:>5} {cell('1'):>15} {cell('5'):>15} {cell('20'):>15} "
        f"{ate:>7} {s['time_ms_median']:>6.2f} {s['time_ms_p95']:>6.2f} "
        f"{s['cpu_ms_median']:>7.2f} {s['recovered']:>5}"
    )


HEADER = (
    f"{'case':<34} {'scans':>5} {'RPE 1':>15} {'RPE 5':>15} {'RPE 20':>15} "
    f"{'ATE m':>7} {'ms med':>6} {'ms p95':>6} {'cpu med':>7} {'recov':>5}"
)


def log_cases() -> Iterable[tuple[str, Path, bool, dict[str, Any]]]:
    radish = LOGS / "radish_corrected"
    yield "aces", radish / "aces-corrected.log.gz", False, {}
    yield (
        "aces constant_step",
        radish / "aces-corrected.log.gz",
        False,
        {"motion_model": "constant_step"},
    )
    yield "freiburg-079", radish / "freiburg-079-corrected.log.gz", False, {}
    yield "exp1 odometry", LOGS / "breezyslam_exp" / "exp1.dat", True, {}
    yield "exp1 no odometry", LOGS / "breezyslam_exp" / "exp1.dat", False, {}


def sim_records(turn_rate: float) -> list[ScanRecord]:
    runs = drive(office(), OFFICE_TOUR, turn_rate=turn_rate, rate=5.5, beams=360, noise=0.01)
    return [ScanRecord(s, truth=t) for s, t in runs]


def peak_memory_100m() -> dict[str, float]:
    """A map grown to 100 m x 100 m (4 Mcells at 5 cm) with a scan in it."""
    tracemalloc.start()
    slam = HectorSlam(SlamConfig(initial_size=100.0))
    scan = lidar_scan(office(), (0.0, 0.0, 0.0), beams=360)
    for k in range(3):
        slam.update(dataclasses.replace(scan, stamp=0.2 * k))
    slam.occupancy()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "map_m": slam.map.size[0],
        "grid_bytes_mb": slam.map.nbytes() / 2**20,
        "peak_python_heap_mb": peak / 2**20,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("bench-out/slam"), help="maps, paths")
    p.add_argument("--json", type=Path, help="write every number here too")
    p.add_argument("--only", help="run only cases whose name contains this")
    p.add_argument(
        "--graph", action="store_true", help="also run the graph SLAM (submaps, loop closure)"
    )
    args = p.parse_args(argv)
    if not LOGS.is_dir():
        raise SystemExit(f"logs not found at {LOGS}; set FLEETMAP_SHARED_DATA")
    results: dict[str, Any] = {}
    lines = [HEADER]

    def case(name: str, records: list[ScanRecord], cfg: SlamConfig, odometry: bool) -> None:
        ours = run(name, records, cfg, odometry, args.out)
        base = run(f"{name} [hector-like]", records, hector_baseline(cfg), False, args.out)
        results[name] = {"fleetmap": ours, "plain_hector": base}
        lines.append(row(name, ours))
        lines.append(row("  hector-like", base))
        print(lines[-2], file=sys.stderr)
        if args.graph:
            g = run(f"{name} [graph]", records, cfg, odometry, args.out, graph=True)
            results[name]["graph"] = g
            lines.append(row(f"  graph ({g['loop_closures']} closures)", g))
            print(lines[-1], file=sys.stderr)

    for name, path, odometry, overrides in log_cases():
        if args.only and args.only not in name:
            continue
        info = open_log(path)
        records = list(info.records)
        case(name, records, slam_config_for(info.meta, **overrides), odometry)
    for rate in (1.5, 2.5):
        name = f"sim rplidar {rate} rad/s"
        if args.only and args.only not in name:
            continue
        case(name, sim_records(rate), SlamConfig(), False)
    memory = peak_memory_100m()
    results["memory_100m"] = memory

    print("\n".join(lines))
    print(
        f"\nmemory, 100 m x 100 m map: grids {memory['grid_bytes_mb']:.1f} MB, "
        f"peak Python heap {memory['peak_python_heap_mb']:.1f} MB"
    )
    for name, r in results.items():
        if name == "memory_100m":
            continue
        ours, base = r["fleetmap"], r["plain_hector"]
        ratio = base["time_ms_median"] / ours["time_ms_median"]
        extra = ""
        if "rpe" in ours and "20" in ours["rpe"]:
            extra = (
                f", RPE-20 {ours['rpe']['20']['trans_mean_m']:.3f} m vs "
                f"{base['rpe']['20']['trans_mean_m']:.3f} m"
            )
        print(f"{name}: hector-like / fleetmap median time = {ratio:.2f}{extra}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
