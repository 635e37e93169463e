"""Coverage over time of a simulated fleet, from the truth files its robots wrote: what the
lidars saw of the true world (ray-cast from the true poses) over the world's free space the
fleet can see from where it can drive. Written after a demo as CSV and PNG; the robots
themselves never read any of this."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np

from fleetmap.report import RobotTruth
from robot_agent.errors import PlanningError
from robot_agent.nav.coverage import CoverageMap
from robot_agent.nav.planner import GridPlanner
from robot_agent.sim.raycast import RayCaster
from robot_agent.sim.world import World

__all__ = ["coverage_over_time", "write_coverage"]

SENSOR_RANGE = 12.0  # m, the simulated A1's range


def _observable(world: World, caster: RayCaster, starts: list[tuple[float, float]]) -> np.ndarray:
    planner = GridPlanner(world, 0.15, margin=0.05)
    labels = set()
    for s in starts:
        try:
            labels.add(int(planner.labels[planner.snap(*s, "start")]))
        except PlanningError:  # a start off the open space: it adds nothing
            continue
    reach = np.isin(planner.labels, list(labels)) & planner.open
    gx, gy = planner.centres()
    sub = np.zeros_like(reach)
    k = max(1, round(0.5 / planner.cell))
    sub[::k, ::k] = True
    cov = CoverageMap(world, caster, SENSOR_RANGE, 120)
    cov.observe(gx[reach & sub], gy[reach & sub])
    return np.asarray(cov.seen & world.free)


def coverage_over_time(
    world: World, truths: dict[str, RobotTruth], step: float = 2.0
) -> list[tuple[float, float]]:
    """(seconds since the first scan, covered share of the observable free space)."""
    caster = RayCaster(world)
    runs = [tr for tr in truths.values() if len(tr.t)]
    if not runs:
        return []
    denom = _observable(world, caster, [(tr.start[0], tr.start[1]) for tr in runs])
    n = max(int(denom.sum()), 1)
    t0 = min(float(tr.t[0]) for tr in runs)
    t1 = max(float(tr.t[-1]) for tr in runs)
    cov = CoverageMap(world, caster, SENSOR_RANGE, 120)
    out = []
    done = dict.fromkeys(range(len(runs)), 0)
    for t in np.arange(t0, t1 + step, step):
        for i, tr in enumerate(runs):
            j = int(np.searchsorted(tr.t, t, side="right"))
            if j > done[i]:
                cov.observe(tr.true[done[i] : j, 0], tr.true[done[i] : j, 1])
                done[i] = j
        out.append((float(t - t0), float(np.count_nonzero(cov.seen & denom)) / n))
    return out


def write_coverage(curve: list[tuple[float, float]], out: Path) -> list[Path]:
    """coverage.csv and coverage.png in ``out``."""
    csv_path, png_path = out / "coverage.csv", out / "coverage.png"
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "coverage"])
        w.writerows((f"{t:.1f}", f"{c:.4f}") for t, c in curve)
    h, wd, m = 300, 520, 40
    img = np.full((h, wd, 3), 255, dtype=np.uint8)
    cv2.rectangle(img, (m, m // 2), (wd - m // 2, h - m), (0, 0, 0), 1)
    if curve:
        tmax = max(curve[-1][0], 1.0)
        pts = np.array(
            [(m + t / tmax * (wd - 1.5 * m), (h - m) - c * (h - 1.5 * m)) for t, c in curve],
            dtype=np.int32,
        )
        cv2.polylines(img, [pts], False, (200, 80, 0), 2, cv2.LINE_AA)
        label = f"coverage {curve[-1][1]:.0%} after {tmax:.0f} s (true poses, 12 m lidar)"
        cv2.putText(img, label, (m, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.imwrite(str(png_path), img)
    return [csv_path, png_path]
