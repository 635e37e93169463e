"""The second estimator, after Carpin (Autonomous Robots 2008): rotation candidates from the
circular cross-correlation of the two maps' Hough spectra, and for each candidate the best
translations from a 2-D correlation of the maps (by FFT) at a coarse search level. The
correlation rewards walls on walls and penalises walls on the other map's clear free space,
both ways round, so it already prefers placements the verification will agree with. Works
where walls are long and straight but corners are few, which is where ORB finds too little.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from merge_server.merging.prepared import Level, PreparedMap

__all__ = ["BINS", "correlate", "hough_spectrum", "rotation_candidates"]

BINS = 360  # over [0, pi): half a degree; the spectrum is pi-periodic
CONFLICT = 2.0  # weight of a wall on clear free space against a wall on a wall


def hough_spectrum(pm: PreparedMap, max_points: int = 1200) -> NDArray[np.float64]:
    """``HS(theta) = sum_rho HT(rho, theta)^2`` of the walls, normalised; cached."""
    spec = pm.cache.get("spectrum")
    if isinstance(spec, np.ndarray):
        return spec
    pts = pm.wall_pts
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(np.int64)]
    pts = pts - pts.mean(0) if len(pts) else pts  # keeps |rho| small: fewer bins
    th = np.arange(BINS) * (math.pi / BINS)
    cs = np.stack((np.cos(th), np.sin(th))).astype(np.float32)
    rho = pts.astype(np.float32) @ cs
    r0 = int(np.abs(rho).max()) + 1 if len(pts) else 1
    idx = (rho + (r0 + 0.5)).astype(np.int64) * BINS + np.arange(BINS)[None]
    ht = np.bincount(idx.ravel(), minlength=(2 * r0 + 2) * BINS).astype(np.float64)
    hs = np.asarray((ht * ht).reshape(-1, BINS).sum(0), dtype=np.float64)
    total = float(hs.sum())
    out = hs / total if total > 0 else hs
    pm.cache["spectrum"] = out
    return out


def rotation_candidates(
    spec_a: NDArray[np.float64], spec_b: NDArray[np.float64], n: int
) -> list[float]:
    """Rotations (rad) of B that line its wall directions up with A's: the ``n`` highest
    local maxima of the spectra's circular cross-correlation (interpolated between bins),
    each with its 180-degree twin."""
    corr = np.real(np.fft.ifft(np.fft.fft(spec_a) * np.conj(np.fft.fft(spec_b))))
    prev, nxt = np.roll(corr, 1), np.roll(corr, -1)
    peaks = np.flatnonzero((corr >= prev) & (corr > nxt))
    peaks = peaks[np.argsort(-corr[peaks])][:n]
    out = []
    for k in peaks:
        den = prev[k] - 2 * corr[k] + nxt[k]
        frac = 0.5 * (prev[k] - nxt[k]) / den if den < 0 else 0.0
        th = (float(k) + float(frac)) * math.pi / BINS
        out += [th, th + math.pi]
    return out


def _wall_field(walls: NDArray[np.uint8]) -> NDArray[np.float32]:
    """Walls softened so that a wall one cell off still counts (about 1 on the wall)."""
    soft = cv2.GaussianBlur(walls.astype(np.float32), (0, 0), 0.8) * 2.0
    return np.asarray(np.minimum(soft, 1.0), dtype=np.float32)


def _spectrum(img: NDArray[np.float32], size: tuple[int, int]) -> NDArray[np.float32]:
    pad = np.zeros(size, dtype=np.float32)
    pad[: img.shape[0], : img.shape[1]] = img
    return np.asarray(cv2.dft(pad, flags=cv2.DFT_COMPLEX_OUTPUT), dtype=np.float32)


def correlate(
    la: Level, lb: Level, thetas: list[float], peaks: int
) -> list[tuple[float, NDArray[np.float64]]]:
    """For B turned by each of ``thetas``: its ``peaks`` best translations, as (correlation
    in wall cells, level-pixel 3x3 transform B -> A), over every rotation."""
    if not la.walls.any() or not lb.walls.any():
        return []
    ha, wa = la.walls.shape
    hb, wb = lb.walls.shape
    side = math.ceil(math.hypot(hb, wb)) + 2
    size = (cv2.getOptimalDFTSize(ha + side), cv2.getOptimalDFTSize(wa + side))
    wall_a = la.walls.astype(np.float32)
    fp = _spectrum(_wall_field(la.walls) - CONFLICT * la.clear.astype(np.float32), size)
    fq = _spectrum(CONFLICT * wall_a, size)
    wall_b = lb.walls.astype(np.float32)
    clear_b = lb.clear.astype(np.float32)
    cb = np.array([(wb - 1) / 2, (hb - 1) / 2])
    out: list[tuple[float, NDArray[np.float64]]] = []
    for theta in thetas:
        c, s = math.cos(theta), math.sin(theta)
        m = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        m[:2, 2] = (side - 1) / 2 - m[:2, :2] @ cb
        rw = np.asarray(cv2.warpAffine(wall_b, m[:2], (side, side)), dtype=np.float32)
        rc = np.asarray(cv2.warpAffine(clear_b, m[:2], (side, side)), dtype=np.float32)
        spec = np.asarray(cv2.mulSpectrums(fp, _spectrum(rw, size), 0, conjB=True))
        spec -= np.asarray(cv2.mulSpectrums(fq, _spectrum(rc, size), 0, conjB=True))
        corr = cv2.idft(spec, flags=cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE)
        for _ in range(peaks):
            _, val, _, (dx, dy) = cv2.minMaxLoc(corr)
            if val <= 0:
                break
            corr[max(0, dy - 2) : dy + 3, max(0, dx - 2) : dx + 3] = -np.inf
            sx = dx - size[1] if dx >= wa else dx  # negative shifts wrap around
            sy = dy - size[0] if dy >= ha else dy
            h = m.copy()
            h[:2, 2] += (sx, sy)
            out.append((float(val), h))
    return out
