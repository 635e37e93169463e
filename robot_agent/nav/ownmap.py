"""The robot's own occupancy grid as a :class:`~robot_agent.nav.space.FreeSpace`: what the
planner needs to plan on the SLAM's map (its map frame) instead of the simulator's truth.

Cells of at most ``free_max`` percent are free (45: one observation as free is enough, the
SLAM inserts a scan only after the robot moved); of at least ``occupied_min`` percent, walls;
everything else (``-1`` and the uncertain middle) is unknown. The planner keeps
``robot_radius + margin`` from walls; unknown space counts as an obstacle ``unknown_slack``
metres further away than it is (a frontier's edge may hide a wall, but goals have to be
reachable up to it). Row 0 is the bottom row, as in :mod:`protocol.grid`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["OwnMap"]

FloatArray = NDArray[np.float64]


def _distance(blocked: NDArray[np.bool_]) -> NDArray[np.float32]:
    """Distance in cells from every cell centre to the nearest ``blocked`` centre (the
    border of the grid does not count: the map ends, the world need not)."""
    if not blocked.any():
        return np.full(blocked.shape, np.float32(1e6), dtype=np.float32)
    src = np.where(blocked, 0, 255).astype(np.uint8)
    return np.asarray(
        cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE), dtype=np.float32
    )


class OwnMap:
    def __init__(
        self,
        data: NDArray[np.int8],
        resolution: float,
        origin: tuple[float, float],
        *,
        free_max: int = 45,
        occupied_min: int = 65,
        unknown_slack: float = 0.1,
        name: str = "own map",
    ) -> None:
        d = np.asarray(data)
        if d.ndim != 2 or d.size == 0:
            raise ValueError(f"{name}: an occupancy grid must be a non-empty 2-D array")
        if not resolution > 0:
            raise ValueError(f"{name}: resolution must be > 0, got {resolution}")
        self._name = name
        self._res = float(resolution)
        self.origin = (float(origin[0]), float(origin[1]))
        self.data = d
        self._free = (d >= 0) & (d <= free_max)
        self.occupied = d >= occupied_min
        self.unknown = ~self._free & ~self.occupied
        d_occ = _distance(self.occupied)
        d_unk = _distance(self.unknown) + np.float32(unknown_slack / self._res)
        self._clear = np.minimum(d_occ, d_unk) * np.float32(self._res)

    @property
    def name(self) -> str:
        return self._name

    @property
    def resolution(self) -> float:
        return self._res

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.data.shape[0]), int(self.data.shape[1]))

    @property
    def free(self) -> NDArray[np.bool_]:
        return self._free

    def bounds(self) -> tuple[float, float, float, float]:
        h, w = self.shape
        x0, y0 = self.origin
        return x0, y0, x0 + w * self._res, y0 + h * self._res

    def cell_index(
        self, x: FloatArray | float, y: FloatArray | float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        xs = np.asarray(x, dtype=np.float64)
        ys = np.asarray(y, dtype=np.float64)
        col = np.floor((xs - self.origin[0]) / self._res).astype(np.int64)
        row = np.floor((ys - self.origin[1]) / self._res).astype(np.int64)
        h, w = self.shape
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        return np.clip(row, 0, h - 1), np.clip(col, 0, w - 1), inside

    def is_free(self, x: FloatArray | float, y: FloatArray | float) -> NDArray[np.bool_]:
        row, col, inside = self.cell_index(x, y)
        return np.asarray(inside & self._free[row, col], dtype=bool)

    def clearance(self, x: FloatArray | float, y: FloatArray | float) -> FloatArray:
        row, col, inside = self.cell_index(x, y)
        return np.where(inside, self._clear[row, col].astype(np.float64), 0.0)

    def cell_centre(self, row: int, col: int) -> tuple[float, float]:
        return (
            self.origin[0] + (col + 0.5) * self._res,
            self.origin[1] + (row + 0.5) * self._res,
        )

    def frontier(self) -> NDArray[np.bool_]:
        """Free cells with an unknown 4-neighbour: where the known map ends."""
        u = np.pad(self.unknown, 1, constant_values=False)
        near = u[:-2, 1:-1] | u[2:, 1:-1] | u[1:-1, :-2] | u[1:-1, 2:]
        return np.asarray(self._free & near, dtype=bool)

    def known_area(self) -> float:
        return float(np.count_nonzero(~self.unknown)) * self._res * self._res

    def distance_to(self, x: float, y: float) -> float:
        """Metres from a point to the nearest cell ever seen occupied (inf: none)."""
        if not self.occupied.any():
            return math.inf
        rows, cols = np.nonzero(self.occupied)
        cx = self.origin[0] + (cols + 0.5) * self._res
        cy = self.origin[1] + (rows + 0.5) * self._res
        return float(np.min(np.hypot(cx - x, cy - y)))
