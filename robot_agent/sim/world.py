"""A simulated world made from any ROS ``map_server`` map: occupied cells are walls.

Conventions follow :mod:`protocol.grid`: ``walls[row, col]`` is the cell whose lower-left
corner is ``origin + (col, row) * resolution`` (row 0 at the bottom); the map's yaw rotates
the cell lattice in the world frame. Positions are world-frame metres.

What the map's cells mean here:

* **walls**: cells at or above ``wall_threshold`` percent occupancy. Beams stop at them and
  the base collides with them.
* **free**: known-free cells (below ``free_threshold``). Automatic routes stay inside them.
* **unknown** cells (``-1``, or values in between) are parts of the building the map's
  author never saw. By default they are empty space: beams pass through them and the base
  may drive over them (as Stage does with such bitmaps), but routes never plan through them.
  ``unknown_is_wall=True`` turns them into walls instead.

Outside the grid there is nothing for beams to hit, and an invisible fence for the base.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from protocol.grid import FREE_MAX, OCCUPIED_MIN, OccupancyGrid
from protocol.mapfile import read_map
from protocol.se2 import transform_points
from robot_agent.errors import WorldError

__all__ = ["World"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class World:
    """Walls, free space and clearance of one map. Build with :meth:`from_map`,
    :meth:`from_grid` or :meth:`from_walls`; immutable and safe to share between robots."""

    grid: OccupancyGrid
    walls: NDArray[np.bool_]
    free: NDArray[np.bool_]
    name: str = "world"
    #: distance in cells from each cell's centre to the nearest wall cell's centre
    #: (the grid border counts as a wall here); 0 inside walls.
    wall_distance: NDArray[np.float32] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        shape = self.grid.data.shape
        if self.walls.shape != shape or self.free.shape != shape:
            raise WorldError(f"{self.name}: walls/free masks must have the grid's shape {shape}")
        if not self.free.any():
            raise WorldError(f"{self.name}: the map has no free cells to put a robot in")
        padded = np.zeros((shape[0] + 2, shape[1] + 2), dtype=np.uint8)
        padded[1:-1, 1:-1] = np.where(self.walls, 0, 255).astype(np.uint8)
        dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        object.__setattr__(self, "wall_distance", np.ascontiguousarray(dist[1:-1, 1:-1]))
        for a in (self.walls, self.free, self.wall_distance):
            a.setflags(write=False)

    # -- construction -----------------------------------------------------------------------

    @classmethod
    def from_map(
        cls,
        path: str | os.PathLike[str],
        *,
        wall_threshold: int = OCCUPIED_MIN,
        free_threshold: int = FREE_MAX,
        unknown_is_wall: bool = False,
    ) -> World:
        """Load a map_server YAML (PGM or PNG image); errors name the file (DecodeError)."""
        grid = read_map(path)
        return cls.from_grid(
            grid,
            wall_threshold=wall_threshold,
            free_threshold=free_threshold,
            unknown_is_wall=unknown_is_wall,
            name=Path(path).stem,
        )

    @classmethod
    def from_grid(
        cls,
        grid: OccupancyGrid,
        *,
        wall_threshold: int = OCCUPIED_MIN,
        free_threshold: int = FREE_MAX,
        unknown_is_wall: bool = False,
        name: str = "world",
    ) -> World:
        if not 0 <= free_threshold < wall_threshold <= 100:
            raise WorldError(
                f"{name}: need 0 <= free_threshold ({free_threshold}) < "
                f"wall_threshold ({wall_threshold}) <= 100"
            )
        d = grid.data
        known = d >= 0
        walls = known & (d >= wall_threshold)
        free = known & (d < free_threshold)
        if unknown_is_wall:
            walls = walls | ~(free | walls)
        return cls(grid, np.ascontiguousarray(walls), np.ascontiguousarray(free), name)

    @classmethod
    def from_walls(
        cls,
        walls: NDArray[np.bool_],
        resolution: float,
        origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
        name: str = "synthetic",
    ) -> World:
        """A fully known world: every cell that is not a wall is free (for tests and
        synthetic scenes). ``walls[row, col]``, row 0 at the bottom."""
        w = np.asarray(walls, dtype=bool)
        data = np.where(w, 100, 0).astype(np.int8)
        grid = OccupancyGrid(data, resolution, *origin)
        return cls(grid, np.ascontiguousarray(w), np.ascontiguousarray(~w), name)

    # -- geometry ---------------------------------------------------------------------------

    @property
    def resolution(self) -> float:
        return self.grid.resolution

    @property
    def shape(self) -> tuple[int, int]:
        return (self.grid.height, self.grid.width)

    def to_cells(
        self, x: FloatArray | float, y: FloatArray | float
    ) -> tuple[FloatArray, FloatArray]:
        """World metres -> continuous (u, v) lattice coordinates in cells (cell (c, r)
        spans u in [c, c+1), v in [r, r+1))."""
        g = self.grid
        c, s = math.cos(g.origin_yaw), math.sin(g.origin_yaw)
        dx = np.asarray(x, dtype=np.float64) - g.origin_x
        dy = np.asarray(y, dtype=np.float64) - g.origin_y
        return (c * dx + s * dy) / g.resolution, (-s * dx + c * dy) / g.resolution

    def from_cells(
        self, u: FloatArray | float, v: FloatArray | float
    ) -> tuple[FloatArray, FloatArray]:
        """Inverse of :meth:`to_cells`."""
        g = self.grid
        uu = np.asarray(u, dtype=np.float64) * g.resolution
        vv = np.asarray(v, dtype=np.float64) * g.resolution
        return transform_points((g.origin_x, g.origin_y, g.origin_yaw), uu, vv)

    def cell_index(
        self, x: FloatArray | float, y: FloatArray | float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """(row, col, inside) of the cells containing the points; row/col are clipped into
        the grid, ``inside`` says which points really are in it."""
        u, v = self.to_cells(x, y)
        col = np.floor(u).astype(np.int64)
        row = np.floor(v).astype(np.int64)
        h, w = self.shape
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        return np.clip(row, 0, h - 1), np.clip(col, 0, w - 1), inside

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the grid in world metres."""
        h, w = self.shape
        xs, ys = self.from_cells(np.array([0.0, w, 0.0, w]), np.array([0.0, 0.0, h, h]))
        return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())

    # -- queries ----------------------------------------------------------------------------

    def is_wall(self, x: FloatArray | float, y: FloatArray | float) -> NDArray[np.bool_]:
        row, col, inside = self.cell_index(x, y)
        return inside & self.walls[row, col]

    def is_free(self, x: FloatArray | float, y: FloatArray | float) -> NDArray[np.bool_]:
        """Known free space (where automatic routes go)."""
        row, col, inside = self.cell_index(x, y)
        return inside & self.free[row, col]

    def clearance(self, x: FloatArray | float, y: FloatArray | float) -> FloatArray:
        """Metres from the point to the nearest wall (or grid edge); 0 inside a wall or
        outside the grid. Bilinear in the distance transform: exact for straight walls
        along the grid, within a few centimetres elsewhere."""
        u, v = self.to_cells(x, y)
        h, w = self.shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        fu = np.clip(u - 0.5, 0.0, w - 1.0)
        fv = np.clip(v - 0.5, 0.0, h - 1.0)
        c0 = np.minimum(np.floor(fu).astype(np.int64), max(w - 2, 0))
        r0 = np.minimum(np.floor(fv).astype(np.int64), max(h - 2, 0))
        c1, r1 = np.minimum(c0 + 1, w - 1), np.minimum(r0 + 1, h - 1)
        a, b = fu - c0, fv - r0
        d = self.wall_distance
        top = d[r0, c0] * (1 - a) + d[r0, c1] * a
        bottom = d[r1, c0] * (1 - a) + d[r1, c1] * a
        dist = top * (1 - b) + bottom * b
        row, col = (
            np.clip(np.floor(v), 0, h - 1).astype(np.int64),
            np.clip(np.floor(u), 0, w - 1).astype(np.int64),
        )
        ok = inside & ~self.walls[row, col]
        return np.where(ok, np.maximum(dist - 0.5, 0.0) * self.resolution, 0.0)

    def clearance_at(self, x: float, y: float) -> float:
        """:meth:`clearance` of one point, in plain Python (fast for the base's physics)."""
        g = self.grid
        dx, dy = x - g.origin_x, y - g.origin_y
        if g.origin_yaw:
            c, s = math.cos(g.origin_yaw), math.sin(g.origin_yaw)
            dx, dy = c * dx + s * dy, -s * dx + c * dy
        u, v = dx / g.resolution, dy / g.resolution
        h, w = self.shape
        if not (0 <= u < w and 0 <= v < h) or self.walls.item(int(v), int(u)):
            return 0.0
        fu = min(max(u - 0.5, 0.0), w - 1.0)
        fv = min(max(v - 0.5, 0.0), h - 1.0)
        c0, r0 = min(int(fu), max(w - 2, 0)), min(int(fv), max(h - 2, 0))
        c1, r1 = min(c0 + 1, w - 1), min(r0 + 1, h - 1)
        a, b = fu - c0, fv - r0
        d = self.wall_distance
        top = d.item(r0, c0) * (1 - a) + d.item(r0, c1) * a
        bottom = d.item(r1, c0) * (1 - a) + d.item(r1, c1) * a
        return max(top * (1 - b) + bottom * b - 0.5, 0.0) * g.resolution

    def clearance_grid(self) -> NDArray[np.float32]:
        """:meth:`clearance` of every cell centre, metres, as an array shaped like the grid."""
        c = np.maximum(self.wall_distance - np.float32(0.5), np.float32(0.0))
        return np.asarray(c * np.float32(self.resolution), dtype=np.float32)

    @property
    def free_area(self) -> float:
        """Known free space in square metres."""
        return float(self.free.sum()) * self.resolution**2

    def sample_free(
        self, rng: np.random.Generator, n: int, min_clearance: float = 0.0
    ) -> tuple[FloatArray, FloatArray]:
        """``n`` uniformly random points (world metres) in free cells whose clearance is at
        least ``min_clearance``; WorldError when there is no such cell."""
        ok = self.free & (self.clearance_grid() >= min_clearance)
        rows, cols = np.nonzero(ok)
        if rows.size == 0:
            raise WorldError(
                f"{self.name}: no free cell has {min_clearance:.2f} m clearance from walls"
            )
        pick = rng.integers(0, rows.size, size=n)
        u = cols[pick] + rng.uniform(0.0, 1.0, n)
        v = rows[pick] + rng.uniform(0.0, 1.0, n)
        return self.from_cells(u, v)

    def random_pose(
        self, rng: np.random.Generator, min_clearance: float = 0.3
    ) -> tuple[float, float, float]:
        """A random pose in free space with the given clearance and a random heading."""
        x, y = self.sample_free(rng, 1, min_clearance)
        return float(x[0]), float(y[0]), float(rng.uniform(-math.pi, math.pi))

    def check_pose(self, pose: tuple[float, float, float], radius: float) -> None:
        """Raise WorldError naming the pose when a robot of ``radius`` cannot stand there."""
        x, y, _ = pose
        if not all(math.isfinite(v) for v in pose):
            raise WorldError(f"{self.name}: pose {pose} is not finite")
        cl = self.clearance_at(x, y)
        if cl < radius:
            raise WorldError(
                f"{self.name}: a robot of radius {radius:.2f} m at ({x:.2f}, {y:.2f}) "
                f"overlaps a wall or the map edge (clearance {cl:.2f} m)"
            )
