"""Tuning of the merger, in one frozen dataclass (the defaults are what the benchmark uses).

Pixels are working pixels (the reference map's resolution) unless said otherwise; wall
cells are counted at that resolution. The acceptance thresholds were set on benchmark cut
pairs of two seeds with no false accept, and checked on a third.
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.grid import FREE_MAX, OCCUPIED_MIN

__all__ = ["MergeConfig"]


@dataclass(frozen=True)
class MergeConfig:
    # cell classification (percent)
    occupied_min: int = OCCUPIED_MIN
    free_max: int = FREE_MAX
    # search levels (powers of two): maps at most this many pixels on their longer side
    orb_size: int = 560  # ORB features
    correlation_size: int = 160  # Hough-spectrum correlation
    screen_size: int = 280  # every hypothesis is aligned and ranked here before refinement
    # ORB + brute-force Hamming + guided RANSAC
    orb_features: int = 700
    orb_candidates: int = 3  # nearest A descriptors kept per B descriptor (no ratio test)
    orb_angle_tolerance: float = 25.0  # degrees: keypoint orientations vs the model's turn
    ransac_samples: int = 30000  # pairs of matches drawn
    ransac_threshold: float = 2.5  # search-level pixels
    min_inliers: int = 6
    hypotheses: int = 4  # models per pair (each on matches the ones before did not use)
    # Hough spectrum rotations + correlation translations
    hough_rotations: int = 4  # spectrum peaks, each with its 180-degree twin
    hough_step: float = 2.0  # degrees between rotations tried around a spectrum peak ...
    hough_spread: int = 0  # ... on each side of it
    correlation_peaks: int = 3  # translations per rotation
    hough_candidates: int = 8  # best correlations screened
    guess_factor: int = 4  # a guess (kept transform, initial pose) is refined from this level
    # refinement (point-to-line on the squared wall distance, coarse to fine)
    icp_points: int = 1000  # walls of B pulled onto A's at the working resolution
    icp_iterations: int = 8
    coarse_points: int = 300  # ... and at the search levels on the way down
    coarse_iterations: int = 5
    refine_candidates: int = 6  # distinct screened hypotheses refined to full resolution
    wide_candidates: int = 1  # ... and of those with more conflicts than support, the widest
    distinct_pixels: float = 3.0  # placements moving B's walls less than this are the same
    # verification (see verify.py)
    wall_tolerance: float = 2.0  # a wall this close to the other map's walls agrees
    verify_points: int = 8000  # samples per map (a third of them walls)
    min_overlap: float = 0.08  # of the smaller map's known cells
    min_overlap_cells: int = 400
    min_wall_agreement: int = 60  # supporting wall cells, in the weaker direction
    min_score: float = 0.9  # supporting / (supporting + conflicting) wall cells
    min_acceptance: float = 0.88  # Birk-Carpin acceptance index
    min_constraint: float = 0.02  # weakest / strongest eigenvalue of the fit's information
    min_pinning: float = 50.0  # its weakest eigenvalue, in wall cells
    conflict_weight: float = 10.0  # evidence = support - conflict_weight * conflict
    min_evidence: float = 100.0  # wall cells
    min_spread: float = 30.0  # RMS distance of the supporting walls from their centre: below
    # it, a half-cell offset of a blurred or resampled wall tilts the fit by a degree
    # ambiguity: a rival (moving B's walls by rival_pixels or more) makes the pair ambiguous
    # when it has ambiguity_ratio of the best's evidence, or rival_support of its supporting
    # walls at a score at most rival_score lower
    rival_pixels: float = 10.0
    ambiguity_ratio: float = 0.6
    rival_support: float = 0.7
    rival_score: float = 0.05
    # ... and so does one that agrees on wider_support times the walls at a score of at least
    # wider_score (where maps are distorted, the right placement can look like that)
    wider_support: float = 1.5
    wider_score: float = 0.8
    # multi-robot graph and temporal stability
    cycle_rotation: float = 0.035  # rad
    cycle_translation: float = 0.3  # m
    replace_margin: float = 0.1  # a new estimate needs this much more evidence than the kept one
