"""Recovery search: a coarse correlative scan match over a window of poses, for when the
Gauss-Newton match from the prediction is poor (a fast turn, a kidnap, a long gap).

The map's occupied cells become a likelihood field (exp(-d^2/2) of the distance in cells
to the nearest occupied cell). Every rotation in the window is tried; translations are
searched coarse to fine on max-pooled copies of the field (each coarse value bounds the
finer ones it covers, as in Olson's multi-resolution correlative matching), keeping the
best candidates at each step. The best few distinct poses go back to Gauss-Newton.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from protocol.se2 import Pose, wrap
from robot_agent.slam.grid import LogOddsGrid

__all__ = ["Candidate", "correlative_search"]

F64 = NDArray[np.float64]
_DEPTH = 3  # coarsest translation step: 2**_DEPTH cells
_BEAM = 32  # candidates kept per refinement step
_MAX_POINTS = 120  # the search subsamples the scan to at most this many points


@dataclass(frozen=True)
class Candidate:
    pose: Pose
    score: float  # mean likelihood of the points, 0..1


def _field(grid: LogOddsGrid, c0: int, r0: int, c1: int, r1: int) -> NDArray[np.float32]:
    """Likelihood field of the grid's occupied cells in the window [r0:r1, c0:c1]; cells
    outside the grid are empty."""
    h, w = r1 - r0, c1 - c0
    free = np.ones((h, w), dtype=np.uint8)
    gc0, gr0 = max(c0, 0), max(r0, 0)
    gc1, gr1 = min(c1, grid.width), min(r1, grid.height)
    if gc1 > gc0 and gr1 > gr0:
        occ = grid.data[gr0:gr1, gc0:gc1] > 0.0
        free[gr0 - r0 : gr1 - r0, gc0 - c0 : gc1 - c0][occ] = 0
    d = np.asarray(cv2.distanceTransform(free, cv2.DIST_L2, 3), dtype=np.float32)
    np.minimum(d, 4.0, out=d)
    np.multiply(d, d, out=d)
    d *= np.float32(-0.5)
    return np.asarray(cv2.exp(d), dtype=np.float32)


def correlative_search(
    grid: LogOddsGrid,
    pts: F64,
    centre: Pose,
    window_xy: float,
    window_theta: float,
    keep: int,
) -> list[Candidate]:
    """Best poses for the base-frame points ``pts`` (2 x N, metres) within
    ``centre ± (window_xy, window_xy, window_theta)``, best first, at most ``keep``."""
    n = pts.shape[1]
    if n == 0:
        return []
    if n > _MAX_POINTS:
        pts = pts[:, np.linspace(0, n - 1, _MAX_POINTS).astype(np.intp)]
    r = grid.resolution
    reach = float(np.sqrt((pts * pts).sum(axis=0)).max())
    win = max(1, math.ceil(window_xy / r))
    block = 1 << _DEPTH
    margin = math.ceil(reach / r) + win + 2 * block + 2
    cu, cv = grid.world_to_map(centre[0], centre[1])
    cc, cr = math.floor(cu), math.floor(cv)
    c0, r0 = cc - margin, cr - margin
    size = 2 * margin + 1
    field = _field(grid, c0, r0, c0 + size, r0 + size)
    pyramid = [field]
    for k in range(1, _DEPTH + 1):  # level k: max over the 2^k x 2^k block at (x, y)
        kernel = np.ones((1 << k, 1 << k), dtype=np.uint8)
        pooled = cv2.dilate(field, kernel, anchor=(0, 0), borderValue=0.0)
        pyramid.append(np.asarray(pooled, dtype=np.float32))
    flat = [p.reshape(-1) for p in pyramid]

    # rotation steps move a point 10 m away by one cell (farther ones a bit more: the
    # search only has to land in the Gauss-Newton basin)
    dth = min(0.05, r / max(min(reach, 10.0), r))
    nrot = math.ceil(window_theta / dth)
    thetas = centre[2] + dth * np.arange(-nrot, nrot + 1)
    c, s = np.cos(thetas)[:, None], np.sin(thetas)[:, None]
    # base cell of each point for each rotation, relative to the window corner
    fu = (c * pts[0] - s * pts[1]) / r + (cu - cc) + margin
    fv = (s * pts[0] + c * pts[1]) / r + (cv - cr) + margin
    base = np.floor(fv).astype(np.intp) * size + np.floor(fu).astype(np.intp)  # (R, N)

    # coarsest: translations on a grid of blocks covering [-win, win]
    offs = np.arange(-win, win + 1, block)
    gx, gy = np.meshgrid(offs, offs)
    tx, ty = gx.reshape(-1), gy.reshape(-1)
    t_flat = ty * size + tx
    scores = np.take(flat[_DEPTH], base[:, :, None] + t_flat[None, None, :]).sum(axis=1)
    order = np.argsort(scores, axis=None)[::-1][:_BEAM]
    ri, ti = np.unravel_index(order, scores.shape)
    cand_r, cand_x, cand_y = ri, tx[ti], ty[ti]
    for k in range(_DEPTH - 1, -1, -1):  # split each block into its four children
        half = 1 << k
        kids_r = np.repeat(cand_r, 4)
        kids_x = np.repeat(cand_x, 4) + np.tile([0, half, 0, half], cand_r.size)
        kids_y = np.repeat(cand_y, 4) + np.tile([0, 0, half, half], cand_r.size)
        inside = (np.abs(kids_x) <= win) & (np.abs(kids_y) <= win)
        kids_r, kids_x, kids_y = kids_r[inside], kids_x[inside], kids_y[inside]
        idx = base[kids_r] + (kids_y * size + kids_x)[:, None]
        kid_scores = np.take(flat[k], idx).sum(axis=1)
        best = np.argsort(kid_scores)[::-1][: _BEAM if k else max(_BEAM, 4 * keep)]
        cand_r, cand_x, cand_y = kids_r[best], kids_x[best], kids_y[best]
        scores = kid_scores[best]

    out: list[Candidate] = []
    taken: list[tuple[int, int, int]] = []
    for i in range(cand_r.size):  # distinct poses only: > 2 cells or > 2 rotation steps apart
        key = (int(cand_x[i]), int(cand_y[i]), int(cand_r[i]))
        if any(
            abs(key[0] - o[0]) <= 2 and abs(key[1] - o[1]) <= 2 and abs(key[2] - o[2]) <= 2
            for o in taken
        ):
            continue
        taken.append(key)
        pose = (centre[0] + key[0] * r, centre[1] + key[1] * r, wrap(float(thetas[key[2]])))
        out.append(Candidate(pose, float(scores[i]) / pts.shape[1]))
        if len(out) >= keep:
            break
    return out
