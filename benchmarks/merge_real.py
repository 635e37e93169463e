"""The merge benchmark on real multi-robot maps and on a fleet of eight.

- Carpin's ap_hill robot0..3: 6 real pairs of partial maps, each with B turned by 3 random
  known rotations (18 trials, not 18 independent pairs). The maps come roughly co-registered;
  the "ground truth" is the engine's own ICP refinement from identity, so it is not
  independent of the method measured (a wrong refinement would count as truth).
- Real pairs and triples of maps of one place without ground truth (ISR gmapping and karto
  runs, the Intel log split in two, Carpin's LongCorridor, LongRun, mapa and the ISR arena):
  whether they are merged, and for triples how well the three transforms close the cycle.
- Eight robots' maps of one building through MergeEngine: time to place them all.
"""

from __future__ import annotations

import itertools
import math
import time
from typing import Any

import cv2
import numpy as np

from benchmarks.common import SHARED
from benchmarks.merge_baseline import pixel_to_metric, seed_method
from benchmarks.merge_tally import ROT_TOL_DEG, errors
from fleetmap.devtools.progress import Progress
from fleetmap.devtools.synthetic.merge_views import cut_views
from merge_server.convert import from_occupancy
from merge_server.merging.config import MergeConfig
from merge_server.merging.engine import MergeEngine
from merge_server.merging.pairwise import estimate_pair, to_pixels
from merge_server.merging.prepared import prepare
from merge_server.merging.refine import refine
from merge_server.merging.se2 import Rigid2, rigid_from_matrix
from protocol.grid import OccupancyGrid
from protocol.mapfile import read_map

__all__ = ["eight_robots_section", "real_sets_section", "rotated"]

CFG = MergeConfig()
MAPS = SHARED / "maps"
UNGROUNDED = {
    "isr_small gmapping 1-3": [f"mrgs_isr_multirobot/isr_small_gmapping_{k}" for k in (1, 2, 3)],
    "isr_small karto 1-3": [f"mrgs_isr_multirobot/isr_small_karto_{k}" for k in (1, 2, 3)],
    "intel inner/outer": ["mrgs_isr_multirobot/intel_inner", "mrgs_isr_multirobot/intel_outer"],
    "arena gmapping 1/2": [f"mrgs_isr_multirobot/arena_gmapping_{k}" for k in (1, 2)],
    "LongCorridor 1/2": [f"carpin_mapmerge_data/LongCorridor{k}" for k in (1, 2)],
    "LongRun 6/7": [f"carpin_mapmerge_data/LongRun{k}" for k in (6, 7)],
    "mapa 1/2": [f"carpin_mapmerge_data/mapa{k}" for k in (1, 2)],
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


def _ap_hill(seed: int) -> dict[str, Any]:
    carpin = MAPS / "carpin_mapmerge_data"
    robots = [read_map(carpin / f"robot{i}_cast.yaml") for i in range(4)]
    rng = np.random.default_rng(seed)
    ours = {"pairs": 0, "success": 0, "false_accepts": 0, "declined": 0}
    seed_m = {"pairs": 0, "success": 0, "false_accepts": 0, "declined": 0}
    rot_errs: list[float] = []
    with Progress(18, "ap_hill") as bar:
        for i, j in itertools.combinations(range(4), 2):
            a, b = robots[i], robots[j]
            pa = prepare(from_occupancy(a), a.resolution, CFG)
            pb = prepare(from_occupancy(b), a.resolution, CFG)
            h = refine(pa, pb, to_pixels(pa, pb, Rigid2()), CFG, from_factor=8)
            gt = rigid_from_matrix(pa.to_map @ h @ np.linalg.inv(pb.to_map))
            for _ in range(3):
                bar.update(1)
                b2, t_b_b2 = rotated(b, float(rng.uniform(0, 2 * math.pi)))
                truth = gt @ t_b_b2
                pb2 = prepare(from_occupancy(b2), a.resolution, CFG)
                res = estimate_pair(pa, pb2, CFG)
                est = None if res.best is None else res.best.transform.matrix()
                for tally, m in ((ours, est), (seed_m, seed_method(a, b2))):
                    tally["pairs"] += 1
                    if m is None:
                        tally["declined"] += 1
                        continue
                    rot, cells = errors(m, truth, a, b2)
                    good = rot < ROT_TOL_DEG and cells < 2.0
                    tally["success" if good else "false_accepts"] += 1
                    if good and m is est:
                        rot_errs.append(rot)
    ours["median_rot_err_deg"] = round(float(np.median(rot_errs)), 3) if rot_errs else None
    note = (
        "6 real pairs x 3 rotations; ground truth = the engine's own refinement from identity"
        " (not independent of the engine)"
    )
    return {"ours": ours, "seed": seed_m, "note": note}


def _ungrounded() -> dict[str, Any]:
    """Real maps of one place without ground truth: merged or not, and cycle closure."""
    out: dict[str, Any] = {}
    for name, stems in UNGROUNDED.items():
        grids = [read_map(MAPS / f"{s}.yaml") for s in stems]
        ts: dict[tuple[int, int], Rigid2] = {}
        pairs: dict[str, Any] = {}
        for i, j in itertools.combinations(range(len(grids)), 2):
            a, b = grids[i], grids[j]
            pa = prepare(from_occupancy(a), a.resolution, CFG)
            pb = prepare(from_occupancy(b), a.resolution, CFG)
            t0 = time.thread_time()
            r = estimate_pair(pa, pb, CFG)
            ms = round(1000 * (time.thread_time() - t0), 1)
            key = f"{i + 1}<-{j + 1}"
            if r.best is None:
                pairs[key] = {"accepted": False, "reason": r.reason, "cpu_ms": ms}
                continue
            ts[(i, j)] = r.best.transform
            v = r.best.verification
            pairs[key] = {
                "accepted": True,
                "theta_deg": round(math.degrees(r.best.transform.theta), 2),
                "score": round(v.score, 3),
                "agreeing_wall_cells": round(v.support),
                "method": r.best.method,
                "cpu_ms": ms,
            }
        row: dict[str, Any] = {"pairs": pairs}
        if len(grids) == 3 and len(ts) == 3:
            loop = ts[(0, 1)] @ ts[(1, 2)] @ ts[(0, 2)].inverse()
            row["cycle_closure"] = {
                "rot_deg": round(math.degrees(abs(loop.theta)), 3),
                "trans_cells": round(math.hypot(loop.x, loop.y) / grids[0].resolution, 2),
            }
        out[name] = row
    return out


def real_sets_section(seed: int) -> dict[str, Any]:
    return {"ap_hill_robot0-3": _ap_hill(seed), **_ungrounded()}


def eight_robots_section(seed: int) -> dict[str, Any]:
    src = read_map(MAPS / "willow_garage" / "willow-full-0.05.yaml")
    views = cut_views(src, 8, np.random.default_rng(seed))
    eng = MergeEngine(reference="r0")
    c0, w0 = time.thread_time(), time.perf_counter()
    for i, (g, _) in enumerate(views):
        eng.update(f"r{i}", from_occupancy(g))
    pl = eng.solve()
    cpu, wall = time.thread_time() - c0, time.perf_counter() - w0
    t_s_0 = views[0][1]
    ok = 0
    for i, (g, t_s_i) in enumerate(views):
        p = pl[f"r{i}"]
        if p.transform is None:
            continue
        truth = t_s_0.inverse() @ t_s_i
        rot, cells = errors(p.transform.matrix(), truth, views[0][0], g)
        ok += rot < ROT_TOL_DEG and cells < 2.0
    c1 = time.thread_time()
    eng.update("r3", from_occupancy(views[3][0]))
    eng.solve()
    return {
        "robots": 8,
        "placed": sum(p.placed for p in pl.values()),
        "placed_correctly": ok,
        "cpu_seconds_all": round(cpu, 2),
        "wall_seconds_all": round(wall, 2),
        "cpu_seconds_one_robot_update": round(time.thread_time() - c1, 2),
        "sizes": [f"{g.width}x{g.height}" for g, _ in views],
    }
