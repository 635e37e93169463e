"""A grid planner for the robot: A* on an inflated occupancy grid.

The planning grid has cells of ``cell`` metres (default 0.1 m). A cell is *open* when the
world point at its centre is known free space with at least ``robot_radius + margin`` of
clearance; moving between neighbouring open centres then keeps the robot at least
``robot_radius + margin - cell * sqrt(2) / 2`` from every wall. A* runs 8-connected with
the octile heuristic and no corner cutting; the cell path is then shortened by
line-of-sight (string pulling) into a few waypoints.

Unreachable goals are reported at once (:class:`Unreachable`), without a search: open cells
are labelled by connected component when the planner is built.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from robot_agent.errors import PlanningError, Unreachable
from robot_agent.nav.astar import astar
from robot_agent.nav.space import FreeSpace

__all__ = ["GridPlanner"]

COARSE = 3  # planning cells per side of a coarse (estimate) cell


class GridPlanner:
    """Plans collision-free paths in one world for a round robot."""

    def __init__(
        self,
        world: FreeSpace,
        robot_radius: float,
        *,
        margin: float = 0.1,
        cell: float = 0.1,
        snap: float = 0.6,
    ) -> None:
        self.world = world
        self.cell = max(cell, world.resolution)
        self.inflation = robot_radius + margin
        self.snap_radius = snap
        x0, y0, x1, y1 = world.bounds()
        self._x0, self._y0 = x0, y0
        self.cols = max(1, int((x1 - x0) / self.cell))
        self.rows = max(1, int((y1 - y0) / self.cell))
        gx, gy = self.centres()
        self.open: NDArray[np.bool_] = world.is_free(gx, gy) & (
            world.clearance(gx, gy) >= self.inflation
        )
        _, labels = cv2.connectedComponents(self.open.astype(np.uint8), connectivity=4)
        self.labels: NDArray[np.int32] = labels.astype(np.int32)
        # padded flat copy for the search: the ring of closed cells removes bounds checks
        self._stride = self.cols + 2
        padded = np.zeros((self.rows + 2, self.cols + 2), dtype=np.uint8)
        padded[1:-1, 1:-1] = self.open
        self._open_flat = bytes(padded.ravel())
        # the coarse lattice for estimates: a cell is open when any fine cell in it is
        f = COARSE
        cr, cc = -(-self.rows // f), -(-self.cols // f)
        blocks = np.zeros((cr * f, cc * f), dtype=bool)
        blocks[: self.rows, : self.cols] = self.open
        coarse = blocks.reshape(cr, f, cc, f).any(axis=(1, 3))
        self._coarse_stride = cc + 2
        cpad = np.zeros((cr + 2, cc + 2), dtype=np.uint8)
        cpad[1:-1, 1:-1] = coarse
        self._coarse_flat = bytes(cpad.ravel())

    # -- cells ------------------------------------------------------------------------------

    def main_area(self) -> NDArray[np.bool_]:
        """Open cells of the largest connected component (where a robot can go anywhere;
        small pockets, e.g. a closed room or free cells outside a building, are left out)."""
        if not self.open.any():
            return self.open.copy()
        counts = np.bincount(self.labels[self.open])
        return np.asarray(self.open & (self.labels == int(np.argmax(counts))), dtype=bool)

    def sample_main_area(
        self, rng: np.random.Generator, n: int, min_clearance: float = 0.0
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``n`` random points in :meth:`main_area` with the given world clearance."""
        gx, gy = self.centres()
        ok = self.main_area() & (self.world.clearance(gx, gy) >= min_clearance)
        rows, cols = np.nonzero(ok)
        if rows.size == 0:
            raise PlanningError(
                f"{self.world.name}: no open space with {min_clearance:.2f} m clearance"
            )
        pick = rng.integers(0, rows.size, size=n)
        jitter = rng.uniform(-0.25, 0.25, (2, n)) * self.cell
        return gx[rows[pick], cols[pick]] + jitter[0], gy[rows[pick], cols[pick]] + jitter[1]

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the planning cell containing a world point (may be outside)."""
        return math.floor((y - self._y0) / self.cell), math.floor((x - self._x0) / self.cell)

    def centre(self, row: int, col: int) -> tuple[float, float]:
        return self._x0 + (col + 0.5) * self.cell, self._y0 + (row + 0.5) * self.cell

    def centres(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World (x, y) of every planning cell's centre, each shaped (rows, cols)."""
        cx = self._x0 + (np.arange(self.cols) + 0.5) * self.cell
        cy = self._y0 + (np.arange(self.rows) + 0.5) * self.cell
        gx, gy = np.meshgrid(cx, cy)
        return gx, gy

    def is_open(self, row: int, col: int) -> bool:
        return 0 <= row < self.rows and 0 <= col < self.cols and bool(self.open[row, col])

    def snap(self, x: float, y: float, what: str = "point") -> tuple[int, int]:
        """(row, col) of the open cell nearest to a point, within ``snap`` metres."""
        row, col = self.cell_of(x, y)
        if self.is_open(row, col):
            return row, col
        k = math.ceil(self.snap_radius / self.cell)
        r0, r1 = max(0, row - k), min(self.rows, row + k + 1)
        c0, c1 = max(0, col - k), min(self.cols, col + k + 1)
        rr, cc = np.nonzero(self.open[r0:r1, c0:c1])
        if rr.size == 0:
            raise PlanningError(
                f"{what} ({x:.2f}, {y:.2f}) is not within {self.snap_radius:.2f} m of open space "
                f"(free and {self.inflation:.2f} m from walls)"
            )
        d2 = (rr + r0 - row) ** 2 + (cc + c0 - col) ** 2
        i = int(np.argmin(d2))
        return int(rr[i] + r0), int(cc[i] + c0)

    def reachable(self, start: tuple[float, float], goal: tuple[float, float]) -> bool:
        try:
            a = self.snap(*start, "start")
            b = self.snap(*goal, "goal")
        except PlanningError:
            return False
        return bool(self.labels[a] == self.labels[b])

    # -- planning ---------------------------------------------------------------------------

    def plan(self, start: tuple[float, float], goal: tuple[float, float]) -> NDArray[np.float64]:
        """Waypoints (k, 2) in world metres from ``start`` to ``goal`` (both included;
        either may be snapped onto open space first). Raises :class:`Unreachable` or
        :class:`PlanningError`."""
        s = self.snap(*start, "start")
        g = self.snap(*goal, "goal")
        if self.labels[s] != self.labels[g]:
            raise Unreachable(
                f"goal ({goal[0]:.2f}, {goal[1]:.2f}) cannot be reached from "
                f"({start[0]:.2f}, {start[1]:.2f}) in {self.world.name}"
            )
        cells = self._astar(s, g)
        pts = [self.centre(r, c) for r, c in cells]
        if self.is_open(*self.cell_of(*start)):
            pts[0] = (float(start[0]), float(start[1]))
        else:
            pts.insert(0, (float(start[0]), float(start[1])))
        if self.is_open(*self.cell_of(*goal)):
            pts[-1] = (float(goal[0]), float(goal[1]))
        return self._shorten(np.asarray(pts, dtype=np.float64))

    def _astar(self, s: tuple[int, int], g: tuple[int, int]) -> list[tuple[int, int]]:
        stride = self._stride
        path = astar(
            self._open_flat, stride, (s[0] + 1) * stride + s[1] + 1, (g[0] + 1) * stride + g[1] + 1
        )
        if path is None:
            raise Unreachable(f"A* found no path between cells {s} and {g}")
        return [((i // stride) - 1, (i % stride) - 1) for i in path]

    def estimate(
        self, start: tuple[float, float], goal: tuple[float, float]
    ) -> NDArray[np.float64] | None:
        """A quick, optimistic route (k, 2) for ranking goals: A* on a lattice ``COARSE``
        times coarser whose cells are open when any cell inside is. None when unreachable.
        Its length is a lower bound of sorts; :meth:`plan` the goal that is chosen."""
        try:
            s, g = self.snap(*start, "start"), self.snap(*goal, "goal")
        except PlanningError:
            return None
        if self.labels[s] != self.labels[g]:
            return None
        stride, f = self._coarse_stride, COARSE
        cs = (s[0] // f + 1) * stride + s[1] // f + 1
        cg = (g[0] // f + 1) * stride + g[1] // f + 1
        path = astar(self._coarse_flat, stride, cs, cg, corner_cutting=True)
        if path is None:
            return None
        size = f * self.cell
        pts = [
            (self._x0 + ((i % stride) - 0.5) * size, self._y0 + ((i // stride) - 0.5) * size)
            for i in path
        ]
        pts[0], pts[-1] = (float(start[0]), float(start[1])), (float(goal[0]), float(goal[1]))
        return np.asarray(pts, dtype=np.float64)

    def segment_open(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
        """Whether the straight segment a-b stays in open cells (sampled every 1/3 cell)."""
        n = max(2, math.ceil(float(np.hypot(*(b - a))) / (self.cell / 3)) + 1)
        f = np.linspace(0.0, 1.0, n)
        xs = a[0] + (b[0] - a[0]) * f
        ys = a[1] + (b[1] - a[1]) * f
        rows = np.floor((ys - self._y0) / self.cell).astype(np.int64)
        cols = np.floor((xs - self._x0) / self.cell).astype(np.int64)
        inside = (rows >= 0) & (rows < self.rows) & (cols >= 0) & (cols < self.cols)
        if not inside.all():
            return False
        return bool(self.open[rows, cols].all())

    def _shorten(self, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        if len(pts) <= 2:
            return pts
        out = [pts[0]]
        i = 0
        while i < len(pts) - 1:
            j = i + 1
            # farthest point still in line of sight (the endpoints may lie off-grid cells
            # when they were snapped, so their own first/last hop is always kept)
            while j + 1 < len(pts) and self.segment_open(pts[i], pts[j + 1]):
                j += 1
            out.append(pts[j])
            i = j
        return np.asarray(out)

    def path_length(self, pts: NDArray[np.float64]) -> float:
        return float(np.hypot(*np.diff(pts, axis=0).T).sum()) if len(pts) > 1 else 0.0
