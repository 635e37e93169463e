"""Sub-cell refinement of a pairwise hypothesis: ICP of B's occupied cells onto A's walls,
point-to-point first (wide capture), then point-to-line (accurate along walls)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.prepared import PreparedMap
from merge_server.merging.rigid import fit_rigid

__all__ = ["icp"]


def _lookup(
    a: PreparedMap, q: NDArray[np.float64]
) -> tuple[NDArray[np.bool_], NDArray[np.float32], NDArray[np.int64]]:
    h, w = a.shape
    xi = np.rint(q[:, 0]).astype(np.int64)
    yi = np.rint(q[:, 1]).astype(np.int64)
    inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
    xi, yi = np.where(inside, xi, 0), np.where(inside, yi, 0)
    return inside, a.dist[yi, xi], a.nearest[yi, xi]


def _point_to_line(
    src: NDArray[np.float64], dst: NDArray[np.float64], nrm: NDArray[np.float64]
) -> NDArray[np.float64] | None:
    c = src.mean(0)
    p = src - c
    jac = np.stack((nrm[:, 0], nrm[:, 1], nrm[:, 1] * p[:, 0] - nrm[:, 0] * p[:, 1]), 1)
    r = ((dst - src) * nrm).sum(1)
    jtj = jac.T @ jac + np.diag([1e-6, 1e-6, 1e-6 * len(p)])
    try:
        tx, ty, th = np.linalg.solve(jtj, jac.T @ r)
    except np.linalg.LinAlgError:
        return None
    co, si = np.cos(th), np.sin(th)
    rot = np.array([[co, -si], [si, co]])
    t = c + np.array([tx, ty]) - rot @ c
    return np.array([[co, -si, t[0]], [si, co, t[1]], [0.0, 0.0, 1.0]])


def icp(
    a: PreparedMap,
    b: PreparedMap,
    h: NDArray[np.float64],
    cfg: MergeConfig,
    *,
    capture: float = 8.0,
) -> NDArray[np.float64]:
    """Refine ``h`` (B working pixels -> A working pixels, 3x3). Returns ``h`` unchanged when
    too few walls are close enough to pull on it."""
    if len(a.occ_pts) < 10 or len(b.occ_pts) < 10:
        return h
    idx = np.linspace(0, len(b.occ_pts) - 1, min(cfg.icp_points, len(b.occ_pts))).astype(np.int64)
    pts = b.occ_pts[idx]
    cur = h.copy()
    n = cfg.icp_iterations
    for it in range(n):
        q = pts @ cur[:2, :2].T + cur[:2, 2]
        inside, d, near = _lookup(a, q)
        thr = max(cfg.wall_tolerance, capture * (0.75**it))
        sel = inside & (d <= thr)
        if sel.sum() < 10:
            break
        dst = a.occ_pts[near[sel]]
        if it < n // 2:
            step = fit_rigid(q[sel], dst)
        else:
            maybe = _point_to_line(q[sel], dst, a.normals[near[sel]])
            if maybe is None:
                break
            step = maybe
        cur = step @ cur
        if abs(step[1, 0]) < 1e-5 and abs(step[0, 2]) + abs(step[1, 2]) < 1e-3 and it >= n // 2:
            break
    return cur
