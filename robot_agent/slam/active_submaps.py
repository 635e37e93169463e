"""The map the local matcher sees when it runs inside the graph SLAM: the older of the two
active submaps to match against, and every active submap to insert into.

It stands in for :class:`MultiResolutionMap` inside :class:`HectorSlam`, so today's
matcher (prediction, de-skew, heading search, Gauss-Newton, recovery, degeneracy) runs
unchanged against a submap instead of one ever-growing map. Which submaps are active is
decided by the graph SLAM after each scan (:meth:`rotate`); this class only routes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from robot_agent.slam.config import SlamConfig
from robot_agent.slam.grid import LogOddsGrid
from robot_agent.slam.maps import MultiResolutionMap
from robot_agent.slam.submap import ActiveSubmap

__all__ = ["ActiveSubmaps"]

F64 = NDArray[np.float64]


class ActiveSubmaps(MultiResolutionMap):
    """At most two :class:`ActiveSubmap`; matching uses ``active[0]``."""

    def __init__(self, config: SlamConfig, first: ActiveSubmap) -> None:
        # no super().__init__: every level belongs to a submap
        self.config = config
        self.grown = 0
        self.active: list[ActiveSubmap] = [first]
        self.inserted: tuple[F64, F64] | None = None  # the last scan's world end points

    @property
    def levels(self) -> list[LogOddsGrid]:
        return self.active[0].map.levels

    @levels.setter
    def levels(self, value: list[LogOddsGrid]) -> None:
        self.active[0].map.levels = value

    def ensure_contains(self, xmin: float, ymin: float, xmax: float, ymax: float) -> bool:
        return all(s.map.ensure_contains(xmin, ymin, xmax, ymax) for s in self.active)

    def integrate(self, sensor: tuple[float, float], ex: F64, ey: F64) -> int:
        used = 0
        for s in self.active:
            used = max(used, s.map.integrate(sensor, ex, ey))
        self.inserted = (ex.copy(), ey.copy())
        return used

    def nbytes(self) -> int:
        return sum(s.map.nbytes() for s in self.active)
