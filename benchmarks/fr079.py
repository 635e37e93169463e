"""The Freiburg SLAM benchmark on the complete FR079 log (Kümmerle et al. 2009).

    .venv/bin/python benchmarks/fr079.py [--method graph|local|both] [--odometry both|on|off]
                                         [--limit N] [--out DIR] [--json F]

Data: ../shared/data/logs/freiburg_benchmark (4934 FLASER scans with raw odometry, and
fr079.relations: 1685 manually verified relative poses). This is REPORTING data: nothing
is tuned on it.

The metric, as its SOURCE.txt defines it: for each relation (t1, t2, x, y, yaw), the
SLAM's own relative pose delta = inv(pose(t1)) * pose(t2), the error e = inv(relation) *
delta, and mean +- std of |trans(e)| (m) and of |rot(e)| (deg) over all relations. The
trajectory is the final one (for the graph SLAM: after the last optimization), one pose
per scan, looked up by the scan's ipc timestamp; a relation whose stamps are not both
among the replayed scans (``--limit``) is skipped and counted.

Per-scan local-matching time (the front end's ``update()``) is reported for each method
as a median; compare the ratio within one run, the machine is shared.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import SHARED
from fleetmap.devtools.progress import Progress
from protocol.se2 import Pose, relative
from robot_agent.replay import replay, slam_config_for, write_outputs
from robot_agent.scanlog import ScanRecord, open_log
from robot_agent.slam.hector import HectorSlam

DATA = SHARED / "logs" / "freiburg_benchmark"


@dataclass(frozen=True)
class Relation:
    t1: float
    t2: float
    delta: Pose


@dataclass(frozen=True)
class RelationErrors:
    relations: int  # evaluated
    skipped: int  # stamps not in the trajectory
    trans_mean: float  # m
    trans_std: float
    rot_mean: float  # deg
    rot_std: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "relations": self.relations,
            "skipped": self.skipped,
            "trans_mean_m": round(self.trans_mean, 4),
            "trans_std_m": round(self.trans_std, 4),
            "rot_mean_deg": round(self.rot_mean, 3),
            "rot_std_deg": round(self.rot_std, 3),
        }


def read_relations(path: Path) -> list[Relation]:
    """``t1 t2 x y z roll pitch yaw`` per line; a bad line raises ValueError naming it."""
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        if len(tok) != 8:
            raise ValueError(f"{path}:{n}: expected 8 fields, got {len(tok)}")
        try:
            v = [float(t) for t in tok]
        except ValueError as e:
            raise ValueError(f"{path}:{n}: {e}") from None
        out.append(Relation(v[0], v[1], (v[2], v[3], v[7])))
    return out


def _key(t: float) -> int:
    return round(t * 1e6)


def relation_errors(
    stamps: list[float], poses: list[Pose], relations: list[Relation]
) -> RelationErrors:
    """Kümmerle et al.'s metric of the trajectory (stamps[i], poses[i])."""
    at = {_key(t): p for t, p in zip(stamps, poses, strict=True)}
    trans, rot = [], []
    skipped = 0
    for r in relations:
        a, b = at.get(_key(r.t1)), at.get(_key(r.t2))
        if a is None or b is None:
            skipped += 1
            continue
        e = relative(r.delta, relative(a, b))
        trans.append(math.hypot(e[0], e[1]))
        rot.append(abs(math.degrees(e[2])))
    if not trans:
        raise ValueError("no relation has both stamps in the trajectory")
    t, w = np.array(trans), np.array(rot)
    return RelationErrors(
        len(t), skipped, float(t.mean()), float(t.std()), float(w.mean()), float(w.std())
    )


def run_local(records: list[ScanRecord], odometry: bool, name: str) -> dict[str, Any]:
    info_cfg = slam_config_for(_META)
    slam = HectorSlam(info_cfg)
    with Progress(len(records), name) as bar:
        r = replay(records, slam, odometry=odometry, on_scan=lambda _: bar.update(1))
    return {
        "stamps": r.stamps,
        "poses": r.poses,
        "local_ms_median": float(np.median(r.times) * 1e3),
        "loop_closures": 0,
    }


def run_graph(
    records: list[ScanRecord], odometry: bool, name: str, out: Path | None
) -> dict[str, Any]:
    from robot_agent.replay.graph import graph_replay, graph_summary, write_session
    from robot_agent.slam.graph_config import GraphConfig

    cfg = GraphConfig(slam=slam_config_for(_META), odometry=odometry)
    with Progress(len(records), name) as bar:
        g = graph_replay(records, cfg, on_scan=lambda: bar.update(1))
    if out is not None:
        write_outputs(out, g, {"case": name, **graph_summary(g)})
        write_session(out, g.graph)
    return {
        "stamps": g.stamps,
        "poses": g.poses,
        "local_ms_median": float(np.median(g.times) * 1e3),
        "loop_closures": g.graph.loop_closures,
        "graph": graph_summary(g),
    }


_META: dict[str, Any] = {}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--method", choices=("graph", "local", "both"), default="both")
    p.add_argument("--odometry", choices=("both", "on", "off"), default="both")
    p.add_argument("--limit", type=int, help="only the first N scans (development)")
    p.add_argument("--out", type=Path, help="write the graph SLAM's outputs here")
    p.add_argument("--json", type=Path, help="write every number here too")
    args = p.parse_args(argv)
    log_path, rel_path = DATA / "fr079-complete.log.gz", DATA / "fr079.relations"
    if not log_path.is_file():
        raise SystemExit(f"FR079 not found at {DATA}; set FLEETMAP_SHARED_DATA")
    info = open_log(log_path)
    records = list(info.records)
    _META.update(info.meta)
    if args.limit:
        records = records[: args.limit]
    relations = read_relations(rel_path)
    methods = ["local", "graph"] if args.method == "both" else [args.method]
    odos = {"both": [False, True], "on": [True], "off": [False]}[args.odometry]
    results: dict[str, Any] = {}
    for odo in odos:
        for m in methods:
            name = f"{m} {'odometry' if odo else 'no odometry'}"
            out = None if args.out is None else args.out / name.replace(" ", "-")
            run = (
                run_local(records, odo, name)
                if m == "local"
                else run_graph(records, odo, name, out)
            )
            err = relation_errors(run["stamps"], run["poses"], relations)
            results[name] = {
                **err.as_dict(),
                "local_ms_median": round(run["local_ms_median"], 3),
                "loop_closures": run["loop_closures"],
                "scans": len(records),
            }
            e = results[name]
            print(
                f"{name:<24} trans {e['trans_mean_m']:.4f} +- {e['trans_std_m']:.4f} m  "
                f"rot {e['rot_mean_deg']:.3f} +- {e['rot_std_deg']:.3f} deg  "
                f"({e['relations']} relations, {e['skipped']} skipped)  "
                f"local {e['local_ms_median']:.2f} ms/scan  closures {e['loop_closures']}",
                flush=True,
            )
        if len(methods) == 2:
            a = results[f"graph {'odometry' if odo else 'no odometry'}"]["local_ms_median"]
            b = results[f"local {'odometry' if odo else 'no odometry'}"]["local_ms_median"]
            print(f"  local matching time graph / today = {a / b:.2f}", flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
