"""Frontiers of the global map and what a robot would see from them.

A frontier cell is a free cell (``0..free_max``, by default the project's
:data:`~protocol.grid.FREE_MAX`) with an unknown (neither free nor occupied) 4-neighbour;
8-connected clusters of at least ``min_cells`` cells are frontiers, each represented by its
cell nearest to the cluster's centroid. The information gain of a frontier is the unknown
area (m^2) a lidar of ``sensor_range`` would see from that point: ``beams`` rays cast on
the global map, each counting the unknown cells it crosses until it meets an occupied cell
(by default enough beams to be no more than ``BEAM_GAP`` apart at the end of the range).
Each frontier keeps *where* those cells are (``view``: the ``VIEW_CELL`` blocks of the grid
they fall in, coarse so that two thin fans of rays over the same room share blocks), so the
assignment can discount a frontier by what another robot's goal will already see from
there, rather than by a distance.

Grids follow :mod:`protocol.grid`: ``data[row, col]``, row 0 at the bottom, ``origin`` the
lower-left corner of cell (0, 0) in the fleet frame (no yaw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from protocol.grid import FREE_MAX, OCCUPIED_MIN

__all__ = [
    "BEAM_GAP",
    "MIN_GAIN",
    "VIEW_CELL",
    "Frontier",
    "find_frontiers",
    "information_gain",
    "seen_cells",
]

BEAM_GAP = 0.25  # m between neighbouring beams at the end of the range
VIEW_CELL = 0.5  # m, the blocks a frontier's view is counted in
# m^2 of unknown a frontier must reveal to be worth a trip: holes the lidar left in mapped
# space (a 0.3 m gap behind a chair leg) are frontiers too, and chasing them kept a finished
# bookstore "exploring" for minutes (chosen on bookstore tuning seed 1: 0.5 ended it at 139 s
# instead of 363 s, T90 / T99 unchanged; 1.5 dropped useful frontiers, T99 142 -> 197 s)
MIN_GAIN = 0.5


@dataclass(frozen=True)
class Frontier:
    x: float  # m, fleet frame
    y: float
    cells: int
    gain: float  # m^2 of unknown space visible from (x, y)
    # the VIEW_CELL blocks of the unknown cells seen from (x, y): sorted flat indices into
    # the grid of blocks (None: not known)
    view: NDArray[np.int64] | None = field(default=None, compare=False, repr=False)


def _classes(
    data: NDArray[np.int8], free_max: int, occupied_min: int
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    free = (data >= 0) & (data <= free_max)
    occ = data >= occupied_min
    return free, occ, ~free & ~occ


def information_gain(
    data: NDArray[np.int8],
    resolution: float,
    origin: tuple[float, float],
    x: float,
    y: float,
    *,
    sensor_range: float = 4.0,
    beams: int | None = None,
    occupied_min: int = OCCUPIED_MIN,
    free_max: int = FREE_MAX,
) -> float:
    """Unknown area (m^2) seen from (x, y): rays stop at occupied cells and the grid's edge."""
    _, occ, unknown = _classes(data, free_max, occupied_min)
    seen = seen_cells(occ, resolution, origin, x, y, sensor_range, beams)
    return float(np.count_nonzero(seen & unknown)) * resolution * resolution


def seen_cells(
    occ: NDArray[np.bool_],
    resolution: float,
    origin: tuple[float, float],
    x: float,
    y: float,
    sensor_range: float,
    beams: int | None,
) -> NDArray[np.bool_]:
    """The cells rays from (x, y) cross before an occupied cell or the grid's edge."""
    if beams is None:
        beams = max(72, math.ceil(2.0 * math.pi * sensor_range / BEAM_GAP))
    h, w = occ.shape
    step = 0.5
    n = int(sensor_range / resolution / step)
    s = np.arange(1, n + 1) * step
    a = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    cx = (x - origin[0]) / resolution
    cy = (y - origin[1]) / resolution
    cols = np.floor(cx + np.cos(a)[:, None] * s[None, :]).astype(np.int64)
    rows = np.floor(cy + np.sin(a)[:, None] * s[None, :]).astype(np.int64)
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    r, c = np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)
    blocked = occ[r, c] | ~inside
    alive = np.cumsum(blocked, axis=1) == 0
    seen = np.zeros((h, w), dtype=bool)
    seen[r[alive], c[alive]] = True
    return seen


def _blocks(mask: NDArray[np.bool_], k: int) -> NDArray[np.int64]:
    """Sorted flat indices of the k x k blocks of ``mask`` holding a True cell."""
    rows, cols = np.nonzero(mask)
    cw = -(-mask.shape[1] // k)
    return np.unique((rows // k) * cw + cols // k).astype(np.int64)


def find_frontiers(
    data: NDArray[np.int8],
    resolution: float,
    origin: tuple[float, float],
    *,
    min_cells: int = 6,
    sensor_range: float = 4.0,
    free_max: int = FREE_MAX,
    occupied_min: int = OCCUPIED_MIN,
) -> list[Frontier]:
    """The frontier clusters of a grid with their gains, largest gain first."""
    d = np.asarray(data)
    if d.ndim != 2 or d.size == 0:
        raise ValueError("find_frontiers needs a non-empty 2-D grid")
    free, occ, unknown = _classes(d, free_max, occupied_min)
    block = max(1, round(VIEW_CELL / resolution))
    u = np.pad(unknown, 1, constant_values=False)
    front = free & (u[:-2, 1:-1] | u[2:, 1:-1] | u[1:-1, :-2] | u[1:-1, 2:])
    if not front.any():
        return []
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(
        front.astype(np.uint8), connectivity=8
    )
    out = []
    for k in range(1, n):
        cells = int(stats[k, cv2.CC_STAT_AREA])
        if cells < min_cells:
            continue
        rows, cols = np.nonzero(labels == k)
        i = int(np.argmin((cols - centroids[k][0]) ** 2 + (rows - centroids[k][1]) ** 2))
        x = origin[0] + (int(cols[i]) + 0.5) * resolution
        y = origin[1] + (int(rows[i]) + 0.5) * resolution
        seen = seen_cells(occ, resolution, origin, x, y, sensor_range, None) & unknown
        gain = float(np.count_nonzero(seen)) * resolution * resolution
        out.append(Frontier(x, y, cells, gain, _blocks(seen, block)))
    out.sort(key=lambda f: -f.gain)
    return out
