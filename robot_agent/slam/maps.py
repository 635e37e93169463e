"""The multi-resolution map: one log-odds grid per level (cells ``resolution * 2**i``),
each updated with the same scan at the same pose, all sharing one origin and growing
together so that every coarse cell covers exactly 2x2 cells of the level below.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from robot_agent.slam.config import SlamConfig
from robot_agent.slam.grid import LogOddsGrid, incidence

__all__ = ["MultiResolutionMap"]

F64 = NDArray[np.float64]


class MultiResolutionMap:
    def __init__(self, config: SlamConfig, centre: tuple[float, float]) -> None:
        self.config = config
        unit: int = 1 << (config.levels - 1)  # level-0 cells per coarsest cell
        self._unit = unit
        cells = self._round_up(config.initial_size / config.resolution)
        half = cells // 2 // unit * unit
        ox = (math.floor(centre[0] / (config.resolution * unit)) * unit - half) * config.resolution
        oy = (math.floor(centre[1] / (config.resolution * unit)) * unit - half) * config.resolution
        self.levels = [
            LogOddsGrid(config.resolution * 2**i, cells >> i, cells >> i, (ox, oy))
            for i in range(config.levels)
        ]
        self.grown = 0  # how many times the map grew

    def _round_up(self, cells: float) -> int:
        u = self._unit
        blocks: int = math.ceil(cells / u)
        return max(u, blocks * u)

    @property
    def finest(self) -> LogOddsGrid:
        return self.levels[0]

    @property
    def size(self) -> tuple[float, float]:
        g = self.finest
        return g.width * g.resolution, g.height * g.resolution

    def ensure_contains(self, xmin: float, ymin: float, xmax: float, ymax: float) -> bool:
        """Grow every level so the box (world metres) fits; False if the box is beyond
        ``max_size`` on some side (the map then grows as far as allowed)."""
        g = self.finest
        r = g.resolution
        ox, oy = g.origin
        need = [
            ox - xmin,  # left
            oy - ymin,  # bottom
            xmax - (ox + g.width * r),  # right
            ymax - (oy + g.height * r),  # top
        ]
        if max(need) <= 0:
            return True
        step = self._round_up(self.config.grow_step / r)
        pads = [self._round_up(n / r) + step if n > 0 else 0 for n in need]
        limit = self._round_up(self.config.max_size / r) if self.config.max_size else None
        fits = True
        if limit is not None:
            for axis, size in ((0, g.width), (1, g.height)):
                lo, hi = pads[axis], pads[axis + 2]
                room = max(0, limit - size)
                if lo + hi > room:
                    want_lo, want_hi = need[axis] > 0, need[axis + 2] > 0
                    fits = False
                    if want_lo and want_hi:
                        lo = room // 2 // self._unit * self._unit
                        hi = (room - lo) // self._unit * self._unit
                    elif want_lo:
                        lo, hi = room // self._unit * self._unit, 0
                    else:
                        lo, hi = 0, room // self._unit * self._unit
                    pads[axis], pads[axis + 2] = lo, hi
        if any(pads):
            for i, level in enumerate(self.levels):
                level.pad(*(p >> i for p in pads))
            self.grown += 1
        return fits

    def integrate(self, sensor: tuple[float, float], ex: F64, ey: F64) -> int:
        """Add one scan (end points and sensor position in world metres) to every level."""
        c = self.config
        xmin, xmax = min(float(ex.min()), sensor[0]), max(float(ex.max()), sensor[0])
        ymin, ymax = min(float(ey.min()), sensor[1]), max(float(ey.max()), sensor[1])
        margin = 2 * self.levels[-1].resolution
        self.ensure_contains(xmin - margin, ymin - margin, xmax + margin, ymax + margin)
        used = 0
        sin_a = incidence(sensor[0], sensor[1], ex, ey) if c.grazing_cells > 0 else None
        for level in self.levels:
            used = level.integrate(
                sensor,
                ex,
                ey,
                c.log_odds_miss,
                c.log_odds_hit,
                c.log_odds_min,
                c.log_odds_max,
                c.free_margin * level.resolution / c.resolution if c.free_margin else 0.0,
                c.grazing_cells,
                c.outline_gap if level is self.levels[0] else 0.0,
                sin_a,
                c.tail_cells,
            )
        return used

    def occupancy(self) -> tuple[NDArray[np.int8], float, tuple[float, float]]:
        g = self.finest
        return g.occupancy(), g.resolution, g.origin

    def nbytes(self) -> int:
        return sum(level.data.nbytes for level in self.levels)
