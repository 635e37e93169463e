"""Views of real maps with known transforms, and small synthetic maps, for merging tests."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from benchmarks.merge_views import CutPair, cut_pair
from merge_server.convert import from_occupancy
from merge_server.merging.gridmap import GridMap
from merge_server.merging.se2 import Rigid2, angle_diff
from protocol.grid import OccupancyGrid
from protocol.mapfile import read_map

DATA = Path(__file__).resolve().parents[2] / "data" / "maps"
WILLOW = DATA / "willow_garage" / "willow-full-0.05.yaml"
BOOKSTORE = DATA / "aws_bookstore" / "map.yaml"


def willow_pair(overlap: float, seed: int) -> CutPair:
    src = read_map(WILLOW)
    rng = np.random.default_rng(seed)
    for _ in range(10):
        p = cut_pair(src, overlap, rng)
        if p is not None:
            return p
    raise AssertionError("could not cut a pair")


def errors(est: Rigid2, truth: Rigid2, b: OccupancyGrid) -> tuple[float, float]:
    """(rotation error in degrees, translation error at B's centre in A cells)."""
    c = np.array(
        [[b.origin_x + b.width * b.resolution / 2, b.origin_y + b.height * b.resolution / 2]]
    )
    d = float(np.hypot(*(est.apply(c) - truth.apply(c))[0]))
    return math.degrees(abs(angle_diff(est.theta, truth.theta))), d / 0.05


def grid(g: OccupancyGrid) -> GridMap:
    return from_occupancy(g)


def square_room(size: int = 160, res: float = 0.05, origin: Rigid2 | None = None) -> GridMap:
    """A bare square room: any multiple of 90 degrees fits it onto itself."""
    d = np.full((size + 40, size + 40), -1, dtype=np.int8)
    d[20 : 20 + size, 20 : 20 + size] = 100
    d[22 : 18 + size, 22 : 18 + size] = 0
    return GridMap(d, res, origin or Rigid2())


def featureless(size: int = 200) -> GridMap:
    return GridMap(np.zeros((size, size), dtype=np.int8), 0.05)
