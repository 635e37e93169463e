"""Tuning of the merger, in one frozen dataclass (the defaults are what the benchmark uses)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MergeConfig"]


@dataclass(frozen=True)
class MergeConfig:
    # cell classification (percent)
    occupied_min: int = 65
    free_max: int = 25
    # search pyramid: search images are at most this many pixels on their longer side
    search_size: int = 560
    # ORB + brute-force Hamming + RANSAC
    orb_features: int = 1000
    ratio: float = 0.85
    ransac_iterations: int = 600
    ransac_threshold: float = 2.5  # search-level pixels
    min_inliers: int = 6
    hypotheses: int = 4
    # fallback: Hough spectrum rotation + correlation translation
    hough_rotations: int = 4
    # refinement (ICP on occupied cells, working pixels)
    icp_points: int = 1500
    icp_iterations: int = 14
    # verification
    wall_tolerance: float = 2.0  # working pixels: an occupied cell this close to a wall agrees
    verify_points: int = 8000
    min_overlap: float = 0.08  # of the smaller map's known cells
    min_overlap_cells: int = 400
    min_wall_agreement: int = 60  # occupied cells that landed on the other map's walls
    min_score: float = 0.6  # occupied agreement ratio
    min_acceptance: float = 0.88  # Birk-Carpin acceptance index
    min_constraint: float = 0.06  # weakest/strongest eigenvalue of the wall-normal tensor
    rivals: int = 3  # distinct rival placements refined and verified against the best
    ambiguity_margin: float = 0.06  # a distinct rival this close in score makes a pair ambiguous
    # multi-robot graph and temporal stability
    cycle_rotation: float = 0.035  # rad
    cycle_translation: float = 0.3  # m
    replace_margin: float = 0.02  # a new estimate must beat the kept one by this much
