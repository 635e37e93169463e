"""What the robot publishes of its map: the SLAM's occupancy, classified as a trinary grid
(free 0, occupied 100, unknown -1: what map_server writes, what the merger needs) with
hysteresis, so that cells hovering around a threshold do not flicker in every update.

A published cell changes class only when the SLAM's probability crosses to the other side
of 50 % by ``margin`` points (then it flips between free and occupied); an unknown cell
becomes known at the project's thresholds (:func:`protocol.grid.classify`: free <= 25,
occupied >= 65); ``margin = 0`` is plain trinary, what ``fleetmap slam`` writes. This cuts
the map stream to a third of sending raw probabilities (benchmarks/agent_bandwidth.py) and
keeps the published map steady while the robot sees the same walls again and again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.grid import FREE, OCCUPIED, OccupancyGrid, classify

__all__ = ["TrinaryView"]


@dataclass
class TrinaryView:
    margin: int = 15
    last: OccupancyGrid | None = None

    def update(self, probabilities: OccupancyGrid) -> OccupancyGrid:
        p = probabilities.data
        prev: NDArray[np.int8] | None = None
        if self.last is not None:
            shift = self.last.offset_in(probabilities)
            if shift is not None:
                prev = self.last.placed_into(probabilities.width, probabilities.height, *shift)
        out = classify(p)
        if prev is not None and self.margin > 0:
            known = p >= 0
            was_occ = (prev == OCCUPIED) & known
            was_free = (prev == FREE) & known
            out[was_occ] = np.where(p[was_occ] < 50 - self.margin, FREE, OCCUPIED)
            out[was_free] = np.where(p[was_free] > 50 + self.margin, OCCUPIED, FREE)
        grid = OccupancyGrid(
            out,
            probabilities.resolution,
            probabilities.origin_x,
            probabilities.origin_y,
            probabilities.origin_yaw,
        )
        self.last = grid
        return grid
