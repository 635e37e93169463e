"""Rigid fits between point sets: least squares (Kabsch) and 2-point RANSAC with several
hypotheses (sequential: the best model's inliers are removed and the search repeats)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["fit_rigid", "ransac_rigid"]


def fit_rigid(
    src: NDArray[np.float64], dst: NDArray[np.float64], weights: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """3x3 rotation+translation minimising ``sum w |R src + t - dst|^2``."""
    w = np.ones(len(src)) if weights is None else weights
    ws = w.sum()
    cs = (src * w[:, None]).sum(0) / ws
    cd = (dst * w[:, None]).sum(0) / ws
    s, d = src - cs, dst - cd
    sxx = (w * (s[:, 0] * d[:, 0] + s[:, 1] * d[:, 1])).sum()
    sxy = (w * (s[:, 0] * d[:, 1] - s[:, 1] * d[:, 0])).sum()
    th = np.arctan2(sxy, sxx)
    c, sn = np.cos(th), np.sin(th)
    t = cd - np.array([c * cs[0] - sn * cs[1], sn * cs[0] + c * cs[1]])
    return np.array([[c, -sn, t[0]], [sn, c, t[1]], [0.0, 0.0, 1.0]])


def _best_model(
    pa: NDArray[np.float64],
    pb: NDArray[np.float64],
    iterations: int,
    threshold: float,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]] | None:
    n = len(pa)
    i = rng.integers(0, n, iterations)
    j = rng.integers(0, n, iterations)
    va, vb = pa[j] - pa[i], pb[j] - pb[i]
    la, lb = np.hypot(va[:, 0], va[:, 1]), np.hypot(vb[:, 0], vb[:, 1])
    ok = (i != j) & (lb > 4 * threshold) & (np.abs(la - lb) < threshold)
    if not ok.any():
        return None
    i, j, va, vb = i[ok], j[ok], va[ok], vb[ok]
    th = np.arctan2(va[:, 1], va[:, 0]) - np.arctan2(vb[:, 1], vb[:, 0])
    c, s = np.cos(th), np.sin(th)
    tx = pa[i, 0] - (c * pb[i, 0] - s * pb[i, 1])
    ty = pa[i, 1] - (s * pb[i, 0] + c * pb[i, 1])
    # residuals of every match under every model: (models, matches)
    rx = c[:, None] * pb[None, :, 0] - s[:, None] * pb[None, :, 1] + tx[:, None] - pa[None, :, 0]
    ry = s[:, None] * pb[None, :, 0] + c[:, None] * pb[None, :, 1] + ty[:, None] - pa[None, :, 1]
    inl = rx * rx + ry * ry < threshold * threshold
    k = int(np.argmax(inl.sum(1)))
    mask = inl[k]
    m = fit_rigid(pb[mask], pa[mask])
    for _ in range(2):  # re-fit on the inliers of the least-squares model
        r = pb @ m[:2, :2].T + m[:2, 2] - pa
        mask = (r * r).sum(1) < threshold * threshold
        if mask.sum() < 2:
            return None
        m = fit_rigid(pb[mask], pa[mask])
    return m, mask


def ransac_rigid(
    pa: NDArray[np.float64],
    pb: NDArray[np.float64],
    *,
    iterations: int,
    threshold: float,
    min_inliers: int,
    hypotheses: int,
    seed: int = 0,
) -> list[tuple[NDArray[np.float64], int]]:
    """Up to ``hypotheses`` rigid models ``pb -> pa`` (3x3, with their inlier counts), best
    first; each has at least ``min_inliers`` matches not used by the ones before it."""
    rng = np.random.default_rng(seed)
    out: list[tuple[NDArray[np.float64], int]] = []
    left = np.ones(len(pa), dtype=bool)
    while len(out) < hypotheses and left.sum() >= max(min_inliers, 2):
        idx = np.nonzero(left)[0]
        res = _best_model(pa[idx], pb[idx], iterations, threshold, rng)
        if res is None:
            break
        m, mask = res
        if mask.sum() < min_inliers:
            break
        out.append((m, int(mask.sum())))
        left[idx[mask]] = False
    return out
