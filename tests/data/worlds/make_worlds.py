"""Writes the test worlds of the graph SLAM (run once; the PGM/YAML files are committed):

- ``two_rooms``: two identical 5 m x 4 m rooms (same furniture at the same places) whose
  doors open onto one corridor: a loop-closure search that trusts appearance alone
  would put room B onto room A.
- ``ring``: a 2 m wide corridor around a 12 m x 6 m block, with a few pillars and niches
  so that no stretch is featureless: one lap is a loop.

    .venv/bin/python tests/data/worlds/make_worlds.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from protocol.grid import OccupancyGrid
from protocol.mapfile import write_map

RES = 0.05
HERE = Path(__file__).resolve().parent


class Canvas:
    def __init__(self, width: float, height: float, x0: float, y0: float) -> None:
        self.x0, self.y0 = x0, y0
        self.walls = np.zeros((round(height / RES), round(width / RES)), dtype=bool)

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        return round((x - self.x0) / RES), round((y - self.y0) / RES)

    def line(self, x0: float, y0: float, x1: float, y1: float) -> None:
        n = max(2, int(max(abs(x1 - x0), abs(y1 - y0)) / RES * 2) + 1)
        for t in np.linspace(0.0, 1.0, n):
            c, r = self._cell(x0 + t * (x1 - x0), y0 + t * (y1 - y0))
            self.walls[max(r - 1, 0) : r + 1, max(c - 1, 0) : c + 1] = True

    def box(self, x0: float, y0: float, x1: float, y1: float) -> None:
        for a in ((x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)):
            self.line(*a)

    def save(self, name: str) -> None:
        data = np.where(self.walls, 100, 0).astype(np.int8)
        write_map(HERE / f"{name}.yaml", OccupancyGrid(data, RES, self.x0, self.y0), png=False)


def room(c: Canvas, x0: float, y0: float) -> None:
    """A 5 m x 4 m room with its door (1 m) in the bottom wall; furniture inside."""
    c.line(x0, y0, x0 + 2.0, y0)
    c.line(x0 + 3.0, y0, x0 + 5.0, y0)
    c.line(x0 + 5.0, y0, x0 + 5.0, y0 + 4.0)
    c.line(x0 + 5.0, y0 + 4.0, x0, y0 + 4.0)
    c.line(x0, y0 + 4.0, x0, y0)
    c.box(x0 + 0.8, y0 + 0.8, x0 + 1.2, y0 + 1.2)  # pillar
    c.box(x0 + 3.0, y0 + 2.5, x0 + 4.2, y0 + 3.1)  # table
    c.line(x0, y0 + 2.6, x0 + 1.4, y0 + 2.6)  # shelf from the left wall
    c.box(x0 + 4.3, y0 + 0.4, x0 + 4.7, y0 + 1.3)  # cupboard


def two_rooms() -> None:
    c = Canvas(17.0, 8.0, -2.0, -1.0)
    room(c, 0.0, 2.0)
    room(c, 8.0, 2.0)
    c.line(-1.0, 0.3, 14.0, 0.3)  # the corridor's far wall
    c.line(-1.0, 0.3, -1.0, 2.0)
    c.line(14.0, 0.3, 14.0, 2.0)
    c.line(-1.0, 2.0, 0.0, 2.0)
    c.line(5.0, 2.0, 8.0, 2.0)
    c.line(13.0, 2.0, 14.0, 2.0)
    c.save("two_rooms")


def ring() -> None:
    c = Canvas(18.0, 12.0, -1.0, -1.0)
    c.box(0.0, 0.0, 16.0, 10.0)
    c.box(2.0, 2.0, 14.0, 8.0)
    c.box(5.0, 0.0, 5.4, 0.4)  # pillars and niches along the outer wall
    c.box(9.5, 9.5, 10.3, 10.0)
    c.line(15.6, 4.0, 16.0, 4.4)
    c.box(0.0, 6.0, 0.5, 6.3)
    c.box(11.0, 1.6, 11.4, 2.0)  # ... and on the block
    c.box(3.0, 8.0, 3.6, 8.3)
    c.line(2.0, 4.5, 1.6, 5.0)
    c.box(13.6, 6.0, 14.0, 6.8)
    c.save("ring")


if __name__ == "__main__":
    two_rooms()
    ring()
