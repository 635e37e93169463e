"""What each robot has seen of the global map: the space its own map knows.

The server does not receive what a robot's lidar saw, only where the robot was; every
coordination round :meth:`Territory.observe` ray-casts from the robot's position on the
global map (rays stop at occupied cells, out to ``sensor_range``) and keeps the cells
reached, in blocks of ``cell`` metres fixed in the fleet frame (the global map may grow or
move its origin between rounds). A block is the robot's once any ray of it reached the
block.

The assignment uses it two ways (see :func:`~merge_server.exploration.assignment.path_costs`
``foreign``): a robot driving through space only the others have seen sees it again
(the fleet's overlap, and no new area), and it cannot plan there on its own map (it
knows no free space there), so it heads for an own frontier instead, often again in the
others' part. A path step outside the robot's own territory therefore costs more, and a
frontier in another robot's part goes to that robot unless nothing else is left.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from merge_server.exploration.frontiers import seen_cells

__all__ = ["Territory"]

_SPAN = 1 << 20  # block keys: (row + _SPAN / 2) * _SPAN + (col + _SPAN / 2)


class Territory:
    def __init__(self, cell: float = 0.2, sensor_range: float = 8.0) -> None:
        if not cell > 0 or not sensor_range > 0:
            raise ValueError("Territory needs cell > 0 and sensor_range > 0")
        self.cell = cell
        self.sensor_range = sensor_range
        self._keys: dict[str, NDArray[np.int64]] = {}

    def robots(self) -> list[str]:
        return sorted(self._keys)

    def blocks(self, robot: str) -> int:
        return int(self._keys.get(robot, np.zeros(0, dtype=np.int64)).size)

    def observe(
        self,
        robot: str,
        occupied: NDArray[np.bool_],
        resolution: float,
        origin: tuple[float, float],
        position: tuple[float, float],
    ) -> None:
        """Add what a lidar at ``position`` (fleet frame) sees of the global map."""
        seen = seen_cells(
            occupied, resolution, origin, position[0], position[1], self.sensor_range, None
        )
        rows, cols = np.nonzero(seen)
        xs = origin[0] + (cols + 0.5) * resolution
        ys = origin[1] + (rows + 0.5) * resolution
        keys = np.unique(self._key(xs, ys))
        old = self._keys.get(robot)
        self._keys[robot] = keys if old is None else np.union1d(old, keys)

    def forget(self, robot: str) -> None:
        self._keys.pop(robot, None)

    def mask(
        self, robot: str, shape: tuple[int, int], origin: tuple[float, float], size: float
    ) -> NDArray[np.bool_]:
        """Which cells of a grid of ``size`` m cells at ``origin`` (``shape`` rows x cols)
        lie in ``robot``'s territory (by their centres)."""
        keys = self._keys.get(robot)
        if keys is None or not keys.size:
            return np.zeros(shape, dtype=bool)
        h, w = shape
        xs = origin[0] + (np.arange(w) + 0.5) * size
        ys = origin[1] + (np.arange(h) + 0.5) * size
        gx, gy = np.meshgrid(xs, ys)
        return np.isin(self._key(gx, gy), keys)

    def _key(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.int64]:
        half = _SPAN // 2
        col = np.floor(np.asarray(x) / self.cell).astype(np.int64) + half
        row = np.floor(np.asarray(y) / self.cell).astype(np.int64) + half
        if col.size and (min(col.min(), row.min()) < 0 or max(col.max(), row.max()) >= _SPAN):
            raise ValueError(f"a position beyond {half * self.cell / 1000:.0f} km of the origin")
        return np.asarray(row * _SPAN + col, dtype=np.int64)
