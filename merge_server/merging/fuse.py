"""Fusion of placed grids into one global grid by summing log-odds (not a cell-wise max).

Unknown contributes nothing, so a cell no robot has seen stays unknown; robots that agree
reinforce each other; a cell one robot saw free and another occupied ends near 50 % and is
flagged in ``conflict``. The global lattice is the reference grid's own (same resolution,
orientation and cell boundaries), so the reference map's cells never move and the merged map
only grows at its edges as robots explore.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from merge_server.merging.gridmap import GridMap, pixel_to_map
from merge_server.merging.se2 import Rigid2
from protocol.grid import FREE_MAX, OCCUPIED_MIN

__all__ = ["FusedMap", "fuse"]

P_MIN, P_MAX = 0.05, 0.95  # how sure one robot's cell can make the fused cell


@dataclass(frozen=True, eq=False)
class FusedMap:
    grid: GridMap  # in the reference robot's map frame
    conflict: NDArray[np.bool_]  # seen free by one robot and occupied by another
    layers: dict[str, NDArray[np.int8]]  # each robot's grid resampled onto the global lattice


def _corners(g: GridMap, pose: Rigid2) -> NDArray[np.float64]:
    h, w = g.shape
    px = np.array([[-0.5, -0.5, 1], [w - 0.5, -0.5, 1], [-0.5, h - 0.5, 1], [w - 0.5, h - 0.5, 1]])
    return np.asarray((pose.matrix() @ g.pixel_to_map() @ px.T).T[:, :2], dtype=np.float64)


def fuse(
    grids: dict[str, GridMap],
    poses: dict[str, Rigid2],
    reference: str,
    *,
    occupied_min: int = OCCUPIED_MIN,
    free_max: int = FREE_MAX,
) -> FusedMap:
    """Fuse the grids of every robot in ``poses`` (robot map frame -> reference map frame)."""
    ref = grids[reference]
    r = ref.resolution
    to_ref_px = np.linalg.inv(ref.pixel_to_map())
    pts = np.concatenate([_corners(grids[k], poses[k]) for k in poses])
    px = (to_ref_px[:2, :2] @ pts.T).T + to_ref_px[:2, 2]
    c0, r0 = (math.floor(v + 0.5) for v in px.min(0))
    c1, r1 = (math.ceil(v - 0.5) for v in px.max(0))
    w, h = c1 - c0 + 1, r1 - r0 + 1
    origin = ref.origin @ Rigid2(c0 * r, r0 * r, 0.0)
    k_out = pixel_to_map(r, origin)
    logodds = np.zeros((h, w), dtype=np.float32)
    known = np.zeros((h, w), dtype=bool)
    says_occ = np.zeros((h, w), dtype=bool)
    says_free = np.zeros((h, w), dtype=bool)
    layers: dict[str, NDArray[np.int8]] = {}
    for k, pose in poses.items():
        g = grids[k]
        m = np.linalg.inv(g.pixel_to_map()) @ pose.inverse().matrix() @ k_out
        warped = cv2.warpAffine(
            g.data.view(np.uint8),
            m[:2],
            (w, h),
            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
            borderValue=255,
        ).view(np.int8)
        layers[k] = warped
        seen = warped >= 0
        p = np.clip(warped.astype(np.float32) / 100.0, P_MIN, P_MAX)
        logodds[seen] += np.log(p[seen] / (1.0 - p[seen]))
        known |= seen
        says_occ |= warped >= occupied_min
        says_free |= seen & (warped <= free_max)
    prob = 1.0 / (1.0 + np.exp(-logodds))
    out = np.rint(100.0 * prob).astype(np.int16)
    out[out <= round(100 * P_MIN)] = 0
    out[out >= round(100 * P_MAX)] = 100
    out[~known] = -1
    return FusedMap(GridMap(out.astype(np.int8), r, origin), says_occ & says_free, layers)
