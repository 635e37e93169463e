"""What navigation needs of a map and a range sensor, as Protocols: the simulator's
:class:`~robot_agent.sim.world.World` and :class:`~robot_agent.sim.raycast.RayCaster` are
one implementation, a map the robot built itself can be another (navigation never imports
the simulation)."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = ["FreeSpace", "RangeCaster"]

FloatArray = NDArray[np.float64]


class FreeSpace(Protocol):
    """Free space and clearance of a map on a grid of square cells (row 0 at the bottom)."""

    @property
    def name(self) -> str: ...

    @property
    def resolution(self) -> float: ...

    @property
    def shape(self) -> tuple[int, int]: ...

    @property
    def free(self) -> NDArray[np.bool_]: ...

    def bounds(self) -> tuple[float, float, float, float]: ...

    def cell_index(
        self, x: FloatArray | float, y: FloatArray | float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]: ...

    def is_free(self, x: FloatArray | float, y: FloatArray | float) -> NDArray[np.bool_]: ...

    def clearance(self, x: FloatArray | float, y: FloatArray | float) -> FloatArray: ...


class RangeCaster(Protocol):
    """Ranges of beams from points in directions (inf: nothing within ``max_range``)."""

    def cast(
        self,
        x: FloatArray | float,
        y: FloatArray | float,
        angles: FloatArray | float,
        max_range: float,
    ) -> FloatArray: ...
