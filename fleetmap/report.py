"""Scoring a simulated fleet against the simulator's ground truth: ATE per robot, merge
transform errors, and the printed table of ``fleetmap demo``."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol import se2
from protocol.messages import Transform
from robot_agent.slam.evaluation import ate_rms as slam_ate

__all__ = [
    "RobotTruth",
    "ate_aligned_rms",
    "ate_rms",
    "merge_error",
    "read_truth",
    "render_report",
]


@dataclass(frozen=True, eq=False)
class RobotTruth:
    """A robot's start pose (the world pose of its map frame), and per scan its true world
    pose and its estimated pose in its own map frame."""

    start: tuple[float, float, float]
    t: NDArray[np.float64]
    true: NDArray[np.float64]  # N x 3
    est: NDArray[np.float64]  # N x 3


def read_truth(path: Path) -> RobotTruth:
    """Read the CSV a simulated robot agent writes (``[sim] truth_file``)."""
    lines = path.read_text().splitlines()
    if not lines or not lines[0].startswith("# robot") or " start " not in lines[0]:
        raise ValueError(f"{path}:1: expected '# robot <id> start x y theta'")
    sx, sy, sth = (float(v) for v in lines[0].split(" start ", 1)[1].split())
    rows = []
    for n, line in enumerate(lines[2:], 3):
        parts = line.split(",")
        if len(parts) != 7:
            raise ValueError(f"{path}:{n}: expected 7 columns, got {len(parts)}")
        rows.append([float(v) for v in parts])
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    return RobotTruth((sx, sy, sth), a[:, 0], a[:, 1:4], a[:, 4:7])


def ate_rms(tr: RobotTruth) -> float:
    """Absolute trajectory error (RMS of position error, m) of the estimate placed in the
    world by the robot's true start pose: no fitted alignment, so drift counts fully."""
    if len(tr.t) == 0:
        return math.nan
    est_world = se2.compose_many(tr.start, tr.est)
    d = est_world[:, :2] - tr.true[:, :2]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def ate_aligned_rms(tr: RobotTruth) -> float:
    """ATE (m) after the least-squares SE(2) alignment of the estimated to the true
    trajectory (Horn's method, as the TUM benchmark defines ATE): the map's own shape, with
    a slow rotation of its frame taken out."""
    if len(tr.t) < 2:
        return math.nan
    return float(slam_ate(se2.compose_many(tr.start, tr.est), tr.true))


def merge_error(tf: Transform, ref: RobotTruth, robot: RobotTruth) -> tuple[float, float]:
    """(rotation error in degrees, translation error in m) of a published transform (robot
    map frame -> reference map frame) against the truth inv(start_ref) * start_robot."""
    tx, ty, tth = se2.relative(ref.start, robot.start)
    rot = math.degrees(abs(se2.wrap(tf.theta - tth)))
    return rot, math.hypot(tf.x - tx, tf.y - ty)


def render_report(r: dict[str, Any]) -> str:
    rows = [
        f"{'robot':<6} {'scans':>6} {'ATE m':>7} {'aligned':>7} {'placed':>7} {'after s':>8} "
        f"{'rot err':>8} {'pos err m':>9} {'map B/s':>8} {'all B/s':>8}"
    ]
    for e in r["robots"]:

        def f(v: Any, fmt: str) -> str:
            return "-" if v is None else fmt % v

        rows.append(
            f"{e['robot']:<6} {e['scans']:>6} {f(e['ate_rms_m'], '%.3f'):>7} "
            f"{f(e.get('ate_aligned_m'), '%.3f'):>7} "
            f"{'yes' if e['placed'] else 'no':>7} {f(e['placed_after_s'], '%.1f'):>8} "
            f"{f(e.get('transform_error_deg'), '%.2f°'):>8} "
            f"{f(e.get('transform_error_m'), '%.3f'):>9} "
            f"{e['map_bytes_per_s']:>8.0f} {e['total_bytes_per_s']:>8.0f}"
        )
    rows.append(
        f"merged: {'yes' if r['merged'] else 'NO'}; all placed after: "
        f"{r['all_placed_after_s'] if r['all_placed_after_s'] is not None else '-'} s; "
        f"robot -> global map latency median {r['latency_ms_median']} ms "
        f"(p95 {r['latency_ms_p95']}); merge {r['merge_ms']} ms; {r['duration_s']} s mapped"
    )
    restored = r.get("server_restored") or {}
    if "resumed" in r:
        rows.append(
            ("resumed from the previous run's state" if r["resumed"] else "started empty")
            + f"; the merge server restored {restored.get('robot_maps', '-')} robot maps and"
            f" {restored.get('placements', '-')} placements"
        )
    procs = r.get("processes", {})
    if procs:
        rows.append(
            "cpu % of one core / peak MB: "
            + ", ".join(f"{k} {v['cpu_pct']}% / {v['peak_rss_mb']:.0f}" for k, v in procs.items())
        )
    return "\n".join(rows)
