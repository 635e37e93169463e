"""Views of real maps with known transforms, and small synthetic maps, for merging tests."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from fleetmap.devtools.synthetic.merge_views import CutPair, cut_pair
from merge_server.convert import from_occupancy
from merge_server.merging.gridmap import GridMap
from merge_server.merging.se2 import Rigid2
from protocol.grid import OccupancyGrid
from protocol.mapfile import read_map
from protocol.se2 import wrap

DATA = Path(__file__).resolve().parents[2] / "data" / "maps"
WILLOW = DATA / "willow_garage" / "willow-full-0.05.yaml"
BOOKSTORE = DATA / "aws_bookstore" / "map.yaml"


@functools.cache
def _willow() -> OccupancyGrid:
    return read_map(WILLOW)


@functools.cache
def willow_pair(overlap: float, seed: int) -> CutPair:
    """A cut pair of the Willow Garage map (cached: ray casting is the slow part; callers
    must not modify the arrays)."""
    src = _willow()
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
    return math.degrees(abs(wrap(est.theta - truth.theta))), d / 0.05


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


def walls_map(segments: list[tuple[int, int, int, int]], size: int = 200) -> GridMap:
    """A synthetic map: free inside ``size``, walls along the given axis-aligned segments
    (x0, y0, x1, y1 in cells, inclusive), unknown outside a one-cell border."""
    d = np.zeros((size, size), dtype=np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = -1
    for x0, y0, x1, y1 in segments:
        d[min(y0, y1) : max(y0, y1) + 1, min(x0, x1) : max(x0, x1) + 1] = 100
    return GridMap(d, 0.05)


def l_room() -> GridMap:
    """An L-shaped room with a pillar: no symmetry, walls in both directions."""
    return walls_map(
        [
            (20, 20, 180, 20),
            (20, 20, 20, 180),
            (20, 180, 100, 180),
            (100, 100, 100, 180),
            (100, 100, 180, 100),
            (180, 20, 180, 100),
            (50, 50, 60, 60),
        ]
    )
