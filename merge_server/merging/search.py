"""Raw hypotheses for where map B sits in map A, from both estimators, at search levels.

- ORB on the walls at a level where the maps are at most ``cfg.orb_size`` pixels,
  brute-force Hamming k-NN (on occupancy grids the right match is often the second or third
  nearest descriptor, so no ratio test), and a 2-point RANSAC for a rigid transform guided
  by the keypoints' orientations (several hypotheses);
- Hough-spectrum rotations, each with its best translations by FFT correlation at a level
  where the maps are at most ``cfg.correlation_size`` pixels.

Every hypothesis comes back as a working-pixel 3x3 transform (B -> A) with the level it is
good to (about one pixel of that level), so the refinement knows where to start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.features import match_candidates, orb_features
from merge_server.merging.hough import correlate, hough_spectrum, rotation_candidates
from merge_server.merging.prepared import PreparedMap, rescale
from merge_server.merging.rigid import guided_ransac

__all__ = ["Hypothesis", "hough_hypotheses", "level_factor", "orb_hypotheses"]


@dataclass(frozen=True, eq=False)
class Hypothesis:
    pixels: NDArray[np.float64]  # B working pixels -> A working pixels (3x3)
    factor: int  # the search level it was found at
    strength: float  # inliers (ORB) or correlated wall cells (Hough)
    method: str


def level_factor(a: PreparedMap, b: PreparedMap, size: int) -> int:
    """The smallest power of two that brings both maps to at most ``size`` pixels."""
    longest = max(*a.shape, *b.shape)
    return 1 << max(0, math.ceil(math.log2(max(1.0, longest / size))))


def orb_hypotheses(a: PreparedMap, b: PreparedMap, cfg: MergeConfig) -> list[Hypothesis]:
    f = level_factor(a, b, cfg.orb_size)
    fa, fb = orb_features(a, f, cfg), orb_features(b, f, cfg)
    ia, ib = match_candidates(fa, fb, cfg.orb_candidates)
    if len(ia) < cfg.min_inliers:
        return []
    turn = fa.angles[ia] - fb.angles[ib]
    models = guided_ransac(
        fa.pts[ia],
        fb.pts[ib],
        turn,
        samples=cfg.ransac_samples,
        threshold=cfg.ransac_threshold,
        angle_tolerance=np.radians(cfg.orb_angle_tolerance),
        min_inliers=cfg.min_inliers,
        hypotheses=cfg.hypotheses,
    )
    return [Hypothesis(rescale(m, f, 1), f, float(n), "orb") for m, n in models]


def hough_hypotheses(
    a: PreparedMap,
    b: PreparedMap,
    cfg: MergeConfig,
    rotations: list[float] | None = None,
) -> list[Hypothesis]:
    """Best correlation first. The rotations (rad, B -> A) are the Hough-spectrum
    candidates unless given (e.g. the 90-degree turns of another hypothesis: its rivals)."""
    f = level_factor(a, b, cfg.correlation_size)
    if rotations is None:
        peaks = rotation_candidates(hough_spectrum(a), hough_spectrum(b), cfg.hough_rotations)
        step = math.radians(cfg.hough_step)
        spread = range(-cfg.hough_spread, cfg.hough_spread + 1)
        rotations = [t + k * step for t in peaks for k in spread]
    found = correlate(a.level(f), b.level(f), rotations, cfg.correlation_peaks)
    found.sort(key=lambda t: -t[0])
    return [Hypothesis(rescale(h, f, 1), f, v, "hough") for v, h in found]
