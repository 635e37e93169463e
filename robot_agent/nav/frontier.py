"""Frontiers of the robot's own map: clusters of free cells next to unknown space.

8-connected clusters of frontier cells (Yamauchi 1997) with at least ``min_cells`` cells;
each is represented by its cell nearest to the cluster's centroid (a point on the frontier
itself, so a goal there is at the edge of the known map, never inside a room's corner
that the centroid of an L-shaped frontier would fall into).

A frontier that borders only small enclosed pockets of unknown space (a hole the lidar left
behind a chair leg, inside space already mapped all around) is not one: going there reveals
next to nothing, and chasing such holes kept a robot "exploring" a finished building. With
``min_unknown`` (m^2), a cluster counts only when one unknown region (4-connected) it
borders is at least that large or reaches the edge of the grid (the map ends there, the
world need not).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robot_agent.nav.ownmap import OwnMap

__all__ = ["Frontier", "find_frontiers"]


@dataclass(frozen=True)
class Frontier:
    x: float  # m, map frame: the cluster's cell nearest its centroid
    y: float
    cells: int
    length: float  # m, cells times resolution


def _pocket_free(
    own: OwnMap, labels: NDArray[np.int32], n: int, min_cells: float
) -> NDArray[np.bool_]:
    """Per frontier label: does it border an unknown region of at least ``min_cells`` cells
    (or one that touches the grid's edge)?"""
    _, unk_any, ustats, _ = cv2.connectedComponentsWithStats(
        own.unknown.astype(np.uint8), connectivity=4
    )
    unk = np.asarray(unk_any, dtype=np.int32)
    size = ustats[:, cv2.CC_STAT_AREA].astype(np.float64)
    x, y = ustats[:, cv2.CC_STAT_LEFT], ustats[:, cv2.CC_STAT_TOP]
    w, h = ustats[:, cv2.CC_STAT_WIDTH], ustats[:, cv2.CC_STAT_HEIGHT]
    rows, cols = unk.shape
    size[(x == 0) | (y == 0) | (x + w == cols) | (y + h == rows)] = np.inf
    size[0] = 0.0  # label 0: not unknown
    best = np.zeros(n, dtype=np.float64)
    pu = np.pad(unk, 1, constant_values=0)
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        nb = pu[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols]
        sel = labels > 0
        np.maximum.at(best, labels[sel], size[nb[sel]])
    return np.asarray(best >= min_cells, dtype=np.bool_)


def find_frontiers(own: OwnMap, min_cells: int = 5, min_unknown: float = 0.0) -> list[Frontier]:
    """The frontier clusters of ``own``, largest first (see the module docstring for
    ``min_unknown``, m^2)."""
    mask = own.frontier().astype(np.uint8)
    if not mask.any():
        return []
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    open_ = np.ones(n, dtype=np.bool_)
    if min_unknown > 0.0:
        lab = np.asarray(labels, dtype=np.int32)
        open_ = _pocket_free(own, lab, n, min_unknown / (own.resolution * own.resolution))
    out: list[Frontier] = []
    for k in range(1, n):
        cells = int(stats[k, cv2.CC_STAT_AREA])
        if cells < min_cells or not open_[k]:
            continue
        rows, cols = np.nonzero(labels == k)
        cx, cy = centroids[k]
        i = int(np.argmin((cols - cx) ** 2 + (rows - cy) ** 2))
        x, y = own.cell_centre(int(rows[i]), int(cols[i]))
        out.append(Frontier(x, y, cells, cells * own.resolution))
    out.sort(key=lambda f: -f.cells)
    return out
