"""A grid made ready for merging, computed once per map update and reused for every pair.

The grid is resampled to the engine's working resolution (so maps of different resolution
are matched at scale 1) and cropped to its known cells. Walls are its occupied cells minus
speckle (isolated hits from noise or passing people, which no other map would repeat); the
distance to the nearest wall, verification samples and, on demand, coarser search levels,
ORB features and the Hough spectrum are kept with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.gridmap import GridMap, pixel_to_map

__all__ = ["FREE", "OCC", "UNKNOWN", "Level", "PreparedMap", "max_pool", "prepare", "rescale"]

UNKNOWN, FREE, OCC = 0, 1, 2
FRONT_REACH = 3  # pixels: how far to each side of a wall its free side is looked for
SPECKLE = 2  # an occupied cell with at most this many occupied cells in its 5x5 window


@dataclass(eq=False)
class Level:
    """The map at ``1/factor`` of the working resolution: level pixel ``x_l`` covers working
    pixels ``factor * x_l .. factor * x_l + factor - 1`` (centre ``factor * x_l + (f-1)/2``).
    The distance fields and wall points are computed when first used."""

    factor: int
    walls: NDArray[np.uint8]  # 1 where any covered working pixel is a wall
    clear: NDArray[np.uint8]  # 1 where every covered working pixel is clear free space
    _dist: NDArray[np.float32] | None = None
    _dist2: NDArray[np.float32] | None = None
    _pts: NDArray[np.float64] | None = None

    @property
    def dist(self) -> NDArray[np.float32]:
        """Distance to the nearest level wall, in level pixels."""
        if self._dist is None:
            self._dist = _distance(self.walls.astype(bool))
        return self._dist

    @property
    def dist2(self) -> NDArray[np.float32]:
        """The squared distance (smooth across walls, for the refinement)."""
        if self._dist2 is None:
            self._dist2 = np.asarray(self.dist * self.dist, dtype=np.float32)
        return self._dist2

    @property
    def pts(self) -> NDArray[np.float64]:
        """(N, 2) wall pixels (x, y)."""
        if self._pts is None:
            ys, xs = np.nonzero(self.walls)
            self._pts = np.stack((xs, ys), 1).astype(np.float64)
        return self._pts


@dataclass(eq=False)
class PreparedMap:
    labels: NDArray[np.uint8]  # UNKNOWN / FREE / OCC at working resolution
    walls: NDArray[np.bool_]  # occupied and not speckle
    to_map: NDArray[np.float64]  # working pixel -> map metres (3x3)
    resolution: float
    dist: NDArray[np.float32]  # distance to the nearest wall (working pixels)
    wall_pts: NDArray[np.float64]  # (N, 2) wall pixels (x, y)
    samples: NDArray[np.float64]  # (M, 2) verification samples (x, y): walls, then free
    n_wall_samples: int
    fronts: NDArray[np.float64]  # (n_wall_samples, 2) unit vectors to each wall's free side
    normals: NDArray[np.float64]  # (n_wall_samples, 2) unit wall normals (the front where
    # the wall was seen from one side, else the walls' own orientation)
    wall_weight: float  # wall cells per wall sample
    free_weight: float  # free cells per free sample
    known_cells: int
    clear_margin: float  # free cells at least this far from a wall are "clear"
    cache: dict[object, object] = field(default_factory=dict)  # levels, features, spectrum

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.labels.shape[0]), int(self.labels.shape[1])

    @property
    def wall_samples(self) -> NDArray[np.float64]:
        return self.samples[: self.n_wall_samples]

    @property
    def free_samples(self) -> NDArray[np.float64]:
        return self.samples[self.n_wall_samples :]

    def level(self, factor: int) -> Level:
        """The map at ``1/factor`` of the working resolution (a power of two), built from
        the next finer level (max-pooling composes) and cached."""
        lv = self.cache.get(("level", factor))
        if isinstance(lv, Level):
            return lv
        if factor == 1:
            clear = (self.labels == FREE) & (self.dist > self.clear_margin)
            lv = Level(1, self.walls.astype(np.uint8), clear.astype(np.uint8))
            lv._dist, lv._pts = self.dist, self.wall_pts
        else:
            finer = self.level(factor // 2)
            walls = max_pool(finer.walls.astype(bool), 2)
            lv = Level(factor, walls, 1 - max_pool(finer.clear == 0, 2))
        self.cache[("level", factor)] = lv
        return lv


def rescale(h: NDArray[np.float64], f_from: int, f_to: int) -> NDArray[np.float64]:
    """A transform between level-``f_from`` pixels as one between level-``f_to`` pixels."""
    if f_from == f_to:
        return h
    # level-f pixel x covers working pixels around f * x + (f - 1) / 2
    s_from = np.array([[f_from, 0.0, (f_from - 1) / 2], [0.0, f_from, (f_from - 1) / 2], [0, 0, 1]])
    s_to = np.array([[f_to, 0.0, (f_to - 1) / 2], [0.0, f_to, (f_to - 1) / 2], [0, 0, 1]])
    return np.asarray(np.linalg.inv(s_to) @ s_from @ h @ np.linalg.inv(s_from) @ s_to)


def max_pool(mask: NDArray[np.bool_], f: int) -> NDArray[np.uint8]:
    """1 where any pixel of the ``f x f`` block is set (blocks past the edge are padded)."""
    if f == 1:
        return mask.astype(np.uint8)
    h, w = mask.shape
    hp, wp = -(-h // f) * f, -(-w // f) * f
    pad = np.zeros((hp, wp), dtype=np.float32)
    pad[:h, :w] = mask
    area = cv2.resize(pad, (wp // f, hp // f), interpolation=cv2.INTER_AREA)
    return (area > 0.5 / (f * f)).astype(np.uint8)


def _distance(walls: NDArray[np.bool_]) -> NDArray[np.float32]:
    if not walls.any():
        return np.full(walls.shape, 1e4, dtype=np.float32)
    src = np.where(walls, 0, 255).astype(np.uint8)
    return np.asarray(cv2.distanceTransform(src, cv2.DIST_L2, 5), dtype=np.float32)


def _labels(data: NDArray[np.int8], cfg: MergeConfig) -> NDArray[np.uint8]:
    lab = np.zeros(data.shape, dtype=np.uint8)
    lab[(data >= 0) & (data <= cfg.free_max)] = FREE
    lab[data >= cfg.occupied_min] = OCC
    return lab


def _resample(
    lab: NDArray[np.uint8], walls: NDArray[np.bool_], src_res: float, dst_res: float
) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """Labels and walls at ``dst_res`` (nearest cell; onto a coarser grid, walls are
    max-pooled so thin ones survive)."""
    s = dst_res / src_res  # source pixels per working pixel
    h, w = lab.shape
    size = (max(1, math.ceil(w / s)), max(1, math.ceil(h / s)))
    m = np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5]])
    flags = cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
    out = cv2.warpAffine(lab, m, size, flags=flags, borderValue=UNKNOWN)
    wu = walls.astype(np.uint8)
    if s > 1.0:
        wu = np.asarray(cv2.dilate(wu, np.ones((3, 3), np.uint8)), dtype=np.uint8)
    wout = cv2.warpAffine(wu, m, size, flags=flags, borderValue=0) > 0
    out[wout] = OCC
    return np.asarray(out, dtype=np.uint8), np.asarray(wout, dtype=np.bool_)


def _crop(lab: NDArray[np.uint8]) -> tuple[NDArray[np.uint8], int, int]:
    """``lab`` cut to its known cells plus a one-cell border: (cropped, row0, col0)."""
    rows = np.flatnonzero(lab.any(axis=1))
    cols = np.flatnonzero(lab.any(axis=0))
    if len(rows) == 0:
        return lab, 0, 0
    r0, c0 = max(0, int(rows[0]) - 1), max(0, int(cols[0]) - 1)
    r1, c1 = int(rows[-1]) + 2, int(cols[-1]) + 2
    return lab[r0:r1, c0:c1], r0, c0


def _despeckle(occ: NDArray[np.bool_]) -> NDArray[np.bool_]:
    o = occ.astype(np.uint8)
    n = cv2.boxFilter(o, -1, (5, 5), normalize=False, borderType=cv2.BORDER_CONSTANT)
    return occ & (n > SPECKLE)


def _even(n: int, k: int) -> NDArray[np.int64]:
    """``k`` evenly spread indices of ``range(n)`` (all when ``n <= k``): deterministic."""
    if n <= k:
        return np.arange(n)
    return np.linspace(0, n - 1, k).astype(np.int64)


def _free_lattice(
    lab: NDArray[np.uint8], free_cells: int, k: int
) -> tuple[NDArray[np.float64], float]:
    """About ``k`` free cells on a regular lattice (cheap on big maps) and the free cells
    each stands for."""
    step = max(1, int(math.sqrt(max(1, free_cells) / max(1, k))))
    sub = lab[step // 2 :: step, step // 2 :: step] == FREE
    fy, fx = np.nonzero(sub)
    pts = np.stack((fx * step + step // 2, fy * step + step // 2), 1).astype(np.float64)
    return pts, free_cells / max(1, len(pts))


def _fronts(lab: NDArray[np.uint8], pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """For each wall pixel, the unit vector towards the free space it was seen from (zero
    where free space is on both sides or neither): the side a lidar looked at it from."""
    if not len(pts):
        return np.zeros((0, 2))
    free = cv2.boxFilter((lab == FREE).astype(np.float32), -1, (5, 5))
    h, w = free.shape
    x, y = pts[:, 0].astype(np.int64), pts[:, 1].astype(np.int64)
    r = FRONT_REACH
    gx = free[y, np.minimum(x + r, w - 1)] - free[y, np.maximum(x - r, 0)]
    gy = free[np.minimum(y + r, h - 1), x] - free[np.maximum(y - r, 0), x]
    g = np.stack((gx, gy), 1).astype(np.float64)
    n = np.hypot(g[:, 0], g[:, 1])
    out = np.zeros_like(g)
    ok = n > 0.3
    out[ok] = g[ok] / n[ok, None]
    return out


def _normals(walls: NDArray[np.bool_], pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit normals of the walls at ``pts``: across the principal axis of the wall cells in
    a 7x7 window (a straight wall's cells spread along it)."""
    if not len(pts):
        return np.zeros((0, 2))
    h, w = walls.shape
    x, y = pts[:, 0].astype(np.int64), pts[:, 1].astype(np.int64)
    off = np.arange(-3, 4)
    oy, ox = np.meshgrid(off, off, indexing="ij")
    yy = np.clip(y[:, None] + oy.ravel()[None], 0, h - 1)
    xx = np.clip(x[:, None] + ox.ravel()[None], 0, w - 1)
    m = walls[yy, xx].astype(np.float64)
    n = np.maximum(m.sum(1), 1.0)
    mx, my = (m * ox.ravel()).sum(1) / n, (m * oy.ravel()).sum(1) / n
    sxx = (m * ox.ravel() ** 2).sum(1) / n - mx * mx
    syy = (m * oy.ravel() ** 2).sum(1) / n - my * my
    sxy = (m * (ox * oy).ravel()).sum(1) / n - mx * my
    along = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    return np.stack((-np.sin(along), np.cos(along)), 1)


def _complete(
    fronts: NDArray[np.float64], walls: NDArray[np.bool_], pts: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Wall normals: the front where a wall was seen from one side, else its own axis."""
    out = fronts.copy()
    two_sided = ~fronts.any(1)
    out[two_sided] = _normals(walls, pts[two_sided])
    return out


def prepare(grid: GridMap, resolution: float, cfg: MergeConfig) -> PreparedMap:
    """Everything the pairwise estimator needs of one grid, at working ``resolution``."""
    lab = _labels(grid.data, cfg)
    walls = _despeckle(lab == OCC)
    if abs(grid.resolution - resolution) > 1e-9 * resolution:
        lab, walls = _resample(lab, walls, grid.resolution, resolution)
    lab, r0, c0 = _crop(lab)
    walls = walls[r0 : r0 + lab.shape[0], c0 : c0 + lab.shape[1]]
    dist = _distance(walls)
    ys, xs = np.nonzero(walls)
    wall_pts = np.stack((xs, ys), 1).astype(np.float64)
    free_cells = int(np.count_nonzero(lab == FREE))
    n_walls = min(len(xs), cfg.verify_points // 3)
    wi = _even(len(xs), n_walls)
    free_pts, free_weight = _free_lattice(lab, free_cells, cfg.verify_points - n_walls)
    fronts = _fronts(lab, wall_pts[wi])
    to_map = pixel_to_map(resolution, grid.origin) @ np.array(
        [[1.0, 0.0, c0], [0.0, 1.0, r0], [0.0, 0.0, 1.0]]
    )
    return PreparedMap(
        labels=lab,
        walls=walls,
        to_map=np.asarray(to_map, dtype=np.float64),
        resolution=resolution,
        dist=dist,
        wall_pts=wall_pts,
        samples=np.concatenate((wall_pts[wi], free_pts)),
        n_wall_samples=len(wi),
        fronts=fronts,
        normals=_complete(fronts, walls, wall_pts[wi]),
        wall_weight=len(xs) / max(1, len(wi)),
        free_weight=free_weight,
        known_cells=int(np.count_nonzero(lab)),
        clear_margin=2.0 * cfg.wall_tolerance,
    )
