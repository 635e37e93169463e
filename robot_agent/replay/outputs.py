"""What ``fleetmap slam`` writes: the map (map_server PGM + YAML, PNG), the trajectory
(CSV and a PNG of the map with the path drawn) and a JSON summary."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from protocol.grid import OccupancyGrid, classify
from protocol.mapfile import grid_to_image, write_map, write_png
from protocol.persist import atomic_write_bytes
from robot_agent.replay.runner import Mapper, Replay
from robot_agent.slam.evaluation import align

__all__ = ["cropped_grid", "replayed_grid", "trajectory_image", "write_outputs"]

PATH_BGR = (200, 60, 0)  # the estimated path: blue
TRUTH_BGR = (0, 160, 0)  # ground truth (aligned): green


def cropped_grid(
    data: NDArray[np.int8], resolution: float, origin: tuple[float, float], margin: float = 1.0
) -> OccupancyGrid:
    """The known part of the map plus ``margin`` metres (the SLAM's grid grows in big
    steps, so most of it is unknown)."""
    known = np.nonzero(data >= 0)
    if known[0].size == 0:
        return OccupancyGrid(data, resolution, origin[0], origin[1])
    m = math.ceil(margin / resolution)
    r0 = max(int(known[0].min()) - m, 0)
    r1 = min(int(known[0].max()) + m + 1, data.shape[0])
    c0 = max(int(known[1].min()) - m, 0)
    c1 = min(int(known[1].max()) + m + 1, data.shape[1])
    return OccupancyGrid(
        np.ascontiguousarray(data[r0:r1, c0:c1]),
        resolution,
        origin[0] + c0 * resolution,
        origin[1] + r0 * resolution,
    )


def _pixels(grid: OccupancyGrid, xy: NDArray[np.float64], scale: int) -> NDArray[np.int32]:
    col = (xy[:, 0] - grid.origin_x) / grid.resolution
    row = grid.height - (xy[:, 1] - grid.origin_y) / grid.resolution  # image rows go down
    return np.round(np.stack((col, row), axis=1) * scale).astype(np.int32)


def trajectory_image(grid: OccupancyGrid, replay: Replay) -> NDArray[np.uint8]:
    """The map in grey with the estimated path (and the aligned ground truth) drawn."""
    grey: NDArray[np.uint8] = grid_to_image(grid)
    scale = max(1, min(4, 1200 // max(grid.width, grid.height, 1)))
    if scale > 1:
        grey = np.asarray(
            cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST),
            dtype=np.uint8,
        )
    img = np.asarray(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    traj = replay.trajectory
    est, true = replay.truth_pairs()
    thick = max(1, scale)
    if len(true) >= 2:
        aligned_truth = align(true, est)  # truth in the map frame
        cv2.polylines(
            img, [_pixels(grid, aligned_truth[:, :2], scale)], False, TRUTH_BGR, thick, cv2.LINE_AA
        )
    if len(traj):
        pts = _pixels(grid, traj[:, :2], scale)
        cv2.polylines(img, [pts], False, PATH_BGR, thick, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in pts[0]), 3 * thick + 2, (0, 170, 0), -1)
        cv2.circle(img, tuple(int(v) for v in pts[-1]), 3 * thick + 2, (0, 0, 220), -1)
    return img


def write_trajectory_csv(path: Path, replay: Replay) -> None:
    lines = ["t,x,y,theta"]
    for t, (x, y, th) in zip(replay.stamps, replay.poses, strict=True):
        lines.append(f"{t:.6f},{x:.6f},{y:.6f},{th:.6f}")
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())


def replayed_grid(slam: Mapper) -> OccupancyGrid:
    """The SLAM's map classified as the robot publishes it (:func:`protocol.grid.classify`),
    cropped to its known part."""
    data, res, origin = slam.occupancy()
    return cropped_grid(classify(data), res, origin)


def write_outputs(out: Path, replay: Replay, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write every output into ``out``; returns the summary (also in summary.json)."""
    out.mkdir(parents=True, exist_ok=True)
    grid = replayed_grid(replay.slam)
    write_map(out / "map.yaml", grid, png=True)
    write_trajectory_csv(out / "trajectory.csv", replay)
    write_png(out / "trajectory.png", trajectory_image(grid, replay))
    summary = dict(extra or {})
    summary.update(replay.summary())
    summary["map"] = {
        "width": grid.width,
        "height": grid.height,
        "resolution": grid.resolution,
        "origin": [round(grid.origin_x, 6), round(grid.origin_y, 6)],
    }
    atomic_write_bytes(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    return summary
