"""Which parts of a world a robot's sensor has seen: the measure of an automatic route.

A cell counts as *seen* once a beam from the robot passed through it (or ended in it)
within ``sensor_range``. :attr:`CoverageMap.fraction` is the share of the world's known
free space seen so far; the route explorer sends robots where much is still unseen.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from robot_agent.nav.space import FreeSpace, RangeCaster

__all__ = ["CoverageMap"]

FloatArray = NDArray[np.float64]


class CoverageMap:
    def __init__(
        self, world: FreeSpace, caster: RangeCaster, sensor_range: float = 4.0, beams: int = 180
    ) -> None:
        if not sensor_range > 0 or beams < 1:
            raise ValueError("CoverageMap needs sensor_range > 0 and beams >= 1")
        self.world = world
        self.caster = caster
        self.sensor_range = sensor_range
        self.seen = np.zeros(world.shape, dtype=bool)
        self._scratch = np.zeros(world.shape, dtype=np.int64)
        self._angles = np.linspace(-math.pi, math.pi, beams, endpoint=False)
        self._n_free = max(int(world.free.sum()), 1)

    def observe(self, x: FloatArray | float, y: FloatArray | float) -> None:
        """Mark what beams from the given positions (one or many) see."""
        xs = np.atleast_1d(np.asarray(x, dtype=np.float64))
        ys = np.atleast_1d(np.asarray(y, dtype=np.float64))
        step = 0.5 * self.world.resolution
        samples = np.arange(0.0, self.sensor_range + step, step)
        # bounded memory: about a million sample points per batch of positions
        per_batch = max(1, 1_000_000 // (self._angles.size * samples.size))
        for i in range(0, xs.size, per_batch):
            self._observe(xs[i : i + per_batch], ys[i : i + per_batch], samples)

    def _observe(self, xs: FloatArray, ys: FloatArray, s: FloatArray) -> None:
        row, col = self._cells_seen_from(xs, ys, self._angles, s)
        self.seen[row, col] = True

    def _cells_seen_from(
        self, xs: FloatArray, ys: FloatArray, angles: FloatArray, s: FloatArray
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        n, b = xs.size, angles.size
        ox, oy = np.repeat(xs, b), np.repeat(ys, b)
        ang = np.tile(angles, n)
        r = self.caster.cast(ox, oy, ang, self.sensor_range)
        # a hit marks its wall cell too: nudge the end just past the boundary
        reach = np.where(np.isfinite(r), r + 0.25 * self.world.resolution, self.sensor_range)
        mask = s[None, :] <= reach[:, None]
        px = ox[:, None] + np.cos(ang)[:, None] * s[None, :]
        py = oy[:, None] + np.sin(ang)[:, None] * s[None, :]
        row, col, inside = self.world.cell_index(px[mask], py[mask])
        return row[inside], col[inside]

    def visible_unseen(
        self, x: FloatArray | float, y: FloatArray | float, beams: int = 90
    ) -> float:
        """Unseen free area (m^2) that the sensor would see from these positions together
        (walls and clutter taken into account: what a visit there would really add). An
        estimate with ``beams`` beams, cheaper than :meth:`observe`: good for ranking."""
        xs = np.atleast_1d(np.asarray(x, dtype=np.float64))
        ys = np.atleast_1d(np.asarray(y, dtype=np.float64))
        step = self.world.resolution
        s = np.arange(0.0, self.sensor_range + step, step)
        angles = np.linspace(-math.pi, math.pi, beams, endpoint=False)
        row, col = self._cells_seen_from(xs, ys, angles, s)
        # count each cell once: the last sample written to a cell of a scratch grid stands
        # for it (cheaper than np.unique; only cells written here are read back)
        k = np.arange(row.size, dtype=np.int64)
        self._scratch[row, col] = k
        once = self._scratch[row, col] == k
        r, c = row[once], col[once]
        area = float(np.count_nonzero(self.world.free[r, c] & ~self.seen[r, c]))
        return area * self.world.resolution**2

    @property
    def fraction(self) -> float:
        """Share of the known free space seen so far (0..1)."""
        return float(np.count_nonzero(self.seen & self.world.free)) / self._n_free

    def unseen_free(self) -> NDArray[np.bool_]:
        return self.world.free & ~self.seen
