"""Frontiers of the robot's own map: clusters of free cells next to unknown space.

8-connected clusters of frontier cells (Yamauchi 1997) with at least ``min_cells`` cells;
each is represented by its cell nearest to the cluster's centroid (a point on the frontier
itself, so a goal there is at the edge of the known map, never inside a room's corner
that the centroid of an L-shaped frontier would fall into).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from robot_agent.nav.ownmap import OwnMap

__all__ = ["Frontier", "find_frontiers"]


@dataclass(frozen=True)
class Frontier:
    x: float  # m, map frame: the cluster's cell nearest its centroid
    y: float
    cells: int
    length: float  # m, cells times resolution


def find_frontiers(own: OwnMap, min_cells: int = 5) -> list[Frontier]:
    """The frontier clusters of ``own``, largest first."""
    mask = own.frontier().astype(np.uint8)
    if not mask.any():
        return []
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out: list[Frontier] = []
    for k in range(1, n):
        cells = int(stats[k, cv2.CC_STAT_AREA])
        if cells < min_cells:
            continue
        rows, cols = np.nonzero(labels == k)
        cx, cy = centroids[k]
        i = int(np.argmin((cols - cx) ** 2 + (rows - cy) ** 2))
        x, y = own.cell_centre(int(rows[i]), int(cols[i]))
        out.append(Frontier(x, y, cells, cells * own.resolution))
    out.sort(key=lambda f: -f.cells)
    return out
