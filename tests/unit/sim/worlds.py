"""Small synthetic worlds with hand-computable geometry, and the real test map."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robot_agent.sim.world import World

DATA = Path(__file__).resolve().parents[2] / "data" / "maps"
BOOKSTORE = DATA / "aws_bookstore" / "map.yaml"

RES = 0.05


def room(*, block: bool = True, origin: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> World:
    """A 6 m x 4 m room at 5 cm cells, origin at its lower-left corner.

    Walls (cells): col 0 (x in [0, 0.05)), col 119 (x in [5.95, 6.0)), row 0 (y in
    [0, 0.05)), row 79 (y in [3.95, 4.0)). The free interior is x in [0.05, 5.95],
    y in [0.05, 3.95]. With ``block``: a solid block over x in [3.0, 3.5), y in [1.5, 2.5).
    """
    walls = np.zeros((80, 120), dtype=bool)
    walls[:, 0] = walls[:, -1] = walls[0, :] = walls[-1, :] = True
    if block:
        walls[30:50, 60:70] = True
    return World.from_walls(walls, RES, origin, name="room")


def two_rooms(*, door: bool = True) -> World:
    """An 8 m x 4 m hall split by a wall at x in [4.0, 4.1) with a 1 m door at y in
    [1.5, 2.5) (or no door)."""
    walls = np.zeros((80, 160), dtype=bool)
    walls[:, 0] = walls[:, -1] = walls[0, :] = walls[-1, :] = True
    walls[:, 80:82] = True
    if door:
        walls[30:50, 80:82] = False
    return World.from_walls(walls, RES, name="two_rooms")
