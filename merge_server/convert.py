"""Conversion between the wire/disk grid (protocol.OccupancyGrid) and the merging engine's."""

from __future__ import annotations

from merge_server.merging.gridmap import GridMap
from merge_server.merging.se2 import Rigid2
from protocol.grid import OccupancyGrid

__all__ = ["from_occupancy", "to_occupancy"]


def from_occupancy(g: OccupancyGrid) -> GridMap:
    return GridMap(g.data, g.resolution, Rigid2(g.origin_x, g.origin_y, g.origin_yaw))


def to_occupancy(g: GridMap) -> OccupancyGrid:
    o = g.origin
    return OccupancyGrid(g.data, g.resolution, o.x, o.y, o.theta)
