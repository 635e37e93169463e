"""A robot's map as locally rigid pieces: its submaps (or a map file cut into overlapping
squares), each a grid in its own frame with a pose in the robot's map frame, held to each
other by soft relative constraints.

A session's submaps are chained in the order they were made; a map file's pieces are held
to the pieces they overlap. A constraint's standard deviation grows with the distance it
spans (how far a local SLAM can drift, or a map file can be bent, over that distance):
close pieces stay rigid to each other, far ones may bend.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from merge_server.merging.fuse import fuse
from merge_server.merging.gridmap import GridMap
from merge_server.merging.se2 import Rigid2

__all__ = [
    "Link",
    "Submap",
    "Trajectory",
    "chain",
    "cut_pieces",
    "link_sigma",
    "render",
    "shared",
]


@dataclass(frozen=True, eq=False)
class Submap:
    grid: GridMap  # in the submap's own frame (its ``origin`` places the grid there)
    pose: Rigid2  # the submap's frame in its trajectory's map frame (the robot's estimate)

    def centre(self) -> tuple[float, float]:
        """Centroid of the submap's known cells (of its grid, if none is known) in the
        trajectory's map frame (metres)."""
        return self._centre

    @functools.cached_property
    def _centre(self) -> tuple[float, float]:
        h, w = self.grid.shape
        rows, cols = np.nonzero(self.grid.data >= 0)
        c = (cols.mean(), rows.mean()) if len(rows) else ((w - 1) / 2.0, (h - 1) / 2.0)
        m = self.pose.matrix() @ self.grid.pixel_to_map()
        x, y, _ = m @ np.array([c[0], c[1], 1.0])
        return float(x), float(y)

    def radius(self) -> float:
        """RMS distance of the submap's known cells from their centroid (metres; of its
        grid's cells if none is known): the size of the place it shows."""
        return self._radius

    def known_box(self) -> tuple[float, float, float, float]:
        """The bounding box (x0, y0, x1, y1) of the known cells in the submap's own frame
        (metres; of the whole grid if none is known)."""
        return self._box

    @functools.cached_property
    def _box(self) -> tuple[float, float, float, float]:
        h, w = self.grid.shape
        rows, cols = np.nonzero(self.grid.data >= 0)
        r0, r1, c0, c1 = (
            (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) if len(rows) else (0, h, 0, w)
        )
        px = np.array([[c0, r0, 1], [c1, r0, 1], [c0, r1, 1], [c1, r1, 1]], dtype=np.float64)
        px[:, :2] -= 0.5  # cell edges (pixel_to_map puts cell centres at integers)
        pts = (self.grid.pixel_to_map() @ px.T).T[:, :2]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @functools.cached_property
    def _radius(self) -> float:
        h, w = self.grid.shape
        rows, cols = np.nonzero(self.grid.data >= 0)
        if not len(rows):
            rows, cols = np.mgrid[0:h, 0:w].reshape(2, -1)
        var = float(rows.var() + cols.var())
        return math.sqrt(var) * self.grid.resolution


def shared(s: Submap, other: Submap, z: Rigid2) -> float:
    """The share of ``s``'s known-cell box that lies in ``other``'s, ``s`` at ``z`` in
    ``other``'s frame (its box's corners moved there, and their bounding box taken)."""
    x0, y0, x1, y1 = s.known_box()
    pts = z.apply(np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]]))
    a0, b0 = pts.min(axis=0)
    a1, b1 = pts.max(axis=0)
    o0, p0, o1, p1 = other.known_box()
    iw, ih = min(a1, o1) - max(a0, o0), min(b1, p1) - max(b0, p0)
    area = (a1 - a0) * (b1 - b0)
    return float(max(0.0, iw) * max(0.0, ih) / area) if area > 0 else 0.0


@dataclass(frozen=True)
class Link:
    """Submap ``j`` is at ``z`` in submap ``i``'s frame, with standard deviations
    ``sigma_xy`` (m) and ``sigma_theta`` (rad)."""

    i: int
    j: int
    z: Rigid2
    sigma_xy: float
    sigma_theta: float


@dataclass(frozen=True, eq=False)
class Trajectory:
    id: str
    submaps: tuple[Submap, ...]
    links: tuple[Link, ...]
    piecewise: bool = False  # a map file cut into pieces (not a robot's submap chain)

    def __post_init__(self) -> None:
        n = len(self.submaps)
        if n == 0:
            raise ValueError(f"trajectory {self.id!r} has no submaps")
        for k in self.links:
            if not (0 <= k.i < n and 0 <= k.j < n) or k.i == k.j:
                raise ValueError(f"trajectory {self.id!r}: link {k.i}->{k.j} out of 0..{n - 1}")

    @property
    def poses(self) -> list[Rigid2]:
        return [s.pose for s in self.submaps]


def link_sigma(
    distance: float, base_xy: float, per_metre_xy: float, base_theta: float, per_metre_theta: float
) -> tuple[float, float]:
    return base_xy + per_metre_xy * distance, base_theta + per_metre_theta * distance


def _link(subs: tuple[Submap, ...], i: int, j: int, sig: tuple[float, float, float, float]) -> Link:
    z = subs[i].pose.inverse() @ subs[j].pose
    (xi, yi), (xj, yj) = subs[i].centre(), subs[j].centre()
    sxy, sth = link_sigma(math.hypot(xj - xi, yj - yi), *sig)
    return Link(i, j, z, sxy, sth)


def chain(tid: str, submaps: list[Submap], sigma: tuple[float, float, float, float]) -> Trajectory:
    """A session: each submap held to the next (``sigma``: see :func:`link_sigma`)."""
    subs = tuple(submaps)
    return Trajectory(tid, subs, tuple(_link(subs, k, k + 1, sigma) for k in range(len(subs) - 1)))


def cut_pieces(
    tid: str,
    grid: GridMap,
    size: float,
    step: float,
    min_wall_cells: int,
    occupied_min: int,
    sigma: tuple[float, float, float, float],
) -> Trajectory:
    """A map file as overlapping ``size``-metre squares every ``step`` metres, keeping those
    with at least ``min_wall_cells`` occupied cells; each piece is held to every piece it
    overlaps. A map too small to cut is one piece."""
    r = grid.resolution
    h, w = grid.shape
    n, s = max(1, round(size / r)), max(1, round(step / r))
    starts_r = list(range(0, max(1, h - n + s), s)) if h > n else [0]
    starts_c = list(range(0, max(1, w - n + s), s)) if w > n else [0]
    boxes: list[tuple[int, int]] = []
    subs: list[Submap] = []
    for r0 in starts_r:
        for c0 in starts_c:
            d = grid.data[r0 : r0 + n, c0 : c0 + n]
            if int(np.count_nonzero(d >= occupied_min)) < min_wall_cells:
                continue
            pose = grid.origin @ Rigid2(c0 * r, r0 * r, 0.0)
            subs.append(Submap(GridMap(np.ascontiguousarray(d), r), pose))
            boxes.append((r0, c0))
    if not subs:
        subs, boxes = [Submap(GridMap(grid.data, r), grid.origin)], [(0, 0)]
    tsubs = tuple(subs)
    links = [
        _link(tsubs, i, j, sigma)
        for i in range(len(boxes))
        for j in range(i + 1, len(boxes))
        if abs(boxes[i][0] - boxes[j][0]) < n and abs(boxes[i][1] - boxes[j][1]) < n
    ]
    return Trajectory(tid, tsubs, tuple(links), piecewise=True)


def render(
    submaps: list[Submap], poses: list[Rigid2], resolution: float, frame: Rigid2 | None = None
) -> GridMap:
    """The submaps fused by log-odds at ``poses`` (each submap frame -> the output frame),
    on an axis-aligned lattice of ``resolution`` in that frame. ``frame`` (optional) is
    applied to every pose first (e.g. the inverse of a group's first pose)."""
    f = frame or Rigid2()
    at0 = f @ poses[0]
    r = resolution
    corner = Rigid2(math.floor(at0.x / r) * r, math.floor(at0.y / r) * r)
    lattice = GridMap(np.full((1, 1), -1, dtype=np.int8), resolution, corner)
    grids = {"": lattice} | {str(k): s.grid for k, s in enumerate(submaps)}
    at = {"": Rigid2()} | {str(k): f @ p for k, p in enumerate(poses)}
    return fuse(grids, at, "").grid
