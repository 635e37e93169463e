"""Rigid fits between point sets: least squares (Kabsch), and a 2-point RANSAC guided by
the rotation each putative match implies on its own, for several hypotheses (the best
model's inliers are removed and the search repeats)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import wrap_array

__all__ = ["fit_rigid", "guided_ransac"]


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


def guided_ransac(
    pa: NDArray[np.float64],
    pb: NDArray[np.float64],
    turn: NDArray[np.float64],
    *,
    samples: int,
    threshold: float,
    angle_tolerance: float,
    min_inliers: int,
    hypotheses: int,
    seed: int = 0,
) -> list[tuple[NDArray[np.float64], int]]:
    """Rigid models ``pb -> pa`` from putative matches that are mostly wrong (each B point
    may come with several A candidates), guided by the rotation each match implies on its
    own (``turn``: the keypoints' orientation difference, good to a few tens of degrees).

    Pairs of matches are drawn at random; a pair proposes a model only when its two
    segments have the same length and both matches' own turns agree with the segment's
    turn, which rejects nearly every pair with an outlier before any model is scored. The
    best-supported model (inliers: within ``threshold`` and turning the same way) is
    refitted, its matches removed, and the search repeats for the next hypothesis."""
    rng = np.random.default_rng(seed)
    n = len(pa)
    out: list[tuple[NDArray[np.float64], int]] = []
    if n < 2:
        return out
    i = rng.integers(0, n, samples)
    j = rng.integers(0, n, samples)
    ax, ay, bx, by = (np.ascontiguousarray(v) for v in (pa[:, 0], pa[:, 1], pb[:, 0], pb[:, 1]))
    vax, vay = np.take(ax, j) - np.take(ax, i), np.take(ay, j) - np.take(ay, i)
    vbx, vby = np.take(bx, j) - np.take(bx, i), np.take(by, j) - np.take(by, i)
    la, lb = np.sqrt(vax * vax + vay * vay), np.sqrt(vbx * vbx + vby * vby)
    ok = np.flatnonzero((lb > 4 * threshold) & (np.abs(la - lb) < threshold) & (i != j))
    i, j = i[ok], j[ok]
    th = np.arctan2(vay[ok], vax[ok]) - np.arctan2(vby[ok], vbx[ok])
    ok2 = (np.abs(wrap_array(turn[i] - th)) < angle_tolerance) & (
        np.abs(wrap_array(turn[j] - th)) < angle_tolerance
    )
    i, th = i[ok2], th[ok2]
    if len(i) == 0:
        return out
    c, s = np.cos(th), np.sin(th)
    tx = pa[i, 0] - (c * pb[i, 0] - s * pb[i, 1])
    ty = pa[i, 1] - (s * pb[i, 0] + c * pb[i, 1])
    rx = c[:, None] * pb[None, :, 0] - s[:, None] * pb[None, :, 1] + tx[:, None] - pa[None, :, 0]
    ry = s[:, None] * pb[None, :, 0] + c[:, None] * pb[None, :, 1] + ty[:, None] - pa[None, :, 1]
    ct, st, cos_tol = np.cos(turn), np.sin(turn), np.cos(angle_tolerance)
    inl = (rx * rx + ry * ry < threshold * threshold) & (
        c[:, None] * ct[None, :] + s[:, None] * st[None, :] > cos_tol
    )
    live = np.ones(n, dtype=bool)
    while len(out) < hypotheses:
        counts = (inl & live[None, :]).sum(1)
        best = int(np.argmax(counts))
        if counts[best] < min_inliers:
            break
        mask = inl[best] & live
        m = fit_rigid(pb[mask], pa[mask])
        for _ in range(2):  # re-fit on the inliers of the least-squares model
            r = pb @ m[:2, :2].T + m[:2, 2] - pa
            cm, sm = m[0, 0], m[1, 0]
            refit = ((r * r).sum(1) < threshold * threshold) & live & (cm * ct + sm * st > cos_tol)
            if refit.sum() < min_inliers:
                break
            mask = refit
            m = fit_rigid(pb[mask], pa[mask])
        out.append((m, int(mask.sum())))
        live &= ~mask
    return out
