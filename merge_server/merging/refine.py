"""Sub-cell refinement of pairwise hypotheses: B's walls pulled onto A's walls by point-to-line
Gauss-Newton on A's squared wall distance, coarse to fine.

Half the gradient of the squared distance is the vector from the nearest wall point (exactly
so for a straight wall, even between pixels): its length is the point-to-line residual and
its direction the wall normal, so no correspondences are searched. Walls farther than a
shrinking capture distance are left out (they are not in A, or not yet near their match), so
partial overlap does not bias the fit. Many hypotheses are refined together, in one batch.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.prepared import PreparedMap, rescale

__all__ = ["align", "refine"]

SHRINK_STEPS = 3  # iterations over which the capture distance shrinks to its final value
_DX = np.array([0.0, 1.0, -1.0, 0.0, 0.0], dtype=np.float32)
_DY = np.array([0.0, 0.0, 0.0, 1.0, -1.0], dtype=np.float32)


def _sample(d2: NDArray[np.float32], q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Bilinear squared distance at the points ``q`` (..., 2) and at their 4 neighbours one
    pixel away: (..., 5)."""
    flat = q.reshape(-1, 2).astype(np.float32)
    mx = flat[:, :1] + _DX[None, :]
    my = flat[:, 1:] + _DY[None, :]
    s = cv2.remap(d2, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.asarray(s, dtype=np.float64).reshape(*q.shape[:-1], 5)


def _steps(
    qx: NDArray[np.float64],
    qy: NDArray[np.float64],
    vx: NDArray[np.float64],
    vy: NDArray[np.float64],
    w: NDArray[np.float64],
) -> NDArray[np.float64]:
    """For each hypothesis k, the rigid step (3x3) that best moves its points ``q[k]`` along
    their wall normals ``v / |v|`` by ``-|v|`` (weights ``w[k]``; linearised in the turn)."""
    r = np.sqrt(vx * vx + vy * vy)
    w = w * (r > 1e-3)  # on the wall: no normal, nothing to pull
    inv = 1.0 / np.maximum(r, 1e-9)
    nx, ny = vx * inv, vy * inv
    cnt = np.maximum(w.sum(1), 1.0)
    cx = (qx * w).sum(1) / cnt
    cy = (qy * w).sum(1) / cnt
    px, py = qx - cx[:, None], qy - cy[:, None]
    jac = np.stack((nx, ny, ny * px - nx * py), -1)  # (K, N, 3)
    jw = jac * w[..., None]
    jtj = np.matmul(jw.transpose(0, 2, 1), jac)
    scale = (w * (px * px + py * py)).sum(1) / cnt + 1.0
    jtj[:, 0, 0] += 1e-6 * cnt
    jtj[:, 1, 1] += 1e-6 * cnt
    jtj[:, 2, 2] += 1e-6 * cnt * scale
    jtr = np.matmul(jw.transpose(0, 2, 1), r[..., None])
    delta = -np.linalg.solve(jtj, jtr)[..., 0]
    delta[w.sum(1) < 3] = 0.0
    co, si = np.cos(delta[:, 2]), np.sin(delta[:, 2])
    out = np.zeros((len(qx), 3, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = co, -si, si, co
    out[:, 0, 2] = cx + delta[:, 0] - (co * cx - si * cy)
    out[:, 1, 2] = cy + delta[:, 1] - (si * cx + co * cy)
    out[:, 2, 2] = 1.0
    return out


def align(
    pts: NDArray[np.float64],
    d2: NDArray[np.float32],
    hs: NDArray[np.float64],
    *,
    capture: float,
    final: float,
    iterations: int,
) -> NDArray[np.float64]:
    """Refine the hypotheses ``hs`` (K, 3, 3: ``pts`` frame -> the field's frame) so ``pts``
    land on walls; ``d2`` is the squared distance to the nearest wall. The capture distance
    shrinks geometrically from ``capture`` to ``final`` over the first iterations."""
    cur = np.array(hs, dtype=np.float64)
    shrink = (final / capture) ** (1.0 / SHRINK_STEPS) if capture > final else 1.0
    thr = capture
    hh, ww = d2.shape
    x, y = pts[:, 0][None, :], pts[:, 1][None, :]
    for it in range(iterations):
        qx = cur[:, 0, 0, None] * x + cur[:, 0, 1, None] * y + cur[:, 0, 2, None]
        qy = cur[:, 1, 0, None] * x + cur[:, 1, 1, None] * y + cur[:, 1, 2, None]
        s = _sample(d2, np.stack((qx, qy), -1))
        vx, vy = 0.25 * (s[..., 1] - s[..., 2]), 0.25 * (s[..., 3] - s[..., 4])
        ok = (qx >= 0) & (qy >= 0) & (qx <= ww - 1) & (qy <= hh - 1) & (s[..., 0] <= thr * thr)
        step = _steps(qx, qy, vx, vy, ok.astype(np.float64))
        cur = step @ cur
        thr = max(final, thr * shrink)
        moved = np.abs(step[:, 1, 0]) * 100.0 + np.abs(step[:, :2, 2]).sum(1)
        if it >= SHRINK_STEPS and float(moved.max()) < 1e-2:
            break
    return cur


def _subsample(pts: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    if len(pts) <= n:
        return pts
    return pts[np.linspace(0, len(pts) - 1, n).astype(np.int64)]


def _schedule(from_factor: int, to_factor: int) -> list[int]:
    """The levels a refinement visits: every second power of two down to ``to_factor`` (a
    level-``4f`` fit is good to about a level-``f`` pixel or two, within capture)."""
    out = [max(from_factor, to_factor)]
    while out[-1] > to_factor:
        out.append(max(to_factor, out[-1] // 4))
    return out


def refine(
    a: PreparedMap,
    b: PreparedMap,
    hs: NDArray[np.float64],
    cfg: MergeConfig,
    *,
    from_factor: int = 1,
    to_factor: int = 1,
    aligned: bool = False,
) -> NDArray[np.float64]:
    """Refine hypotheses ``hs`` (K, 3, 3 or one 3x3; B working pixels -> A working pixels),
    starting at search level ``from_factor`` (where they are only good to a level pixel or
    two; ``aligned``: already refined there) and ending at level ``to_factor`` (1: the
    working resolution). Hypotheses come back unchanged when either map has too few walls."""
    one = hs.ndim == 2
    cur = hs[None] if one else hs
    levels = _schedule(from_factor, to_factor)
    if aligned:
        levels = levels[1:]
    if len(a.wall_pts) >= 10 and len(b.wall_pts) >= 10 and len(cur):
        prev = from_factor
        for f in levels:
            la, lb = a.level(f), b.level(f)
            last = f == 1
            final = cfg.wall_tolerance if last else 1.5
            hl = align(
                _subsample(lb.pts, cfg.icp_points if last else cfg.coarse_points),
                la.dist2,
                rescale(cur, 1, f),
                capture=max(3.0, 1.5 * prev / f, final),  # a pixel or two off after `prev`
                final=final,
                iterations=cfg.icp_iterations if last else cfg.coarse_iterations,
            )
            cur = rescale(hl, f, 1)
            prev = f
    return cur[0] if one else cur
