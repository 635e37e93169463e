"""What one SLAM step reports to its caller (the robot agent publishes most of it)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import Pose

__all__ = ["SlamResult"]

F64 = NDArray[np.float64]
Twist = tuple[float, float, float]


@dataclass(frozen=True)
class SlamResult:
    stamp: float
    pose: Pose
    covariance: F64  # 3x3, metres and radians
    twist: Twist  # body-frame velocity during the scan (estimated or predicted)
    degenerate: bool  # the scan cannot fix the pose along ``degenerate_axis``
    degenerate_axis: tuple[float, float]  # unit vector, world frame
    information_ratio: float  # weakest / strongest translational information
    match_score: float  # share of the scan's points in known cells that hit occupied ones
    recovered: bool  # the recovery search replaced the Gauss-Newton match
    map_updated: bool
    matched: bool  # False: first scan, or too few valid beams (the pose is the prediction)
    points: int
    iterations: int
    prediction: str  # what the match started from: odometry, constant_velocity, ...
    timings: Mapping[str, float] = field(default_factory=dict)  # seconds
    stamp_fault: str | None = None  # why the gap since the last stamp was not believed
