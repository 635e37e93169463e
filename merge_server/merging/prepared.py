"""A grid made ready for merging, computed once per map update and reused for every pair.

The grid is resampled to the engine's working resolution (so maps of different resolution
are matched at scale 1); labels, the distance to the nearest wall (with the wall it is
nearest to), wall normals and verification samples are kept at that full resolution, and
coarser search levels (walls max-pooled) are built on demand and cached.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.gridmap import GridMap, pixel_to_map

__all__ = ["FREE", "OCC", "UNKNOWN", "PreparedMap", "SearchLevel", "prepare"]

UNKNOWN, FREE, OCC = 0, 1, 2


@dataclass(eq=False)
class SearchLevel:
    """Walls max-pooled by ``factor``; pixel ``x_s`` covers working pixels around
    ``factor * x_s + (factor - 1) / 2``."""

    factor: int
    occ: NDArray[np.uint8]
    clear: NDArray[np.uint8]  # free and away from every wall (where a wall would disagree)
    keypoints: NDArray[np.float64] | None = None
    descriptors: NDArray[np.uint8] | None = None
    spectrum: NDArray[np.float64] | None = None


@dataclass(eq=False)
class PreparedMap:
    labels: NDArray[np.uint8]  # UNKNOWN / FREE / OCC at working resolution
    to_map: NDArray[np.float64]  # working pixel -> map metres (3x3)
    resolution: float
    dist: NDArray[np.float32]  # distance to the nearest occupied pixel
    nearest: NDArray[np.int64]  # index into occ_pts of that pixel
    occ_pts: NDArray[np.float64]  # (N, 2) occupied pixels (x, y)
    normals: NDArray[np.float64]  # (N, 2) unit wall normals at occ_pts
    samples: NDArray[np.float64]  # (M, 2) verification samples (x, y)
    sample_labels: NDArray[np.uint8]
    sample_normals: NDArray[np.float64]  # wall normals of the occupied samples (zero for free)
    occ_weight: float  # occupied cells per occupied sample
    free_weight: float  # free cells per free sample
    known_cells: int
    levels: dict[int, SearchLevel] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.labels.shape[0]), int(self.labels.shape[1])

    def level(self, factor: int) -> SearchLevel:
        lv = self.levels.get(factor)
        if lv is None:
            clear = (self.labels == FREE) & (self.dist > 2.0 * factor)
            lv = SearchLevel(
                factor, max_pool(self.labels == OCC, factor), 1 - max_pool(~clear, factor)
            )
            self.levels[factor] = lv
        return lv


def max_pool(mask: NDArray[np.bool_], f: int) -> NDArray[np.uint8]:
    if f == 1:
        return mask.astype(np.uint8)
    h, w = mask.shape
    hp, wp = -(-h // f) * f, -(-w // f) * f
    pad = np.zeros((hp, wp), dtype=np.float32)
    pad[:h, :w] = mask
    area = cv2.resize(pad, (wp // f, hp // f), interpolation=cv2.INTER_AREA)
    return (area > 0.5 / (f * f)).astype(np.uint8)


def _labels(grid: GridMap, cfg: MergeConfig) -> NDArray[np.uint8]:
    d = grid.data
    lab = np.zeros(d.shape, dtype=np.uint8)
    lab[(d >= 0) & (d <= cfg.free_max)] = FREE
    lab[d >= cfg.occupied_min] = OCC
    return lab


def _resample(lab: NDArray[np.uint8], src_res: float, dst_res: float) -> NDArray[np.uint8]:
    s = dst_res / src_res  # source pixels per working pixel
    h, w = lab.shape
    size = (max(1, int(np.ceil(w / s))), max(1, int(np.ceil(h / s))))
    m = np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5]])
    flags = cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
    out = cv2.warpAffine(lab, m, size, flags=flags, borderValue=UNKNOWN)
    if s > 1.0:  # coarser working grid: keep thin walls (max-pool the occupied class)
        occ = cv2.warpAffine(
            cv2.dilate((lab == OCC).astype(np.uint8), np.ones((3, 3), np.uint8)),
            m,
            size,
            flags=flags,
            borderValue=0,
        )
        out[occ > 0] = OCC
    return np.asarray(out, dtype=np.uint8)


def _even(n: int, k: int) -> NDArray[np.int64]:
    """``k`` evenly spread indices of ``range(n)`` (all when ``n <= k``): deterministic."""
    if n <= k:
        return np.arange(n)
    return np.linspace(0, n - 1, k).astype(np.int64)


def _wall_normals(
    occ: NDArray[np.bool_], ys: NDArray[np.int64], xs: NDArray[np.int64]
) -> NDArray[np.float64]:
    """(N, 2) unit normals of the walls at (xs, ys) from the smoothed structure tensor (well
    defined on the ridge of a one-cell wall, where the plain gradient vanishes)."""
    blur = cv2.GaussianBlur(occ.astype(np.float32), (5, 5), 1.0)
    gx = cv2.Sobel(blur, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(blur, cv2.CV_32F, 0, 1, ksize=3)
    jxx = cv2.boxFilter(gx * gx, -1, (5, 5))[ys, xs]
    jxy = cv2.boxFilter(gx * gy, -1, (5, 5))[ys, xs]
    jyy = cv2.boxFilter(gy * gy, -1, (5, 5))[ys, xs]
    ang = 0.5 * np.arctan2(2 * jxy, jxx - jyy).astype(np.float64)
    return np.stack((np.cos(ang), np.sin(ang)), -1)


def prepare(grid: GridMap, resolution: float, cfg: MergeConfig) -> PreparedMap:
    """Everything the pairwise estimator needs of one grid, at working ``resolution``."""
    lab = _labels(grid, cfg)
    if abs(grid.resolution - resolution) > 1e-9 * resolution:
        lab = _resample(lab, grid.resolution, resolution)
    occ = lab == OCC
    src = np.where(occ, 0, 255).astype(np.uint8)
    h, w = lab.shape
    if occ.any():
        dist, lbl = cv2.distanceTransformWithLabels(
            src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
        )
        ys, xs = np.nonzero(occ)
        lut = np.zeros(int(lbl.max()) + 1, dtype=np.int64)
        lut[lbl[ys, xs]] = np.arange(len(xs))
        nearest = lut[lbl]
    else:
        dist = np.full((h, w), 1e6, dtype=np.float32)
        nearest = np.zeros((h, w), dtype=np.int64)
        ys, xs = np.zeros(0, np.int64), np.zeros(0, np.int64)
    occ_pts = np.stack((xs, ys), 1).astype(np.float64)
    normals = _wall_normals(occ, ys, xs)
    fy, fx = np.nonzero(lab == FREE)
    n_occ = min(len(xs), cfg.verify_points // 3)
    io, jf = _even(len(xs), n_occ), _even(len(fx), cfg.verify_points - n_occ)
    samples = np.concatenate((occ_pts[io], np.stack((fx[jf], fy[jf]), 1).astype(np.float64)))
    sample_labels = np.concatenate(
        (np.full(len(io), OCC, np.uint8), np.full(len(jf), FREE, np.uint8))
    )
    sample_normals = np.concatenate((normals[io], np.zeros((len(jf), 2))))
    return PreparedMap(
        labels=lab,
        to_map=pixel_to_map(resolution, grid.origin),
        resolution=resolution,
        dist=np.asarray(dist, dtype=np.float32),
        nearest=nearest,
        occ_pts=occ_pts,
        normals=normals,
        samples=samples,
        sample_labels=sample_labels,
        sample_normals=sample_normals,
        occ_weight=len(xs) / max(1, len(io)),
        free_weight=len(fx) / max(1, len(jf)),
        known_cells=int(len(xs) + len(fx)),
    )
