"""Pictures people look at: the global map with each robot's trajectory in its own colour."""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np
from numpy.typing import NDArray

from protocol.grid import OccupancyGrid
from protocol.mapfile import grid_to_image
from protocol.se2 import compose

__all__ = ["PALETTE", "crop_known", "render_paths"]

# BGR, distinguishable and printable
PALETTE = [
    (200, 80, 0),
    (0, 140, 255),
    (60, 170, 40),
    (180, 40, 200),
    (30, 30, 220),
    (150, 150, 0),
    (0, 200, 200),
    (120, 70, 140),
]


def crop_known(grid: OccupancyGrid, margin_cells: int = 20) -> OccupancyGrid:
    """The part of ``grid`` that holds known cells, plus a margin (the whole grid if none)."""
    rows, cols = np.nonzero(grid.data >= 0)
    if rows.size == 0:
        return grid
    r0, r1 = (
        max(0, int(rows.min()) - margin_cells),
        min(grid.height, int(rows.max()) + 1 + margin_cells),
    )
    c0, c1 = (
        max(0, int(cols.min()) - margin_cells),
        min(grid.width, int(cols.max()) + 1 + margin_cells),
    )
    x, y, _ = compose(
        (grid.origin_x, grid.origin_y, grid.origin_yaw),
        (c0 * grid.resolution, r0 * grid.resolution, 0.0),
    )
    return OccupancyGrid(
        np.ascontiguousarray(grid.data[r0:r1, c0:c1]), grid.resolution, x, y, grid.origin_yaw
    )


def render_paths(
    grid: OccupancyGrid, paths: Mapping[str, NDArray[np.float64]], scale: int = 2
) -> NDArray[np.uint8]:
    """A BGR image of ``grid`` (trinary greys) with each ``paths[robot]`` (N x 2 metres in
    the grid's map frame) drawn as a coloured line, its start as a circle and its end as a
    filled dot, and a legend."""
    grid = crop_known(grid, margin_cells=round(1.0 / grid.resolution))
    grey = grid_to_image(grid)
    img = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    if scale > 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    h = grid.height
    for i, (rid, pts) in enumerate(sorted(paths.items())):
        color = PALETTE[i % len(PALETTE)]
        if len(pts) == 0:
            continue
        cols, rows = grid.world_to_cell(pts[:, 0], pts[:, 1])
        px = np.stack([(cols + 0.5) * scale, (h - 1 - rows + 0.5) * scale], axis=1)
        poly = np.round(px).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [poly], False, color, max(1, scale // 2), cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in poly[0, 0]), 3 * scale, color, 1, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in poly[-1, 0]), 2 * scale, color, -1, cv2.LINE_AA)
        y = 14 + 16 * i
        cv2.rectangle(img, (6, y - 9), (16, y + 1), color, -1)
        cv2.putText(img, rid, (20, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return np.asarray(img, dtype=np.uint8)
