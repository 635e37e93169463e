"""Real multi-session pairs: a laser log cut into two sessions disjoint in time, each mapped
by fleetmap's graph SLAM, merged three ways in the same run.

    .venv/bin/python benchmarks/merge_sessions.py [--out bench-out/merge_sessions] [--json F]
                                                  [--only NAME] [--splits half,gap]

Data (REPORTING data: nothing was tuned on it; the fleet graph's tolerances were set on the
simulated tests): the GMapping-corrected CARMEN logs of ../shared/data/logs/radish_corrected
(aces, freiburg-079); the corrected pose of every scan is the truth. Each log is cut at
several points (A = the scans before the cut, B = the scans after it; and one split with a
gap: A = the first 45 %, B = the last 45 %). Each session is replayed from fresh state by
the graph SLAM (loop closure on, no odometry), its map frame the pose of its first scan.

A split COUNTS when its halves overlap, decided from the truth before anything is merged:
at least 20 % of B's true positions lie within 1 m of one of A's. The true transform of B's
map frame into A's is truth(A's first scan)^-1 * truth(B's first scan). An estimate is
CORRECT when its rotation is within 2 deg of the truth and the median distance between B's
true trajectory (in B's map frame) mapped through the estimate and through the truth is
< 0.3 m; FALSE when it is placed otherwise; DECLINED when not placed.

Methods, on the same sessions:
- rigid: the merge engine (ORB + Hough + refinement + verification) on the two whole maps
  (the SLAM's classified occupancy grids, as `fleetmap slam` writes map.yaml);
- graph: `fleetmap merge sessA/ sessB/`'s path (merge_server.merging.fleet_graph) on the
  session files; its transform is the rigid fit of B's optimized submap poses, and the
  median error of its optimized trajectory of B against the truth is reported too;
- seed: the seed's method (benchmarks/merge_baseline.py: ORB + BF + affine RANSAC, no
  verification) on the same two grids.

Each session's own SLAM quality is reported beside (ATE RMS after the best rigid alignment
to the truth; not used to count or judge anything): a folded session has no correct
placement, only declining is right for it.

Writes each split's sessions and the graph path's merged map (PGM + PNG) under --out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from benchmarks.common import SHARED
from benchmarks.merge_baseline import seed_method
from fleetmap.devtools.progress import Progress
from merge_server.convert import from_occupancy, to_occupancy
from merge_server.merging.engine import MergeEngine
from merge_server.merging.fleet_graph import FleetGraph, render_fleet, rigid_fit
from merge_server.merging.se2 import Rigid2, rigid_from_matrix
from merge_server.merging.trajectory import render
from merge_server.session import read_session
from protocol.mapfile import write_map
from protocol.se2 import wrap
from robot_agent.replay import slam_config_for
from robot_agent.replay.graph import graph_replay, write_session
from robot_agent.replay.outputs import replayed_grid
from robot_agent.scanlog import ScanRecord, open_log
from robot_agent.slam.graph_config import GraphConfig

LOGS = SHARED / "logs" / "radish_corrected"
CASES = [
    ("aces", LOGS / "aces-corrected.log.gz"),
    ("fr079", LOGS / "freiburg-079-corrected.log.gz"),
]
# (label, A = [a0, a1), B = [b0, b1)) as fractions of the log
SPLITS = [
    ("half", (0.0, 0.5), (0.5, 1.0)),
    ("35/65", (0.0, 0.35), (0.35, 1.0)),
    ("65/35", (0.0, 0.65), (0.65, 1.0)),
    ("gap", (0.0, 0.45), (0.55, 1.0)),
]
ROT_DEG, DISP_M = 2.0, 0.3
OVERLAP_FRACTION, OVERLAP_RADIUS = 0.2, 1.0


def _truth(recs: list[ScanRecord]) -> list[Rigid2]:
    out = []
    for r in recs:
        if r.truth is None:
            raise ValueError("a record has no true pose")
        out.append(Rigid2(*r.truth))
    return out


def overlap(a: list[Rigid2], b: list[Rigid2]) -> float:
    tree = cKDTree(np.array([[p.x, p.y] for p in a]))
    d, _ = tree.query(np.array([[p.x, p.y] for p in b]))
    return float(np.mean(d <= OVERLAP_RADIUS))


def judge(est: Rigid2 | None, truth: Rigid2, b_local: np.ndarray[Any, Any]) -> dict[str, Any]:
    if est is None:
        return {"outcome": "declined"}
    rot = math.degrees(abs(wrap(est.theta - truth.theta)))
    disp = float(np.median(np.hypot(*(est.apply(b_local) - truth.apply(b_local)).T)))
    ok = rot < ROT_DEG and disp < DISP_M
    return {
        "outcome": "correct" if ok else "false",
        "rot_deg": round(rot, 3),
        "disp_m": round(disp, 3),
    }


def run_split(
    name: str, recs: list[ScanRecord], meta: dict[str, Any], split: tuple[str, Any, Any], out: Path
) -> dict[str, Any]:
    label, (a0, a1), (b0, b1) = split
    n = len(recs)
    ra, rb = recs[round(a0 * n) : round(a1 * n)], recs[round(b0 * n) : round(b1 * n)]
    ta, tb = _truth(ra), _truth(rb)
    frac = overlap(ta, tb)
    truth = ta[0].inverse() @ tb[0]
    b_local = np.array([[p.x, p.y] for p in (tb[0].inverse() @ q for q in tb)])
    row: dict[str, Any] = {
        "case": name,
        "split": label,
        "scans": [len(ra), len(rb)],
        "overlap": round(frac, 3),
        "counted": frac >= OVERLAP_FRACTION,
    }
    slug = out / f"{name}-{label.replace('/', '-')}"
    cfg = GraphConfig(slam=slam_config_for(meta))
    grids = []
    for tag, part in (("A", ra), ("B", rb)):
        with Progress(len(part), f"{name} {label} {tag}") as bar:
            g = graph_replay(part, cfg, on_scan=lambda: bar.update(1))
        write_session(slug / tag, g.graph)
        grids.append(replayed_grid(g.graph))
        # the session's own quality (reported, not used to count): aligned ATE vs the truth
        truth_part = _truth(part)
        est = np.array([p[:2] for p in g.poses])
        tru = np.array([[q.x, q.y] for q in (truth_part[0].inverse() @ t for t in truth_part)])
        fit = rigid_fit(est, tru)
        row[f"slam_{tag}_aligned_ate_m"] = round(
            float(np.sqrt(np.mean(np.sum((fit.apply(est) - tru) ** 2, axis=1)))), 3
        )
    # rigid: the engine on the whole maps
    eng = MergeEngine(reference="A")
    eng.update("A", from_occupancy(grids[0]))
    eng.update("B", from_occupancy(grids[1]))
    p = eng.solve()["B"]
    row["rigid"] = judge(p.transform if p.placed else None, truth, b_local)
    # graph: the session files through the fleet graph
    sa, sb = read_session(slug / "A", "A"), read_session(slug / "B", "B")
    fleet = FleetGraph()
    fleet.add(sa.trajectory)
    fleet.add(sb.trajectory)
    res = fleet.solve()
    pb = res["B"]
    row["graph"] = judge(pb.transform if pb.placed else None, truth, b_local)
    row["graph"]["candidates"] = pb.candidates
    row["graph"]["constraints"] = len(pb.constraints)
    if pb.placed:
        true_at = {round(r.stamp, 6): ta[0].inverse() @ q for r, q in zip(rb, tb, strict=True)}
        errs = [
            math.hypot(
                *(
                    np.array((pb.poses[k] @ sb.trajectory.submaps[k].pose.inverse() @ q).pose[:2])
                    - true_at[round(t, 6)].pose[:2]
                )
            )
            for t, q, k in sb.nodes
            if round(t, 6) in true_at
        ]
        row["graph"]["trajectory_median_m"] = round(float(np.median(errs)), 3)
        subs, poses = render_fleet([sa.trajectory, sb.trajectory], res)
        write_map(
            slug / "merged_graph.yaml",
            to_occupancy(render(subs, poses, subs[0].grid.resolution)),
            png=True,
        )
    # the seed's method
    h = seed_method(grids[0], grids[1])
    row["seed"] = judge(None if h is None else rigid_from_matrix(h), truth, b_local)
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("bench-out/merge_sessions"))
    p.add_argument("--json", type=Path, help="write every number here too")
    p.add_argument("--only", help="run only cases whose name contains this")
    p.add_argument("--splits", help="comma-separated split labels to run (default: all)")
    args = p.parse_args(argv)
    chosen = [s for s in SPLITS if not args.splits or s[0] in args.splits.split(",")]
    rows = []
    for name, path in CASES:
        if args.only and args.only not in name:
            continue
        info = open_log(path)
        recs = list(info.records)
        for split in chosen:
            row = run_split(name, recs, info.meta, split, args.out)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr)
    counted = [r for r in rows if r["counted"]]
    totals = {
        m: {o: sum(r[m]["outcome"] == o for r in counted) for o in ("correct", "false", "declined")}
        for m in ("rigid", "graph", "seed")
    }
    head = f"{'case':<8} {'split':<6} {'overlap':>7} {'count':>5}  {'rigid':<22} {'graph':<30}"
    print(f"{head} {'seed':<22}")
    for r in rows:

        def cell(m: str, r: dict[str, Any] = r) -> str:
            j = r[m]
            if j["outcome"] == "declined":
                return "declined"
            return f"{j['outcome']} {j['rot_deg']:.2f}° {j['disp_m']:.2f} m"

        extra = f" ({r['graph']['constraints']}/{r['graph']['candidates']})"
        print(
            f"{r['case']:<8} {r['split']:<6} {r['overlap']:>7.2f} "
            f"{'yes' if r['counted'] else 'no':>5}  "
            f"{cell('rigid'):<22} {cell('graph') + extra:<30} {cell('seed'):<22}"
        )
    print(f"counted splits: {len(counted)}")
    for m, t in totals.items():
        print(f"  {m:<6} correct {t['correct']}  false {t['false']}  declined {t['declined']}")
    if args.json:
        args.json.write_text(
            json.dumps({"rows": rows, "totals": totals, "counted": len(counted)}, indent=1)
        )
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    raise SystemExit(main())
