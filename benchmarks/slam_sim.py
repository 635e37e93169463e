"""SLAM accuracy and speed on the project's own simulator: the graph SLAM over long runs
(``--mode graph``), or the local SLAM against a Hector-like baseline (``--mode local``).

    .venv/bin/python benchmarks/slam_sim.py --mode graph [--duration 600] [--seeds 0]
        [--worlds small_house,bookstore,twin_rooms,long_corridor,symmetric_hall]
        [--early 120] [--odometry] [--scale-fix] [--out bench-out/slam_sim_graph] [--json F]
    .venv/bin/python benchmarks/slam_sim.py [--mode local] [--duration 180] [--seeds 0,1,2]
        [--turn-rates 1.5,2.5] [--worlds small_house,bookstore,willow_garage]
        [--out bench-out/slam_sim] [--json F]

``--mode graph`` (see :mod:`benchmarks.slam_sim_graph`): per world and seed, a run of
``--duration`` simulated seconds (the robot stands for its first second, as the agent
does, then drives: the loop worlds lap their bundled loop, the others the autopilot's
coverage routes) is written to a scan log, and the log goes through what ``fleetmap slam``
runs, synchronously: the graph SLAM, the same without loop closure (``--no-loop-closure``),
the graph SLAM on the log's first ``--early`` seconds only (the map as it was then), and
with ``--odometry`` also the graph SLAM with the log's wheel odometry (``fleetmap slam
--odometry``; slow: its graph takes several times as long).
Reported, against the simulator's truth in the frame of the first scan (no alignment):
ATE RMS at the end and at ``--early`` (drift must not accumulate), loop closures, laps
driven, closures per lap, and false closures (a closure whose node-in-submap pose is off the
truth by > 0.3 m or > 2 degrees), and what the start-frame ATE is made of: the scale and
the rotation about the start that best map the truth onto the estimate, and the ATE left
after removing only that scale (the JSON's ``start_scale``, ``start_turn_deg``,
``ate_without_scale_m``). A PNG per run draws truth and both estimates on the map.

``--scale-fix`` runs every SLAM with ``tail_cells = 3`` and ``match_occupied_only = true``
(off by default: they keep the simulated A1's map from shrinking, see the README).

``--mode local`` (the default):

Each run is the simulator in virtual time (robot_agent.sim.Simulation): a random start in
the world's main area, the autopilot's automatic routes at 0.5 m/s with turns up to the
given rate (3 rad/s^2), the RPLIDAR A1 model (360 samples per clockwise turn at 5.5 Hz,
1 % range noise, dropouts, every sample at its own time while the robot moves). Every
revolution goes to ``HectorSlam.update`` as the agent sends it (angles, ranges, per-beam
times, stamp = the last beam). The same scans go to the baseline, "Hector-like" as
benchmarks/slam_logs.py defines it (hector_mapping's defaults on the same grid, but with
fleetmap's heading fan and stamp extrapolation: not hector_mapping itself).

Reported per case, medians over the seeds: ATE RMS (m) after the SE(2) alignment of the
estimated to the true trajectory (the simulated robot moves during its first scan, whose
middle is the SLAM's origin, so the unaligned error carries that first offset; in the
agent the robot stands still for its first scan), the largest position error, the
95th-percentile heading error (deg, after removing the median offset), recoveries, and
the per-scan time of ``update()`` (match + map update; median and p95 ms, wall clock on a
shared machine: compare the ratio to the baseline measured in the same run). Writes per
case a PNG (truth and estimate on the world map) and a JSON of every run.

willow_garage is read from the shared data (FLEETMAP_SHARED_DATA or ../shared/data); the
other worlds ship with fleetmap.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import SHARED
from benchmarks.slam_logs import hector_baseline
from fleetmap.devtools.progress import Progress
from merge_server.render import render_paths
from protocol.se2 import wrap_array
from robot_agent.nav.follower import FollowerLimits
from robot_agent.nav.routes import RouteSpec
from robot_agent.sim.simulation import Simulation
from robot_agent.sim.world import World
from robot_agent.sim.worlds import bundled_world
from robot_agent.slam.config import SlamConfig
from robot_agent.slam.evaluation import align
from robot_agent.slam.hector import HectorSlam

F = np.float64
GRAPH_WORLDS = ("small_house", "bookstore", "twin_rooms", "long_corridor", "symmetric_hall")


def world_path(name: str) -> Path:
    if name == "willow_garage":
        path = SHARED / "maps" / "willow_garage" / "willow-full-0.05.yaml"
        if not path.is_file():
            raise SystemExit(f"{path} not found; set FLEETMAP_SHARED_DATA")
        return path
    return bundled_world(name)


def run_once(
    world: World, seed: int, turn_rate: float, duration: float, configs: dict[str, SlamConfig]
) -> dict[str, Any]:
    """One simulated run fed to every SLAM in ``configs`` (same scans)."""
    limits = dataclasses.replace(FollowerLimits(), max_turn_rate=turn_rate)
    sim = Simulation(world, None, seed, route=RouteSpec(limits=limits))
    slams = {name: HectorSlam(cfg) for name, cfg in configs.items()}
    est: dict[str, list[tuple[float, float, float]]] = {n: [] for n in slams}
    times: dict[str, list[float]] = {n: [] for n in slams}
    truth: list[tuple[float, float, float]] = []
    for rev in sim.run(duration):
        scan = rev.scan
        truth.append(sim.truth_at(rev.stamp))
        for name, slam in slams.items():
            t0 = time.perf_counter()
            r = slam.update(scan)
            times[name].append(time.perf_counter() - t0)
            est[name].append(r.pose)
    sim.autopilot.close()
    true = np.array(truth, dtype=F)
    out: dict[str, Any] = {"scans": len(truth), "truth": true}
    for name, slam in slams.items():
        e = np.array(est[name], dtype=F)
        al = align(e, true)
        d = np.hypot(al[:, 0] - true[:, 0], al[:, 1] - true[:, 1])
        h = np.degrees(wrap_array(al[:, 2] - true[:, 2]))
        h = np.abs(h - np.median(h))
        ms = 1000.0 * np.array(times[name])
        out[name] = {
            "ate_rms_m": round(float(np.sqrt(np.mean(d * d))), 4),
            "max_error_m": round(float(d.max()), 4),
            "heading_p95_deg": round(float(np.percentile(h, 95)), 2),
            "recoveries": slam.recoveries,
            "scan_ms_median": round(float(np.median(ms)), 2),
            "scan_ms_p95": round(float(np.percentile(ms, 95)), 2),
            "aligned": al,
        }
    return out


def _median(rows: list[dict[str, Any]], key: str) -> float:
    return round(statistics.median(float(r[key]) for r in rows), 4)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--mode", choices=("local", "graph"), default="local")
    ap.add_argument("--duration", type=float, help="seconds per run (sim time; 180 / 600)")
    ap.add_argument("--seeds", help="default 0,1,2 (local) / 0 (graph)")
    ap.add_argument("--turn-rates", default="1.5,2.5", help="local mode")
    ap.add_argument("--worlds", help="comma-separated (defaults: see above)")
    ap.add_argument("--early", type=float, default=120.0, help="graph mode: the early ATE (s)")
    ap.add_argument(
        "--odometry", action="store_true", help="graph mode: also run fleetmap slam --odometry"
    )
    ap.add_argument(
        "--scale-fix",
        action="store_true",
        help="graph mode: tail_cells = 3 and match_occupied_only = true",
    )
    ap.add_argument("--out", type=Path)
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args(argv)
    if args.mode == "graph":
        from benchmarks.slam_sim_graph import run_graph_benchmark

        return run_graph_benchmark(
            worlds=(args.worlds or ",".join(GRAPH_WORLDS)).split(","),
            seeds=[int(v) for v in (args.seeds or "0").split(",") if v],
            duration=args.duration or 600.0,
            early=args.early,
            out=args.out or Path("bench-out/slam_sim_graph"),
            json_path=args.json,
            odometry=args.odometry,
            overrides={"tail_cells": 3.0, "match_occupied_only": True} if args.scale_fix else {},
        )
    args.duration = args.duration or 180.0
    args.seeds = args.seeds or "0,1,2"
    args.worlds = args.worlds or "small_house,bookstore,willow_garage"
    args.out = args.out or Path("bench-out/slam_sim")
    seeds = [int(s) for s in args.seeds.split(",") if s]
    rates = [float(s) for s in args.turn_rates.split(",") if s]
    worlds = [s for s in args.worlds.split(",") if s]
    configs = {"fleetmap": SlamConfig(), "hector": hector_baseline(SlamConfig())}
    args.out.mkdir(parents=True, exist_ok=True)
    results: list[dict[str, Any]] = []
    with Progress(len(worlds) * len(rates) * len(seeds), "slam_sim") as bar:
        for wname in worlds:
            world = World.from_map(world_path(wname))
            for rate in rates:
                runs = []
                for seed in seeds:
                    r = run_once(world, seed, rate, args.duration, configs)
                    runs.append(r)
                    bar.update(1, f"{wname} {rate} rad/s seed {seed}")
                case: dict[str, Any] = {"world": wname, "turn_rate": rate, "runs": []}
                for name in configs:
                    rows = [r[name] for r in runs]
                    case[name] = {
                        k: _median(rows, k)
                        for k in (
                            "ate_rms_m",
                            "max_error_m",
                            "heading_p95_deg",
                            "recoveries",
                            "scan_ms_median",
                            "scan_ms_p95",
                        )
                    }
                    case[name]["ate_rms_m_worst"] = max(float(x["ate_rms_m"]) for x in rows)
                f, b = case["fleetmap"], case["hector"]
                case["time_ratio_vs_hector"] = round(f["scan_ms_median"] / b["scan_ms_median"], 2)
                for seed, r in zip(seeds, runs, strict=True):
                    case["runs"].append(
                        {"seed": seed, "scans": r["scans"]}
                        | {n: {k: v for k, v in r[n].items() if k != "aligned"} for n in configs}
                    )
                best = min(range(len(runs)), key=lambda i: runs[i]["fleetmap"]["ate_rms_m"])
                paths = {"truth": runs[best]["truth"][:, :2]}
                paths |= {n: runs[best][n]["aligned"][:, :2] for n in configs}
                png = args.out / f"{wname}_{rate:g}rads_seed{seeds[best]}.png"
                cv2.imwrite(str(png), render_paths(world.grid, paths))
                case["png"] = str(png)
                results.append(case)
    print(
        f"{'world':<14} {'turn':>5} | {'ATE m':>7} {'worst':>7} {'max':>6} {'hd95°':>6} "
        f"{'ms':>5} {'p95':>5} | {'hector-like':>11} {'ms':>5} | {'x time':>6}"
    )
    for c in results:
        f, b = c["fleetmap"], c["hector"]
        print(
            f"{c['world']:<14} {c['turn_rate']:>5g} | {f['ate_rms_m']:>7.3f} "
            f"{f['ate_rms_m_worst']:>7.3f} {f['max_error_m']:>6.3f} {f['heading_p95_deg']:>6.2f} "
            f"{f['scan_ms_median']:>5.2f} {f['scan_ms_p95']:>5.2f} | {b['ate_rms_m']:>11.3f} "
            f"{b['scan_ms_median']:>5.2f} | {c['time_ratio_vs_hector']:>6.2f}"
        )
    doc = {"duration_s": args.duration, "seeds": seeds, "cases": results}
    (args.out / "slam_sim.json").write_text(json.dumps(doc, indent=1))
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
