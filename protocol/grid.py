"""The occupancy grid both daemons exchange, in ROS ``map_server`` conventions.

``data[row, col]`` is the cell whose lower-left corner is at
``origin + (col * resolution, row * resolution)`` in the map frame (row 0 is the bottom row,
as in ``nav_msgs/OccupancyGrid``; images are flipped on the way to and from disk).
Values: ``-1`` unknown, ``0..100`` occupancy probability in percent. A probability of at
most :data:`FREE_MAX` is free, of at least :data:`OCCUPIED_MIN` occupied (:func:`classify`):
every map the project publishes, writes, merges or simulates draws the line there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import transform_points

__all__ = ["FREE", "FREE_MAX", "OCCUPIED", "OCCUPIED_MIN", "UNKNOWN", "OccupancyGrid", "classify"]

UNKNOWN = -1
FREE = 0
OCCUPIED = 100
FREE_MAX = 25  # percent: a cell this likely occupied or less is free
OCCUPIED_MIN = 65  # percent: a cell this likely occupied or more is occupied


def classify(probabilities: NDArray[np.int8]) -> NDArray[np.int8]:
    """Occupancy probabilities (-1 unknown, 0..100) -> trinary cells: :data:`FREE` at most
    :data:`FREE_MAX`, :data:`OCCUPIED` at least :data:`OCCUPIED_MIN`, else :data:`UNKNOWN`."""
    p = np.asarray(probabilities)
    out = np.full(p.shape, UNKNOWN, dtype=np.int8)
    out[(p >= 0) & (p <= FREE_MAX)] = FREE
    out[p >= OCCUPIED_MIN] = OCCUPIED
    return out


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """An immutable-by-convention occupancy grid: int8 cells plus resolution and origin."""

    data: NDArray[np.int8]
    resolution: float
    origin_x: float = 0.0
    origin_y: float = 0.0
    origin_yaw: float = 0.0

    def __post_init__(self) -> None:
        d = self.data
        if not isinstance(d, np.ndarray) or d.ndim != 2 or d.dtype != np.int8:
            raise ValueError("OccupancyGrid.data must be a 2-D numpy int8 array")
        if d.size and (int(d.min()) < -1 or int(d.max()) > 100):
            raise ValueError("OccupancyGrid.data values must be -1 (unknown) or 0..100")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"OccupancyGrid.resolution must be > 0, got {self.resolution}")
        for name in ("origin_x", "origin_y", "origin_yaw"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"OccupancyGrid.{name} must be finite")

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        return int(self.data.shape[0])

    @classmethod
    def unknown(
        cls,
        width: int,
        height: int,
        resolution: float,
        origin_x: float = 0.0,
        origin_y: float = 0.0,
        origin_yaw: float = 0.0,
    ) -> OccupancyGrid:
        data = np.full((height, width), UNKNOWN, dtype=np.int8)
        return cls(data, resolution, origin_x, origin_y, origin_yaw)

    def same_geometry(self, other: OccupancyGrid) -> bool:
        return (
            self.data.shape == other.data.shape
            and self.resolution == other.resolution
            and self.origin_x == other.origin_x
            and self.origin_y == other.origin_y
            and self.origin_yaw == other.origin_yaw
        )

    def equals(self, other: OccupancyGrid) -> bool:
        """Same geometry and exactly the same cells."""
        return self.same_geometry(other) and bool(np.array_equal(self.data, other.data))

    def world_to_cell(
        self, x: NDArray[np.float64] | float, y: NDArray[np.float64] | float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Map-frame metres -> (col, row) indices (may be outside the grid)."""
        c, s = math.cos(self.origin_yaw), math.sin(self.origin_yaw)
        dx = np.asarray(x, dtype=np.float64) - self.origin_x
        dy = np.asarray(y, dtype=np.float64) - self.origin_y
        u = (c * dx + s * dy) / self.resolution
        v = (-s * dx + c * dy) / self.resolution
        return np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)

    def cell_to_world(
        self, col: NDArray[np.int64] | int, row: NDArray[np.int64] | int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(col, row) -> map-frame metres of the cell centre."""
        u = (np.asarray(col, dtype=np.float64) + 0.5) * self.resolution
        v = (np.asarray(row, dtype=np.float64) + 0.5) * self.resolution
        return transform_points((self.origin_x, self.origin_y, self.origin_yaw), u, v)

    def placed_into(
        self, width: int, height: int, col_offset: int, row_offset: int
    ) -> NDArray[np.int8]:
        """This grid's cells copied into a ``height x width`` unknown array, shifted so that
        cell (0, 0) lands on (col_offset, row_offset). Cells falling outside are cropped."""
        out = np.full((height, width), UNKNOWN, dtype=np.int8)
        src_r0, dst_r0 = max(0, -row_offset), max(0, row_offset)
        src_c0, dst_c0 = max(0, -col_offset), max(0, col_offset)
        rows = min(self.height - src_r0, height - dst_r0)
        cols = min(self.width - src_c0, width - dst_c0)
        if rows > 0 and cols > 0:
            out[dst_r0 : dst_r0 + rows, dst_c0 : dst_c0 + cols] = self.data[
                src_r0 : src_r0 + rows, src_c0 : src_c0 + cols
            ]
        return out

    def offset_in(self, other: OccupancyGrid) -> tuple[int, int] | None:
        """Integer (col, row) offset at which this grid's cell (0, 0) sits in ``other``'s
        geometry, or ``None`` when the two are not aligned on a common cell lattice."""
        if self.resolution != other.resolution or self.origin_yaw != other.origin_yaw:
            return None
        c, s = math.cos(other.origin_yaw), math.sin(other.origin_yaw)
        dx, dy = self.origin_x - other.origin_x, self.origin_y - other.origin_y
        u = (c * dx + s * dy) / other.resolution
        v = (-s * dx + c * dy) / other.resolution
        cu, cv = round(u), round(v)
        if abs(u - cu) > 1e-3 or abs(v - cv) > 1e-3:
            return None
        return int(cu), int(cv)
