"""Map merging accuracy and speed on real maps, against the seed's method in the same run.

    .venv/bin/python benchmarks/merge.py [--per-map 12] [--seed 1] [--out DIR] [--json F]

1. Cut pairs: on every real map, pairs of robot views with a known transform (full-circle
   rotation, random translation and origin, overlaps 20-70 %, noise, partial rays, dropout,
   half of them at a 0.9-1.1x resolution, half with blurred walls; benchmarks/merge_views.py).
   Success: rotation error < 1 deg and translation error < 2 cells (at B's centre). A false
   accept is an accepted estimate that is not a success; declining is not one.
2. Real multi-robot maps: Carpin's ap_hill robot0..3 (roughly co-registered: pseudo ground
   truth by ICP from identity; each pair with B turned by 3 random known rotations), and the
   ISR isr_small gmapping runs 1..3 (no ground truth: cycle closure of the three transforms).
3. Eight robots' maps of one building through MergeEngine: time to place them all.
Times are on one core (OpenCV single-threaded). Writes merge_examples.png into --out.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import SHARED, real_maps
from benchmarks.merge_baseline import pixel_to_metric, seed_method
from benchmarks.merge_views import cut_pair, cut_views
from merge_server.cli.overlay import overlay_image
from merge_server.convert import from_occupancy
from merge_server.merging.config import MergeConfig
from merge_server.merging.engine import MergeEngine
from merge_server.merging.fuse import fuse
from merge_server.merging.pairwise import estimate_pair, to_pixels
from merge_server.merging.prepared import prepare
from merge_server.merging.refine import icp
from merge_server.merging.se2 import Rigid2, angle_diff, rigid_from_matrix
from protocol.grid import OccupancyGrid
from protocol.mapfile import read_map
from protocol.progress import Progress

CFG = MergeConfig()
OVERLAPS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7)


def centre(b: OccupancyGrid) -> np.ndarray:
    return np.array(
        [b.origin_x + b.width * b.resolution / 2, b.origin_y + b.height * b.resolution / 2, 1.0]
    )


def errors(
    est: np.ndarray, truth: Rigid2, a: OccupancyGrid, b: OccupancyGrid
) -> tuple[float, float]:
    """(rotation error deg, translation error in A cells at B's centre) of a 3x3 estimate."""
    c = centre(b)
    d = (est @ c)[:2] - (truth.matrix() @ c)[:2]
    rot = math.degrees(abs(angle_diff(math.atan2(est[1, 0], est[0, 0]), truth.theta)))
    return rot, float(np.hypot(*d)) / a.resolution


def ours(a: OccupancyGrid, b: OccupancyGrid) -> tuple[np.ndarray | None, float, Any]:
    t0 = time.perf_counter()
    pa = prepare(from_occupancy(a), a.resolution, CFG)
    pb = prepare(from_occupancy(b), a.resolution, CFG)
    r = estimate_pair(pa, pb, CFG)
    dt = time.perf_counter() - t0
    return (r.best.transform.matrix() if r.best else None), dt, r


def baseline(a: OccupancyGrid, b: OccupancyGrid) -> tuple[np.ndarray | None, float]:
    t0 = time.perf_counter()
    m = seed_method(a, b)
    return m, time.perf_counter() - t0


class Tally:
    def __init__(self) -> None:
        self.n = self.ok = self.fa = self.declined = 0
        self.rot: list[float] = []
        self.trans: list[float] = []
        self.ms: list[float] = []
        self.fa_errors: list[tuple[float, float]] = []

    def add(
        self,
        est: np.ndarray | None,
        truth: Rigid2,
        a: OccupancyGrid,
        b: OccupancyGrid,
        dt: float,
        rot_tol: float = 1.0,
        cell_tol: float = 2.0,
    ) -> bool:
        self.n += 1
        self.ms.append(1000 * dt)
        if est is None:
            self.declined += 1
            return False
        rot, trans = errors(est, truth, a, b)
        if rot < rot_tol and trans < cell_tol:
            self.ok += 1
            self.rot.append(rot)
            self.trans.append(trans)
            return True
        self.fa += 1
        self.fa_errors.append((round(rot, 2), round(trans, 1)))
        return False

    def row(self) -> dict[str, Any]:
        med = lambda v: round(statistics.median(v), 3) if v else None  # noqa: E731
        return {
            "pairs": self.n,
            "success_pct": round(100 * self.ok / self.n, 1) if self.n else None,
            "false_accepts": self.fa,
            "declined": self.declined,
            "median_rot_err_deg": med(self.rot),
            "median_trans_err_cells": med(self.trans),
            "median_ms": med(self.ms),
            "false_accept_errors_deg_cells": self.fa_errors,
        }


def cut_pairs_section(per_map: int, seed: int, examples: list[np.ndarray]) -> dict[str, Any]:
    maps = real_maps()
    rows: dict[str, Any] = {}
    total_o, total_b = Tally(), Tally()
    by_ov = {ov: (Tally(), Tally()) for ov in OVERLAPS}
    big_ms: list[float] = []
    big_base_ms: list[float] = []
    with Progress(len(maps) * per_map, "cut pairs") as bar:
        for path in maps:
            src = read_map(path)
            rng = np.random.default_rng(seed)
            to, tb = Tally(), Tally()
            for i in range(per_map):
                bar.update(1, info=path.parent.name)
                ov = OVERLAPS[i % len(OVERLAPS)]
                p = cut_pair(src, ov, rng)
                if p is None:
                    continue
                est, dt, res = ours(p.a, p.b)
                good = to.add(est, p.truth, p.a, p.b, dt)
                total_o.add(est, p.truth, p.a, p.b, dt)
                bin_ov = min(OVERLAPS, key=lambda o: abs(o - p.overlap))
                by_ov[bin_ov][0].add(est, p.truth, p.a, p.b, dt)
                m, dtb = baseline(p.a, p.b)
                tb.add(m, p.truth, p.a, p.b, dtb)
                total_b.add(m, p.truth, p.a, p.b, dtb)
                by_ov[bin_ov][1].add(m, p.truth, p.a, p.b, dtb)
                if max(p.a.width, p.a.height, p.b.width, p.b.height) >= 700:
                    big_ms.append(1000 * dt)
                    big_base_ms.append(1000 * dtb)
                if good and res.best is not None and len(examples) < 6 and i % 6 == 2:
                    grids = {"a": from_occupancy(p.a), "b": from_occupancy(p.b)}
                    f = fuse(grids, {"a": Rigid2(), "b": res.best.transform}, "a")
                    examples.append(overlay_image(f))
            rows[f"{path.parent.name}/{path.stem}"] = {"ours": to.row(), "seed": tb.row()}
    return {
        "per_map": rows,
        "total": {"ours": total_o.row(), "seed": total_b.row()},
        "by_overlap": {str(ov): {"ours": o.row(), "seed": b.row()} for ov, (o, b) in by_ov.items()},
        "large_maps_ms": {
            "pairs": len(big_ms),
            "ours_median_ms": round(statistics.median(big_ms), 1) if big_ms else None,
            "seed_median_ms": round(statistics.median(big_base_ms), 1) if big_base_ms else None,
        },
    }


def rotated(g: OccupancyGrid, theta: float) -> tuple[OccupancyGrid, Rigid2]:
    """``g`` turned by ``theta`` about its centre: (new grid, new frame -> g's frame)."""
    h, w = g.data.shape
    r = g.resolution
    cx, cy = g.origin_x + w * r / 2, g.origin_y + h * r / 2
    t_g_new = Rigid2(cx, cy, 0.0) @ Rigid2(0.0, 0.0, theta) @ Rigid2(-cx, -cy, 0.0)
    size = math.ceil(math.hypot(w, h)) + 2
    ox, oy = cx - size * r / 2, cy - size * r / 2
    new = OccupancyGrid(np.full((size, size), -1, np.int8), r, ox, oy)
    m = np.linalg.inv(pixel_to_metric(g)) @ t_g_new.matrix() @ pixel_to_metric(new)
    img = cv2.warpAffine(
        g.data.view(np.uint8),
        m[:2],
        (size, size),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderValue=255,
    )
    return OccupancyGrid(img.view(np.int8), r, ox, oy), t_g_new


def real_sets_section(seed: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    carpin = SHARED / "maps" / "carpin_mapmerge_data"
    robots = [read_map(carpin / f"robot{i}_cast.yaml") for i in range(4)]
    rng = np.random.default_rng(seed)
    to, tb = Tally(), Tally()
    with Progress(18, "ap_hill") as bar:
        for i in range(4):
            for j in range(i + 1, 4):
                a, b = robots[i], robots[j]
                pa = prepare(from_occupancy(a), a.resolution, CFG)
                pb = prepare(from_occupancy(b), a.resolution, CFG)
                h = icp(pa, pb, to_pixels(pa, pb, Rigid2()), CFG, capture=20.0)
                h = icp(pa, pb, h, CFG)
                gt = rigid_from_matrix(pa.to_map @ h @ np.linalg.inv(pb.to_map))
                for _ in range(3):
                    bar.update(1)
                    b2, t_b_b2 = rotated(b, float(rng.uniform(0, 2 * math.pi)))
                    truth = gt @ t_b_b2
                    est, dt, _ = ours(a, b2)
                    to.add(est, truth, a, b2, dt)
                    m, dtb = baseline(a, b2)
                    tb.add(m, truth, a, b2, dtb)
    out["ap_hill_robot0-3"] = {
        "ours": to.row(),
        "seed": tb.row(),
        "note": "pseudo ground truth: ICP from identity",
    }
    isr = SHARED / "maps" / "mrgs_isr_multirobot"
    runs = [read_map(isr / f"isr_small_gmapping_{k}.yaml") for k in (1, 2, 3)]
    eng = MergeEngine(reference="1")
    for k, g in zip("123", runs, strict=True):
        eng.update(k, from_occupancy(g))
    t0 = time.perf_counter()
    pl = eng.solve()
    dt = time.perf_counter() - t0
    pair: dict[str, Any] = {}
    ts: dict[tuple[int, int], Rigid2] = {}
    for i, j in ((0, 1), (1, 2), (0, 2)):
        pa = prepare(from_occupancy(runs[i]), 0.05, CFG)
        pb = prepare(from_occupancy(runs[j]), 0.05, CFG)
        r = estimate_pair(pa, pb, CFG)
        name = f"{i + 1}<-{j + 1}"
        if r.best is None:
            pair[name] = {"accepted": False, "reason": r.reason}
            continue
        ts[(i, j)] = r.best.transform
        pair[name] = {
            "accepted": True,
            "theta_deg": round(math.degrees(r.best.transform.theta), 2),
            "score": round(r.best.score, 3),
            "method": r.best.method,
        }
    closure = None
    if len(ts) == 3:
        loop = ts[(0, 1)] @ ts[(1, 2)] @ ts[(0, 2)].inverse()
        closure = {
            "rot_deg": round(math.degrees(abs(loop.theta)), 3),
            "trans_cells": round(math.hypot(loop.x, loop.y) / 0.05, 2),
        }
    out["isr_small_gmapping_1-3"] = {
        "pairs": pair,
        "cycle_closure": closure,
        "engine_placed": sum(p.placed for p in pl.values()),
        "engine_ms": round(1000 * dt, 1),
    }
    return out


def eight_robots_section(seed: int) -> dict[str, Any]:
    src = read_map(SHARED / "maps" / "willow_garage" / "willow-full-0.05.yaml")
    views = cut_views(src, 8, np.random.default_rng(seed))
    eng = MergeEngine(reference="r0")
    t0 = time.perf_counter()
    for i, (g, _) in enumerate(views):
        eng.update(f"r{i}", from_occupancy(g))
    pl = eng.solve()
    dt = time.perf_counter() - t0
    t_s_0 = views[0][1]
    ok = 0
    for i, (g, t_s_i) in enumerate(views):
        p = pl[f"r{i}"]
        if p.transform is None:
            continue
        truth = t_s_0.inverse() @ t_s_i
        rot, trans = errors(p.transform.matrix(), truth, views[0][0], g)
        ok += rot < 1.0 and trans < 2.0
    t1 = time.perf_counter()
    eng.update("r3", from_occupancy(views[3][0]))
    eng.solve()
    dt_inc = time.perf_counter() - t1
    return {
        "robots": 8,
        "placed": sum(p.placed for p in pl.values()),
        "placed_correctly": ok,
        "seconds_all": round(dt, 2),
        "seconds_one_robot_update": round(dt_inc, 2),
        "sizes": [f"{g.width}x{g.height}" for g, _ in views],
    }


def mosaic(images: list[np.ndarray], tile: int = 320) -> np.ndarray:
    tiles = []
    for img in images:
        s = tile / max(img.shape[:2])
        t = cv2.resize(
            img,
            (max(1, int(img.shape[1] * s)), max(1, int(img.shape[0] * s))),
            interpolation=cv2.INTER_AREA,
        )
        pad = np.full((tile, tile, 3), 205, np.uint8)
        pad[: t.shape[0], : t.shape[1]] = t
        tiles.append(pad)
    while len(tiles) % 3:
        tiles.append(np.full((tile, tile, 3), 205, np.uint8))
    rows = [np.hstack(tiles[i : i + 3]) for i in range(0, len(tiles), 3)]
    return np.vstack(rows)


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
    examples: list[np.ndarray] = []
    result: dict[str, Any] = {}
    if not args.skip_cut:
        result["cut_pairs"] = cut_pairs_section(args.per_map, args.seed, examples)
    result["real_sets"] = real_sets_section(args.seed)
    result["eight_robots"] = eight_robots_section(args.seed)
    if examples:
        cv2.imwrite(str(args.out / "merge_examples.png"), mosaic(examples))
    cp = result.get("cut_pairs")
    if cp:
        print(
            f"{'map':<44} {'pairs':>5} | {'ours ok%':>8} {'FA':>3} {'decl':>4} "
            f"{'rot°':>6} {'cells':>5} {'ms':>6} | {'seed ok%':>8} {'FA':>3} {'ms':>6}"
        )
        for name, r in [*cp["per_map"].items(), ("TOTAL", cp["total"])]:
            o, s = r["ours"], r["seed"]
            print(
                f"{name:<44} {o['pairs']:>5} | {o['success_pct']!s:>8} {o['false_accepts']:>3} "
                f"{o['declined']:>4} {o['median_rot_err_deg']!s:>6} "
                f"{o['median_trans_err_cells']!s:>5} {o['median_ms']!s:>6} | "
                f"{s['success_pct']!s:>8} {s['false_accepts']:>3} {s['median_ms']!s:>6}"
            )
        print("by overlap:")
        for ov, r in cp["by_overlap"].items():
            print(
                f"  {ov}: ours {r['ours']['success_pct']}% ok, {r['ours']['false_accepts']} FA"
                f" of {r['ours']['pairs']} | seed {r['seed']['success_pct']}% ok, "
                f"{r['seed']['false_accepts']} FA"
            )
        print(
            "our false accepts (rot deg, cells):",
            cp["total"]["ours"]["false_accept_errors_deg_cells"],
        )
        lm = cp["large_maps_ms"]
        ratio = (lm["ours_median_ms"] / lm["seed_median_ms"]) if lm["seed_median_ms"] else None
        print(
            f"maps >= 700 px: {lm['pairs']} pairs, ours {lm['ours_median_ms']} ms/pair, "
            f"seed {lm['seed_median_ms']} ms/pair, ratio {ratio and round(ratio, 2)}"
        )
    print("real sets:", json.dumps(result["real_sets"], indent=1))
    print("eight robots:", json.dumps(result["eight_robots"]))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
