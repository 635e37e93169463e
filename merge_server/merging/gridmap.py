"""The grid the merging algorithms take: int8 cells plus resolution and map-frame origin.

Cell ``data[row, col]`` covers ``[col, col+1) x [row, row+1)`` times ``resolution`` in the
grid frame, whose pose in the map frame is ``origin`` (row 0 is the bottom row, ``y`` up).
Values: ``-1`` unknown, ``0..100`` occupancy percent. Pixel coordinates used by the
algorithms put the centre of cell ``(col, row)`` at ``(x, y) = (col, row)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from merge_server.merging.se2 import Rigid2

__all__ = ["GridMap", "pixel_to_map"]


def pixel_to_map(resolution: float, origin: Rigid2) -> NDArray[np.float64]:
    """3x3 matrix taking pixel coordinates (cell centres at integers) to map-frame metres."""
    half = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
    scale = np.diag([resolution, resolution, 1.0])
    return np.asarray(origin.matrix() @ scale @ half, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class GridMap:
    data: NDArray[np.int8]
    resolution: float
    origin: Rigid2 = field(default_factory=Rigid2)

    def __post_init__(self) -> None:
        d = self.data
        if not isinstance(d, np.ndarray) or d.ndim != 2 or d.dtype != np.int8:
            raise ValueError("GridMap.data must be a 2-D int8 array")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"GridMap.resolution must be > 0, got {self.resolution}")

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.data.shape[0]), int(self.data.shape[1])

    def pixel_to_map(self) -> NDArray[np.float64]:
        return pixel_to_map(self.resolution, self.origin)
