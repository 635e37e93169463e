"""``benchmarks/slam_sim.py --mode graph``: long simulator runs through ``fleetmap slam``'s
graph SLAM, with and without loop closure (see slam_sim.py's docstring for what is run and
reported). Everything is in simulated time and synchronous: the same command gives the
same numbers on any machine, however loaded (only the wall-clock columns vary)."""

from __future__ import annotations

import json
import math
import statistics
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from fleetmap.devtools.progress import Progress
from merge_server.render import render_paths
from protocol.se2 import Pose, compose, relative, wrap
from robot_agent.drive.kinematics import Twist
from robot_agent.replay import replay, slam_config_for
from robot_agent.replay.graph import GraphReplay, graph_replay
from robot_agent.scanlog import open_log
from robot_agent.scanlog.fleetmap_log import ScanLogWriter
from robot_agent.scanlog.record import ScanRecord
from robot_agent.sim.simulation import Simulation
from robot_agent.sim.world import World
from robot_agent.sim.worlds import LOOP_WORLDS, bundled_loop, bundled_world
from robot_agent.slam.evaluation import scale_about_start, start_frame_rms
from robot_agent.slam.graph_config import GraphConfig
from robot_agent.slam.hector import HectorSlam

__all__ = ["run_graph_benchmark"]

F64 = NDArray[np.float64]
HOLD = 1.0  # s the robot stands before it drives (the agent's first scan is still)
PERIOD = 0.05  # s, control period (the Simulation's default)
FALSE_XY = 0.3  # m: a closure this far off the truth is false
FALSE_THETA = math.radians(2.0)


def simulate(world: World, name: str, seed: int, duration: float, log: Path) -> dict[str, Any]:
    """Drive ``duration`` s and write every lidar turn to ``log`` (as ``fleetmap sim-log``
    records it: stamp = the turn's last sample, odometry, truth)."""
    loop = bundled_loop(name) if name in LOOP_WORLDS else None
    sim = Simulation(world, None, seed, loop=loop, control="external")
    meta = {
        "source": "benchmarks/slam_sim.py --mode graph",
        "world_name": name,
        "seed": seed,
        "sensor_pose": list(sim.lidar_spec.mount),
        "range_max": sim.lidar_spec.max_range,
        "wheel_scale": list(sim.base.wheel_scale),
    }
    steps = round(duration / PERIOD)
    with (
        ScanLogWriter(log, meta, overwrite=True) as out,
        Progress(steps, f"sim {name} seed {seed}") as bar,
    ):
        for k in range(steps):
            t = sim.time
            twist = Twist()
            if t >= HOLD - 1e-9:
                twist = sim.autopilot.command(sim.pose, t, PERIOD, contact=sim.base.in_contact)
            sim.base.set_twist(twist)
            sim.step(PERIOD)
            for rev in sim.revolutions():
                out.write(ScanRecord(rev.scan, sim.odometry_at(rev.stamp), sim.truth_at(rev.stamp)))
            if k % 20 == 19:
                bar.update(20)
    _t, x, y, _ = sim.truth.arrays()
    laps = 0
    if loop is not None:  # returns to the loop's start after having left it by 2 m
        d = np.hypot(x - loop[0, 0], y - loop[0, 1])
        away = False
        for v in d:
            if v > 2.0:
                away = True
            elif v < 0.3 and away:
                laps, away = laps + 1, False
    sim.autopilot.close()
    return {
        "distance_m": round(sim.base.distance, 1),
        "wall_contacts": sim.base.contacts,
        "laps": laps,
        "lap_m": round(sim.autopilot.lap_length, 1),
    }


def _records(log: Path, until: float = math.inf) -> Iterator[ScanRecord]:
    first: float | None = None
    for rec in open_log(log).records:
        first = rec.stamp if first is None else first
        if rec.stamp - first > until:
            return
        yield rec


def _start_frame(truth: list[Pose | None]) -> F64:
    t0 = truth[0]
    assert t0 is not None
    return np.array([relative(t0, p) for p in truth if p is not None])


def _closures(g: GraphReplay) -> list[tuple[float, float]]:
    """(m, rad) error of each loop closure's node-in-submap pose against the truth."""
    s = g.graph
    truth = dict(zip(g.stamps, g.truth, strict=True))
    first = g.stamps[0]
    out = []
    for lc in s.closures:
        t0 = s.origin_stamp(lc.submap)  # the submap may have been trimmed since
        t0 = t0 if t0 is not None else first
        a, b = truth[t0], truth[s.nodes[lc.node].stamp]
        assert a is not None and b is not None
        e = relative(relative(a, b), lc.pose)
        out.append((math.hypot(e[0], e[1]), abs(wrap(e[2]))))
    return out


def run_case(
    world: World,
    name: str,
    seed: int,
    duration: float,
    early: float,
    out: Path,
    odometry: bool = False,
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    log = out / "logs" / f"{name}_seed{seed}.fmlog"
    log.parent.mkdir(parents=True, exist_ok=True)
    case: dict[str, Any] = {"world": name, "seed": seed, "log": str(log)}
    case |= simulate(world, name, seed, duration, log)
    info = open_log(log)
    next(iter(info.records), None)  # fills the metadata
    config = slam_config_for(info.meta, **(overrides or {}))
    n = sum(1 for _ in _records(log))
    n_early = sum(1 for _ in _records(log, early))
    case["scans"] = n
    results: dict[str, Any] = {}
    paths: dict[str, F64] = {}
    runs = [
        ("graph", math.inf, n, False),  # fleetmap slam LOG
        ("local", math.inf, n, False),  # fleetmap slam LOG --no-loop-closure
        ("early", early, n_early, False),  # fleetmap slam on the first `early` seconds
    ]
    if odometry:
        runs.append(("graph_odometry", math.inf, n, True))  # fleetmap slam LOG --odometry
    for label, until, total, with_odometry in runs:
        c0 = time.process_time()
        with Progress(total, f"{label} {name} seed {seed}") as bar:
            recs = _records(log, until)
            if label == "local":
                r = replay(recs, HectorSlam(config), on_scan=lambda _r: bar.update(1))
            else:
                gc = GraphConfig(slam=config, odometry=with_odometry)
                r = graph_replay(recs, gc, on_scan=lambda: bar.update(1))
        cpu = time.process_time() - c0
        true = _start_frame(r.truth)
        est = np.array(r.poses, dtype=np.float64)
        scale, turn, rest = scale_about_start(est[:, :2], true[:, :2])
        row: dict[str, Any] = {
            "ate_rms_m": round(start_frame_rms(est, true), 4),
            "start_scale": round(scale, 5),  # est / true about the start
            "start_turn_deg": round(turn, 3),
            "ate_without_scale_m": round(rest, 4),
            "max_error_m": round(float(np.max(np.hypot(*(est[:, :2] - true[:, :2]).T))), 4),
            "cpu_s": round(cpu, 1),
        }
        if isinstance(r, GraphReplay):
            errs = _closures(r)
            row["loop_closures"] = len(errs)
            row["false_closures"] = sum(1 for t, a in errs if t > FALSE_XY or a > FALSE_THETA)
            row["worst_closure"] = [
                round(max((t for t, _ in errs), default=0.0), 3),
                round(math.degrees(max((a for _, a in errs), default=0.0)), 2),
            ]
        results[label] = row
        if label != "early":
            start = r.truth[0]
            assert start is not None
            key = {"graph": "graph", "graph_odometry": "graph + odometry"}.get(label, "no LC")
            paths[key] = np.array([compose(start, p)[:2] for p in r.poses])
            paths["truth"] = np.array([p[:2] for p in r.truth if p is not None])
    case |= results
    laps = case["laps"]
    case["closures_per_lap"] = round(results["graph"]["loop_closures"] / laps, 1) if laps else None
    png = out / f"{name}_seed{seed}.png"
    cv2.imwrite(str(png), render_paths(world.grid, paths))
    case["png"] = str(png)
    return case


def run_graph_benchmark(
    *,
    worlds: list[str],
    seeds: list[int],
    duration: float,
    early: float,
    out: Path,
    json_path: Path | None,
    odometry: bool = False,
    overrides: dict[str, Any] | None = None,
) -> int:
    out.mkdir(parents=True, exist_ok=True)
    cases = []
    for name in worlds:
        world = World.from_map(bundled_world(name))
        for seed in seeds:
            cases.append(run_case(world, name, seed, duration, early, out, odometry, overrides))
            (out / "slam_sim_graph.json").write_text(json.dumps({"cases": cases}, indent=1))
    print(
        f"{'world':<15} {'seed':>4} {'laps':>4} | {'ATE m':>7} {'@' + format(early, 'g') + 's':>7} "
        f"{'max':>6} {'scale':>6} {'closures':>8} {'/lap':>5} {'false':>5} | {'no-LC ATE':>9} "
        f"{'max':>6}" + (f" | {'+odo ATE':>8} {'false':>5}" if odometry else "")
    )
    for c in cases:
        g, e, loc = c["graph"], c["early"], c["local"]
        per = "-" if c["closures_per_lap"] is None else f"{c['closures_per_lap']:g}"
        line = (
            f"{c['world']:<15} {c['seed']:>4} {c['laps']:>4} | {g['ate_rms_m']:>7.4f} "
            f"{e['ate_rms_m']:>7.4f} {g['max_error_m']:>6.3f} {g['start_scale']:>6.4f} "
            f"{g['loop_closures']:>8} {per:>5} "
            f"{g['false_closures']:>5} | {loc['ate_rms_m']:>9.4f} {loc['max_error_m']:>6.3f}"
        )
        if odometry:
            o = c["graph_odometry"]
            line += f" | {o['ate_rms_m']:>8.4f} {o['false_closures']:>5}"
        print(line)
    if len(seeds) > 1:
        for name in worlds:
            rows = [c for c in cases if c["world"] == name]
            med = statistics.median(c["graph"]["ate_rms_m"] for c in rows)
            print(f"{name}: median graph ATE {med:.4f} m over seeds {seeds}")
    doc = {"duration_s": duration, "early_s": early, "seeds": seeds, "cases": cases}
    (out / "slam_sim_graph.json").write_text(json.dumps(doc, indent=1))
    if json_path:
        json_path.write_text(json.dumps(doc, indent=1))
    return 0
