"""Map merging accuracy and speed on real maps, against the seed's method in the same run.

    .venv/bin/python benchmarks/merge.py [--per-map 12] [--seed 2] [--out DIR] [--json F]

1. Cut pairs: on every real map, pairs of robot views with a known transform (full-circle
   rotation, random translation and origin, overlaps 20-70 %, noise, partial rays, dropout,
   half of them at a 0.9-1.1x resolution, half with blurred walls; synthetic/merge_views.py).
   Success: rotation error < 1 deg and translation error < 2 cells (at B's centre). A false
   accept is an accepted estimate that is not a success; everything else is declined. Every
   pair cut is in every denominator; the table is split by overlap, by the true wall length
   both views share and by whether that overlap is self-similar (synthetic/merge_truth.py,
   from the source map alone). Attempts that yield no pair are counted, with the reason.
   Tuning and reporting: the engine's thresholds were developed on the cuts of seed 1
   (TUNING_SEED, every map): those numbers are in-sample. Other seeds cut new pairs from the
   same maps: out-of-sample for the pairs, not for the buildings (no map was held out).
2. Real multi-robot maps (benchmarks/merge_real.py): ap_hill (6 real pairs, each at 3
   rotations, ground truth from the engine's own refinement), other real pairs and triples
   without ground truth, eight robots through MergeEngine. All of them were looked at while
   the engine was developed: in-sample.

Times are CPU seconds of this thread (OpenCV and BLAS single-threaded), medians, so other
load on the machine does not count; wall times are in the JSON. "ours" includes preparing
both maps (an engine prepares each map once and reuses it for every pair: "estimate"). PNGs
in --out: merge_examples.png (successes), merge_declined.png (declined pairs at the true
placement), merge_false_accepts.png if any.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import real_maps
from benchmarks.merge_baseline import seed_method
from benchmarks.merge_images import Examples
from benchmarks.merge_real import eight_robots_section, real_sets_section
from benchmarks.merge_tally import CELL_TOL, ROT_TOL_DEG, Outcome, Tally, classify, errors
from fleetmap.devtools.progress import Progress
from fleetmap.devtools.synthetic.merge_truth import WALL_BINS, overlap_truth, wall_bin
from fleetmap.devtools.synthetic.merge_views import CutPair, attempt_cut
from merge_server.convert import from_occupancy
from merge_server.merging.config import MergeConfig
from merge_server.merging.pairwise import estimate_pair
from merge_server.merging.prepared import prepare
from protocol.mapfile import read_map

CFG = MergeConfig()
OVERLAPS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7)
LARGE = 700  # pixels: "maps of ~1000x1000" in the timing summary
TUNING_SEED = 1  # the cuts the engine's thresholds were developed on


def _seed_outcome(m: np.ndarray | None, p: Any) -> Outcome:
    if m is None:
        return Outcome("declined", note="no fit")
    rot, cells = errors(m, p.truth, p.a, p.b)
    return Outcome(
        "success" if rot < ROT_TOL_DEG and cells < CELL_TOL else "false_accept", rot, cells
    )


def cut_pairs_section(per_map: int, seed: int, shots: Examples) -> dict[str, Any]:
    maps = real_maps()
    strata: dict[str, dict[str, tuple[Tally, Tally]]] = {
        "map": {},
        "overlap": {str(ov): (Tally(), Tally()) for ov in OVERLAPS},
        "shared wall": {b: (Tally(), Tally()) for b in WALL_BINS},
        "self-similar overlap": {k: (Tally(), Tally()) for k in ("no", "yes")},
    }
    total = (Tally(), Tally())
    large: dict[str, list[float]] = {"ours": [], "estimate": [], "seed": []}
    notes: list[dict[str, Any]] = []
    dropped: dict[str, int] = {}
    attempts = 0
    with Progress(len(maps) * per_map, "cut pairs") as bar:
        for path in maps:
            src = read_map(path)
            name = f"{path.parent.name}/{path.stem}"
            rng = np.random.default_rng(seed)
            strata["map"][name] = (Tally(), Tally())
            for i in range(per_map):
                bar.update(1, info=path.parent.name)
                attempts += 1
                p = attempt_cut(src, OVERLAPS[i % len(OVERLAPS)], rng)
                if not isinstance(p, CutPair):
                    why = p.split(" asked")[0] + " asked, none within 0.08" if "asked" in p else p
                    dropped[why] = dropped.get(why, 0) + 1
                    continue
                gt = overlap_truth(src, p.shared)
                c0, w0 = time.thread_time(), time.perf_counter()
                pa = prepare(from_occupancy(p.a), p.a.resolution, CFG)
                pb = prepare(from_occupancy(p.b), p.a.resolution, CFG)
                c1 = time.thread_time()
                res = estimate_pair(pa, pb, CFG)
                c2, w2 = time.thread_time(), time.perf_counter()
                o = classify(res, p.truth, p.a, p.b)
                c3, w3 = time.thread_time(), time.perf_counter()
                m = seed_method(p.a, p.b)
                so = _seed_outcome(m, p)
                c4, w4 = time.thread_time(), time.perf_counter()
                ov = min(OVERLAPS, key=lambda x: abs(x - p.overlap))
                rows = (
                    total,
                    strata["map"][name],
                    strata["overlap"][str(ov)],
                    strata["shared wall"][wall_bin(gt.shared_wall_m)],
                    strata["self-similar overlap"]["yes" if gt.self_similar else "no"],
                )
                for t, t_seed in rows:
                    t.add(o, c2 - c0, w2 - w0)
                    t_seed.add(so, c4 - c3, w4 - w3)
                if max(p.a.width, p.a.height, p.b.width, p.b.height) >= LARGE:
                    large["ours"].append(1000 * (c2 - c0))
                    large["estimate"].append(1000 * (c2 - c1))
                    large["seed"].append(1000 * (c4 - c3))
                if o.kind != "success":
                    notes.append(
                        {
                            "pair": f"{name}#{i}",
                            "overlap": round(p.overlap, 2),
                            "shared_wall_m": gt.shared_wall_m,
                            "self_similarity": gt.self_similarity,
                            "outcome": o.kind,
                            "note": o.note,
                        }
                    )
                shots.offer(o, res, p, f"{path.parent.name} #{i}")
    med = lambda v: round(statistics.median(v), 1) if v else None  # noqa: E731
    return {
        "seed": seed,
        "in_sample": seed == TUNING_SEED,
        "attempted": attempts,
        "dropped": {"total": sum(dropped.values()), **dropped},
        "total": {"ours": total[0].row(), "seed": total[1].row()},
        **{
            f"by {k}": {n: {"ours": a.row(), "seed": b.row()} for n, (a, b) in v.items()}
            for k, v in strata.items()
        },
        "large_maps_cpu_ms": {
            "pairs": len(large["ours"]),
            "ours": med(large["ours"]),
            "ours_estimate_only": med(large["estimate"]),
            "seed": med(large["seed"]),
        },
        "not_successes": notes,
    }


def _print_cut_pairs(cp: dict[str, Any]) -> None:
    head = (
        f"{'':<40} {'pairs':>5} | {'ok%':>5} {'ok':>4} {'FA':>3} {'declined':>8} {'rot°':>6}"
        f" {'cells':>5} {'ms':>5} | {'seed ok%':>8} {'FA':>3} {'ms':>5}"
    )

    def line(name: str, r: dict[str, Any]) -> str:
        o, s = r["ours"], r["seed"]
        return (
            f"{name:<40} {o['pairs']:>5} | {o['success_pct']!s:>5} {o['success']:>4} "
            f"{o['false_accept']:>3} {o['declined']:>8} {o['median_rot_err_deg']!s:>6} "
            f"{o['median_trans_err_cells']!s:>5} {o['median_cpu_ms']!s:>5} | "
            f"{s['success_pct']!s:>8} {s['false_accept']:>3} {s['median_cpu_ms']!s:>5}"
        )

    sample = (
        "IN-SAMPLE: the seed the engine's thresholds were tuned on"
        if cp["in_sample"]
        else f"new cuts (tuning seed {TUNING_SEED}), the same maps the engine was tuned on"
    )
    print(f"cut pairs, seed {cp['seed']} ({sample}); every pair cut is in every denominator")
    d = cp["dropped"]
    why = "; ".join(f"{k}: {v}" for k, v in d.items() if k != "total")
    print(f"attempted {cp['attempted']}, cut {cp['total']['ours']['pairs']}, dropped {d['total']}")
    print(f"  dropped before any method ran (the cut failed): {why}")
    for k in ("map", "overlap", "shared wall", "self-similar overlap"):
        print(f"by {k}:")
        print(head)
        for name, r in cp[f"by {k}"].items():
            print(line(name, r))
    print(line("TOTAL", cp["total"]))
    fa = cp["total"]["ours"]["false_accept_errors_deg_cells"]
    print("our false accepts (rot deg, cells):", fa)
    lm = cp["large_maps_cpu_ms"]
    ratio = round(lm["ours"] / lm["seed"], 2) if lm["ours"] and lm["seed"] else None
    print(
        f"maps >= {LARGE} px: {lm['pairs']} pairs, median CPU ms per pair: ours {lm['ours']} "
        f"(estimate only, maps prepared: {lm['ours_estimate_only']}), seed {lm['seed']}, "
        f"ours/seed {ratio}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-map", type=int, default=12, help="cut pairs per real map")
    ap.add_argument(
        "--seed",
        type=int,
        default=2,
        help=f"cuts to report on ({TUNING_SEED}: the tuning cuts, in-sample)",
    )
    ap.add_argument("--out", type=Path, default=Path("bench_out"), help="folder for PNGs")
    ap.add_argument("--json", type=Path, help="also write the results as JSON here")
    ap.add_argument("--skip-cut", action="store_true", help="only the real sets and 8 robots")
    ap.add_argument("--skip-real", action="store_true", help="only the cut pairs")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    shots = Examples()
    result: dict[str, Any] = {}
    if not args.skip_cut:
        result["cut_pairs"] = cut_pairs_section(args.per_map, args.seed, shots)
    if not args.skip_real:
        result["real_sets"] = real_sets_section(args.seed)
        result["eight_robots"] = eight_robots_section(args.seed)
    for f in shots.write(args.out):
        print(f"wrote {f}")
    if "cut_pairs" in result:
        _print_cut_pairs(result["cut_pairs"])
    if "real_sets" in result:
        print("real sets (in-sample):", json.dumps(result["real_sets"], indent=1))
        print("eight robots:", json.dumps(result["eight_robots"]))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
