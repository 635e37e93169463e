"""Tuning of the merger, in one frozen dataclass (the defaults are what the benchmark uses)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MergeConfig"]


@dataclass(frozen=True)
class MergeConfig:
    # cell classification (percent)
    occupied_min: int = 65
    free_max: int = 25
    # search levels (powers of two): maps at most this many pixels on their longer side
    orb_size: int = 560
    correlation_size: int = 160
    screen_size: int = 280  # hypotheses are aligned and ranked here before the full refinement
    # ORB + brute-force Hamming + RANSAC
    orb_features: int = 1000
    orb_candidates: int = 3  # nearest A descriptors kept per B descriptor
    orb_angle_tolerance: float = 25.0  # degrees: keypoint orientations vs the model's turn
    ransac_samples: int = 50000
    ransac_threshold: float = 2.5  # search-level pixels
    min_inliers: int = 6
    hypotheses: int = 4
    # fallback: Hough spectrum rotation + correlation translation
    hough_rotations: int = 4
    correlation_peaks: int = 3
    hough_step: float = 2.0  # degrees between the rotations tried around each spectrum peak
    hough_spread: int = 0  # rotations tried on each side of a spectrum peak
    # refinement (ICP on occupied cells, working pixels)
    icp_points: int = 1000  # walls of B pulled onto A's at the working resolution
    icp_iterations: int = 8
    coarse_points: int = 300  # ... and at the search levels on the way down
    coarse_iterations: int = 5
    refine_candidates: int = 6  # distinct screened hypotheses refined to full resolution
    # verification
    wall_tolerance: float = 2.0  # working pixels: an occupied cell this close to a wall agrees
    verify_points: int = 8000
    min_overlap: float = 0.08  # of the smaller map's known cells
    min_overlap_cells: int = 400
    min_wall_agreement: int = 60  # occupied cells that landed on the other map's walls
    min_score: float = 0.9  # supporting / (supporting + conflicting) wall cells
    min_acceptance: float = 0.88  # Birk-Carpin acceptance index
    min_constraint: float = 0.02  # weakest/strongest eigenvalue of the fit's information
    min_pinning: float = 50.0  # its weakest eigenvalue, in wall cells
    conflict_weight: float = 10.0  # evidence = support - conflict_weight * conflict
    min_evidence: float = 100.0  # wall cells
    min_spread: float = 30.0  # pixels: supporting walls this far from their centre (RMS) pin
    # the turn to well under a degree; closer together, a half-cell wall offset tilts it more
    hough_candidates: int = 8  # best Hough-spectrum hypotheses refined and verified
    guess_factor: int = 4  # a guess (kept transform, initial pose) is refined from this level
    distinct_pixels: float = 3.0  # placements moving B's walls less than this are the same
    rival_pixels: float = 10.0  # a rival moves B's walls at least this far from the best
    ambiguity_ratio: float = 0.6  # a rival with this share of the evidence: ambiguous,
    rival_support: float = 0.7  # and so is one with this share of the supporting walls
    rival_score: float = 0.05  # that agrees about as well (score at most this much lower)
    # multi-robot graph and temporal stability
    cycle_rotation: float = 0.035  # rad
    cycle_translation: float = 0.3  # m
    replace_margin: float = 0.1  # a new estimate needs this much more evidence than the kept one
