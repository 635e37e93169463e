"""The fallback estimator, after Carpin (Autonomous Robots 2008): rotation from the circular
cross-correlation of the two maps' Hough spectra, translation from a 2-D correlation of the
walls (by FFT) for each rotation candidate. Works where walls are long and straight but
corners are few, which is where ORB finds too little."""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from merge_server.merging.prepared import SearchLevel

__all__ = ["correlate", "hough_hypotheses", "hough_spectrum", "rotation_candidates"]

BINS = 180  # 1 degree over [0, pi): the spectrum is pi-periodic


def hough_spectrum(lv: SearchLevel, max_points: int = 6000) -> NDArray[np.float64]:
    """``HS(theta) = sum_rho HT(rho, theta)^2``, normalised to sum 1; cached on the level."""
    if lv.spectrum is None:
        ys, xs = np.nonzero(lv.occ)
        if len(xs) > max_points:
            k = np.linspace(0, len(xs) - 1, max_points).astype(np.int64)
            xs, ys = xs[k], ys[k]
        th = np.arange(BINS) * (math.pi / BINS)
        rho = np.rint(xs[:, None] * np.cos(th)[None] + ys[:, None] * np.sin(th)[None])
        r0 = int(np.hypot(*lv.occ.shape)) + 1
        idx = (rho.astype(np.int64) + r0) * BINS + np.arange(BINS)[None]
        ht = np.bincount(idx.ravel(), minlength=(2 * r0 + 1) * BINS).reshape(-1, BINS)
        hs = (ht.astype(np.float64) ** 2).sum(0)
        lv.spectrum = hs / hs.sum() if hs.sum() > 0 else hs
    return lv.spectrum


def rotation_candidates(
    spec_a: NDArray[np.float64], spec_b: NDArray[np.float64], n: int
) -> list[float]:
    """Rotations (rad) of B that line its dominant wall directions up with A's: the ``n``
    highest local maxima of the circular cross-correlation, each with its 180-degree twin."""
    corr = np.real(np.fft.ifft(np.fft.fft(spec_a) * np.conj(np.fft.fft(spec_b))))
    peaks = [k for k in range(BINS) if corr[k] >= corr[k - 1] and corr[k] >= corr[(k + 1) % BINS]]
    peaks.sort(key=lambda k: -corr[k])
    out = []
    for k in peaks[:n]:
        th = k * math.pi / BINS
        out += [th, th + math.pi]
    return out


def _blurred(img: NDArray[np.uint8] | NDArray[np.float32]) -> NDArray[np.float32]:
    return np.asarray(cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.5), dtype=np.float32)


def correlate(
    la: SearchLevel, lb: SearchLevel, thetas: list[float], peaks: int
) -> list[tuple[float, NDArray[np.float64]]]:
    """For B rotated by each of ``thetas``: the ``peaks`` best translations by 2-D correlation
    of the walls (FFT), as (correlation, search-level 3x3 transform B -> A)."""
    ys, xs = np.nonzero(lb.occ)
    if len(xs) < 10 or not la.occ.any():
        return []
    # walls of B on walls of A count for, on A's clear free space against (as in verification)
    a_img = _blurred(la.occ) - 0.4 * la.clear.astype(np.float32)
    ha, wa = a_img.shape
    diag = int(np.ceil(np.hypot(*lb.occ.shape))) + 2
    size = (cv2.getOptimalDFTSize(ha + diag), cv2.getOptimalDFTSize(wa + diag))
    pad = np.zeros(size, dtype=np.float32)
    pad[:ha, :wa] = a_img
    fa = cv2.dft(pad, flags=cv2.DFT_COMPLEX_OUTPUT)
    pts = np.stack((xs, ys), 1).astype(np.float64)
    out = []
    for theta in thetas:
        c, s = math.cos(theta), math.sin(theta)
        q = pts @ np.array([[c, s], [-s, c]])
        lo = np.floor(q.min(0))
        qi = np.rint(q - lo).astype(np.int64)
        b_img = np.zeros(size, dtype=np.float32)
        b_img[qi[:, 1], qi[:, 0]] = 1.0
        fb = cv2.dft(_blurred(b_img), flags=cv2.DFT_COMPLEX_OUTPUT)
        spec = cv2.mulSpectrums(fa, fb, 0, conjB=True)
        corr = cv2.idft(spec, flags=cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE)
        for _ in range(peaks):
            _, val, _, (dx, dy) = cv2.minMaxLoc(corr)
            corr[max(0, dy - 3) : dy + 4, max(0, dx - 3) : dx + 4] = -np.inf
            dy = dy - size[0] if dy >= ha else dy  # negative shifts wrap around
            dx = dx - size[1] if dx >= wa else dx
            h = np.array([[c, -s, dx - lo[0]], [s, c, dy - lo[1]], [0.0, 0.0, 1.0]])
            out.append((float(val), h))
    return out


def hough_hypotheses(
    la: SearchLevel, lb: SearchLevel, n_rotations: int, peaks: int = 2
) -> list[NDArray[np.float64]]:
    """Search-level 3x3 transforms B -> A, best correlation first."""
    if not lb.occ.any() or not la.occ.any():
        return []
    thetas = rotation_candidates(hough_spectrum(la), hough_spectrum(lb), n_rotations)
    out = correlate(la, lb, thetas, peaks)
    out.sort(key=lambda t: -t[0])
    return [h for _, h in out]
