"""Vectorised ray casting: many beams at once against a world's wall cells.

Each beam advances by *sphere tracing* on the world's distance transform while it is far
from any wall (one step can cross a whole room), and by exact *grid traversal* (DDA: to the
next cell boundary) once it is within a couple of cells of a wall. The returned range is
the exact distance from the origin to the boundary of the first wall cell the beam enters,
so results can be checked against hand-computed geometry.

Why the sphere step is safe: with ``d`` the centre-to-centre distance from the beam's
current cell to the nearest wall cell, every point of every wall square is at least
``d - sqrt(2)`` cells away from any point of the current cell.

All beams of a call (any mix of origins and directions: one lidar turn with a moving
origin, several turns, several robots) share one numpy loop. Its length would be set by
the slowest beam (grazing a wall), so the last few beams are finished in one shot by
enumerating every cell boundary they still cross (:meth:`RayCaster._traverse`). Batching
more beams per call is cheaper per beam: the loop's cost is mostly per iteration.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from robot_agent.sim.world import World

__all__ = ["RayCaster", "march_one"]

FloatArray = NDArray[np.float64]

_SAFETY = math.sqrt(2.0) + 1e-3  # cells, see module docstring
_EPS = 1e-6  # cells: nudge past a boundary so the next cell is the one entered
_TINY = 1e-12  # replaces an exactly-zero direction component
_WALL = -1.0
_OUTSIDE = -2.0
_TAIL = 64  # beams left when the loop hands over to one-shot traversal


class RayCaster:
    """Casts beams in one world. Cheap to share: the tables are read-only."""

    def __init__(self, world: World) -> None:
        self.world = world
        h, w = world.shape
        self._h, self._w = h, w
        skip = np.maximum(world.wall_distance.astype(np.float64) - _SAFETY, 0.0)
        # one flat table over the lattice padded by a ring of "outside" cells: _WALL in
        # walls, _OUTSIDE around the grid, else the safe sphere step (0 = grid traversal)
        table = np.full((h + 2, w + 2), _OUTSIDE)
        table[1:-1, 1:-1] = np.where(world.walls, _WALL, np.where(skip >= 1.0, skip, 0.0))
        self._table = np.ascontiguousarray(table.ravel())
        g = world.grid
        self._yaw = g.origin_yaw
        self._res = g.resolution

    def cast(
        self,
        x: FloatArray | float,
        y: FloatArray | float,
        angles: FloatArray | float,
        max_range: float,
    ) -> FloatArray:
        """Ranges (m) of beams from world points ``(x, y)`` in world directions ``angles``
        (rad); all three broadcast together. ``inf`` where nothing is hit within
        ``max_range``; 0 when the origin is inside a wall."""
        xb, yb, ab = np.broadcast_arrays(
            np.asarray(x, dtype=np.float64),
            np.asarray(y, dtype=np.float64),
            np.asarray(angles, dtype=np.float64),
        )
        shape = ab.shape
        u0, v0 = self.world.to_cells(xb.ravel(), yb.ravel())
        a = ab.ravel() - self._yaw
        t = self._cast_cells(u0, v0, np.cos(a), np.sin(a), max_range / self._res)
        return (t * self._res).reshape(shape)

    def _cast_cells(
        self, u0: FloatArray, v0: FloatArray, du: FloatArray, dv: FloatArray, tmax: float
    ) -> FloatArray:
        n = u0.size
        out = np.full(n, np.inf)
        if n == 0:
            return out
        du = np.where(np.abs(du) < _TINY, _TINY, du)
        dv = np.where(np.abs(dv) < _TINY, _TINY, dv)
        # beams starting outside the grid begin where they enter it (slab test)
        tu1, tu2 = (0.0 - u0) / du, (self._w - u0) / du
        tv1, tv2 = (0.0 - v0) / dv, (self._h - v0) / dv
        t_in = np.maximum(np.maximum(np.minimum(tu1, tu2), np.minimum(tv1, tv2)), 0.0)
        t_box = np.minimum(np.maximum(tu1, tu2), np.maximum(tv1, tv2))
        idx = np.nonzero((t_in < t_box) & (t_in < tmax))[0]
        t = t_in[idx] + np.where(t_in[idx] > 0.0, _EPS, 0.0)
        u0, v0, du, dv = u0[idx] + 1.0, v0[idx] + 1.0, du[idx], dv[idx]  # padded lattice
        inv_u, inv_v = 1.0 / du, 1.0 / dv
        # the next cell boundary along u is at t = (cu + off_u) * inv_u (same for v)
        off_u = (du > 0) - u0
        off_v = (dv > 0) - v0
        table, stride = self._table, self._w + 2
        alive = np.ones(idx.size, dtype=bool)
        n_alive = idx.size
        while n_alive > _TAIL:
            cu = np.floor(u0 + t * du)
            cv = np.floor(v0 + t * dv)
            s = np.take(table, (cv * stride + cu).astype(np.intp), mode="clip")
            ok = alive & (t <= tmax)
            hit = ok & (s == _WALL)
            if hit.any():
                out[idx[hit]] = np.maximum(t[hit] - _EPS, 0.0)
            alive = ok & (s >= 0.0)
            # far from walls a safe sphere step; near them, exactly to the next cell boundary
            t = np.where(
                s >= 1.0, t + s, np.minimum((cu + off_u) * inv_u, (cv + off_v) * inv_v) + _EPS
            )
            n_alive = int(np.count_nonzero(alive))
            if n_alive * 2 < alive.size:
                k = np.nonzero(alive)[0]
                idx, t, alive = idx[k], t[k], alive[k]
                u0, v0, du, dv = u0[k], v0[k], du[k], dv[k]
                inv_u, inv_v, off_u, off_v = inv_u[k], inv_v[k], off_u[k], off_v[k]
        if n_alive:
            k = np.nonzero(alive)[0]
            out[idx[k]] = self._traverse(u0[k], v0[k], du[k], dv[k], t[k], tmax)
        return out

    def _traverse(
        self,
        u0: FloatArray,
        v0: FloatArray,
        du: FloatArray,
        dv: FloatArray,
        t: FloatArray,
        tmax: float,
    ) -> FloatArray:
        """The last few beams in one shot: every cell boundary they cross up to ``tmax``.

        The cell entered at each boundary along u (resp. v) is looked up; the first one that
        is a wall or outside the grid ends the beam. No sorting is needed: the earliest stop
        of the two lists is the first stop along the beam."""
        table, stride = self._table, self._w + 2
        m = max(math.ceil(float(np.max(tmax - t))) + 2, 1)
        j = np.arange(m, dtype=np.float64)
        here_flat = np.floor(v0 + t * dv) * stride + np.floor(u0 + t * du)
        here = np.take(table, here_flat.astype(np.intp), mode="clip")
        # a beam may already stand in the cell that stops it (entered by the last step)
        stop_here = (here < 0.0) & (t <= tmax)
        first = np.where(stop_here, np.maximum(t - _EPS, 0.0), np.inf)
        wall = stop_here & (here == _WALL)
        rows = np.arange(t.size)
        for along_u, p0, dp, q0, dq in ((True, u0, du, v0, dv), (False, v0, dv, u0, du)):
            sgn = np.sign(dp)
            c0 = np.floor(p0 + t * dp)
            bound = c0[:, None] + (sgn > 0)[:, None] + sgn[:, None] * j  # boundaries crossed
            tj = (bound - p0[:, None]) / dp[:, None]
            cell_p = c0[:, None] + sgn[:, None] * (j + 1.0)
            cell_q = np.floor(q0[:, None] + (tj + _EPS) * dq[:, None])
            flat = cell_q * stride + cell_p if along_u else cell_p * stride + cell_q
            val = np.take(table, flat.astype(np.intp), mode="clip")
            stop = (val < 0.0) & (tj <= tmax)
            k = np.argmax(stop, axis=1)
            found = stop[rows, k]
            tk = np.where(found, tj[rows, k], np.inf)
            better = tk < first
            first = np.where(better, tk, first)
            wall = np.where(better, found & (val[rows, k] == _WALL), wall)
        return np.where(wall, first, np.inf)


def march_one(world: World, x: float, y: float, angle: float, max_range: float) -> float:
    """The naive reference: one beam marched in pure Python at 1/10 cell steps (what a
    simple simulator does). Slow and slightly less exact; the benchmark's baseline."""
    u, v = world.to_cells(x, y)
    uf, vf = float(u), float(v)
    a = angle - world.grid.origin_yaw
    du, dv = math.cos(a) * 0.1, math.sin(a) * 0.1
    h, w = world.shape
    walls = world.walls
    steps = int(max_range / world.resolution / 0.1)
    for i in range(steps + 1):
        c, r = math.floor(uf + i * du), math.floor(vf + i * dv)
        if not (0 <= c < w and 0 <= r < h):
            return math.inf
        if walls[r, c]:
            return i * 0.1 * world.resolution
    return math.inf
