"""Obstacles that appear and move: a door that closes, a person walking across a corridor.

Each :class:`Obstacle` is an axis-aligned box (world frame) that exists from ``t_on`` to
``t_off`` and whose centre walks back and forth between ``a`` and ``b`` at ``speed``
(0: it stands at ``a``, e.g. a closed door). :class:`ChangingWorld` stamps the boxes present
at a time into the static world's walls and hands a changed world to the simulation (only
when the stamped cells changed), so beams, collisions and contact counts see them; navigation
never does except through the lidar.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from protocol.grid import OccupancyGrid
from robot_agent.sim.simulation import Simulation
from robot_agent.sim.world import World

__all__ = ["ChangingWorld", "Obstacle"]


@dataclass(frozen=True)
class Obstacle:
    a: tuple[float, float]
    half: tuple[float, float] = (0.15, 0.15)  # m, half sizes along x and y
    b: tuple[float, float] | None = None
    speed: float = 0.0  # m/s
    t_on: float = 0.0
    t_off: float = math.inf
    name: str = "obstacle"

    def centre(self, t: float) -> tuple[float, float] | None:
        """Where the box is at time ``t``, or None when it is not there."""
        if not (self.t_on <= t < self.t_off):
            return None
        if self.b is None or self.speed <= 0:
            return self.a
        length = math.hypot(self.b[0] - self.a[0], self.b[1] - self.a[1])
        if length == 0:
            return self.a
        s = (self.speed * (t - self.t_on)) % (2 * length)
        f = (s if s <= length else 2 * length - s) / length
        return self.a[0] + f * (self.b[0] - self.a[0]), self.a[1] + f * (self.b[1] - self.a[1])


class ChangingWorld:
    def __init__(self, world: World, obstacles: Sequence[Obstacle]) -> None:
        if world.grid.origin_yaw != 0.0:
            raise ValueError(f"{world.name}: moving obstacles need a map without yaw")
        self.static = world
        self.obstacles = tuple(obstacles)
        self._stamped: bytes | None = None

    def walls_at(self, t: float) -> np.ndarray:
        w = self.static.walls.copy()
        g = self.static.grid
        h, wd = w.shape
        for ob in self.obstacles:
            c = ob.centre(t)
            if c is None:
                continue
            c0 = max(0, math.floor((c[0] - ob.half[0] - g.origin_x) / g.resolution))
            c1 = min(wd, math.ceil((c[0] + ob.half[0] - g.origin_x) / g.resolution))
            r0 = max(0, math.floor((c[1] - ob.half[1] - g.origin_y) / g.resolution))
            r1 = min(h, math.ceil((c[1] + ob.half[1] - g.origin_y) / g.resolution))
            w[r0:r1, c0:c1] = True
        return w

    def update(self, sim: Simulation, t: float | None = None) -> bool:
        """Give ``sim`` the world of time ``t`` (default: its own time); True if it changed."""
        walls = self.walls_at(sim.time if t is None else t)
        key = np.packbits(walls).tobytes()
        if key == self._stamped:
            return False
        self._stamped = key
        g = self.static.grid
        data = np.where(walls, 100, g.data).astype(np.int8)
        grid = OccupancyGrid(data, g.resolution, g.origin_x, g.origin_y, g.origin_yaw)
        sim.change_world(World(grid, walls, self.static.free & ~walls, name=self.static.name))
        return True
