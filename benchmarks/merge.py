"""Map merging accuracy and speed on real maps, against the seed's method in the same run.

    .venv/bin/python benchmarks/merge.py [--per-map 12] [--seed 1] [--out DIR] [--json F]

1. Cut pairs: on every real map, pairs of robot views with a known transform (full-circle
   rotation, random translation and origin, overlaps 20-70 %, noise, partial rays, dropout,
   half of them at a 0.9-1.1x resolution, half with blurred walls; synthetic/merge_views.py).
   Success: rotation error < 1 deg and translation error < 2 cells (at B's centre). A false
   accept is an accepted estimate that is not a success; declined pairs are split into
   insufficient / ambiguous / missed (benchmarks/merge_tally.py), and success is also given
   on the pairs a correct method can disambiguate.
2. Real multi-robot maps (benchmarks/merge_real.py): ap_hill with pseudo ground truth, other
   real pairs and triples without, eight robots through MergeEngine.

Times are CPU seconds of this thread (OpenCV and BLAS single-threaded), medians, so other
load on the machine does not count; wall times are in the JSON. "ours" includes preparing
both maps (an engine prepares each map once and reuses it for every pair: "estimate"). PNGs
in --out: merge_examples.png (successes), merge_declined.png (ambiguous and insufficient
pairs: the truth and, for ambiguous ones, the rival), merge_false_accepts.png if any.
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
from merge_server.convert import from_occupancy
from merge_server.merging.config import MergeConfig
from merge_server.merging.pairwise import estimate_pair
from merge_server.merging.prepared import prepare
from protocol.mapfile import read_map
from synthetic.merge_views import cut_pair

CFG = MergeConfig()
OVERLAPS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7)
LARGE = 700  # pixels: "maps of ~1000x1000" in the timing summary


def _seed_outcome(m: np.ndarray | None, p: Any) -> Outcome:
    if m is None:
        return Outcome("missed", note="no fit")
    rot, cells = errors(m, p.truth, p.a, p.b)
    return Outcome(
        "success" if rot < ROT_TOL_DEG and cells < CELL_TOL else "false_accept", rot, cells
    )


def cut_pairs_section(per_map: int, seed: int, shots: Examples) -> dict[str, Any]:
    maps = real_maps()
    total, total_seed = Tally(), Tally()
    per_map_t: dict[str, tuple[Tally, Tally]] = {}
    by_ov = {ov: (Tally(), Tally()) for ov in OVERLAPS}
    large = {"ours": [], "estimate": [], "seed": []}
    notes: list[dict[str, Any]] = []
    with Progress(len(maps) * per_map, "cut pairs") as bar:
        for path in maps:
            src = read_map(path)
            name = f"{path.parent.name}/{path.stem}"
            rng = np.random.default_rng(seed)
            mine, theirs = per_map_t.setdefault(name, (Tally(), Tally()))
            for i in range(per_map):
                bar.update(1, info=path.parent.name)
                p = cut_pair(src, OVERLAPS[i % len(OVERLAPS)], rng)
                if p is None:
                    continue
                c0, w0 = time.thread_time(), time.perf_counter()
                pa = prepare(from_occupancy(p.a), p.a.resolution, CFG)
                pb = prepare(from_occupancy(p.b), p.a.resolution, CFG)
                c1 = time.thread_time()
                res = estimate_pair(pa, pb, CFG)
                c2, w2 = time.thread_time(), time.perf_counter()
                o = classify(res, p.truth, p.a, p.b, pa, pb, CFG)
                c3, w3 = time.thread_time(), time.perf_counter()
                m = seed_method(p.a, p.b)
                so = _seed_outcome(m, p)
                c4, w4 = time.thread_time(), time.perf_counter()
                ov = min(OVERLAPS, key=lambda x: abs(x - p.overlap))
                for t, t_seed in ((total, total_seed), (mine, theirs), by_ov[ov]):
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
                            "outcome": o.kind,
                            "note": o.note,
                        }
                    )
                shots.offer(o, res, p, f"{path.parent.name} #{i}", pa, pb, CFG)
    med = lambda v: round(statistics.median(v), 1) if v else None  # noqa: E731
    return {
        "total": {"ours": total.row(), "seed": total_seed.row()},
        "per_map": {k: {"ours": a.row(), "seed": b.row()} for k, (a, b) in per_map_t.items()},
        "by_overlap": {str(k): {"ours": a.row(), "seed": b.row()} for k, (a, b) in by_ov.items()},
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
        f"{'map':<40} {'pairs':>5} | {'ok%':>5} {'FA':>3} {'insuf':>5} {'ambig':>5} {'miss':>4}"
        f" {'ok%*':>5} {'rot°':>6} {'cells':>5} {'ms':>5} | {'seed ok%':>8} {'FA':>3} {'ms':>5}"
    )

    def line(name: str, r: dict[str, Any]) -> str:
        o, s = r["ours"], r["seed"]
        return (
            f"{name:<40} {o['pairs']:>5} | {o['success_pct']!s:>5} {o['false_accept']:>3} "
            f"{o['insufficient']:>5} {o['ambiguous']:>5} {o['missed']:>4} "
            f"{o['success_pct_disambiguable']!s:>5} {o['median_rot_err_deg']!s:>6} "
            f"{o['median_trans_err_cells']!s:>5} {o['median_cpu_ms']!s:>5} | "
            f"{s['success_pct']!s:>8} {s['false_accept']:>3} {s['median_cpu_ms']!s:>5}"
        )

    print("cut pairs (ok%* = success on the pairs a correct method can disambiguate)")
    print(head)
    for name, r in cp["per_map"].items():
        print(line(name, r))
    print(line("TOTAL", cp["total"]))
    print("by overlap:")
    print(head)
    for ov, r in cp["by_overlap"].items():
        print(line(f"overlap {ov}", r))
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
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("bench_out"), help="folder for PNGs")
    ap.add_argument("--json", type=Path, help="also write the results as JSON here")
    ap.add_argument("--skip-cut", action="store_true", help="only the real sets and 8 robots")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    shots = Examples()
    result: dict[str, Any] = {}
    if not args.skip_cut:
        result["cut_pairs"] = cut_pairs_section(args.per_map, args.seed, shots)
    result["real_sets"] = real_sets_section(args.seed)
    result["eight_robots"] = eight_robots_section(args.seed)
    for f in shots.write(args.out):
        print(f"wrote {f}")
    if "cut_pairs" in result:
        _print_cut_pairs(result["cut_pairs"])
    print("real sets:", json.dumps(result["real_sets"], indent=1))
    print("eight robots:", json.dumps(result["eight_robots"]))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
