"""How good a match is: agreement of the scan with the map, pose covariance, and
degenerate geometry read from the Hessian."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robot_agent.slam.grid import LogOddsGrid
from robot_agent.slam.matcher import Prior
from robot_agent.slam.se2 import Pose

__all__ = ["Agreement", "Degeneracy", "agreement", "covariance", "degeneracy"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Agreement:
    fraction: float  # of the points in known cells, the share that lands on occupied ones
    known: int  # points landing in known (seen free or occupied) cells

    def poor(self, threshold: float, min_known: int) -> bool:
        return self.known >= min_known and self.fraction < threshold


@dataclass(frozen=True)
class Degeneracy:
    degenerate: bool
    ratio: float  # weakest / strongest translational information (1 = isotropic)
    axis: tuple[float, float]  # unit vector (world frame) of the weakest direction


def agreement(grid: LogOddsGrid, pts: F64, pose: Pose) -> Agreement:
    """Points on (interpolated) occupied space agree, points in seen-free space disagree,
    points in unknown space say nothing (new territory is not a bad match)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    u = (c * pts[0] - s * pts[1] + (pose[0] - grid.origin[0])) / grid.resolution
    v = (s * pts[0] + c * pts[1] + (pose[1] - grid.origin[1])) / grid.resolution
    value = grid.sample(np.stack((u, v))).value
    agree = int(np.count_nonzero(value > 0.55))
    disagree = int(np.count_nonzero(value < 0.45))
    known = agree + disagree
    return Agreement(agree / known if known else 1.0, known)


def covariance(hessian: F64, sigma2: float, prior: Prior | None) -> F64:
    """Pose covariance sigma^2 H^-1 (metres, radians), combined with the prior if any.
    Directions the scan cannot observe get the prior's variance, or a huge one without."""
    info = hessian / sigma2
    if prior is not None:
        info = info + prior.information
    info = 0.5 * (info + info.T)
    w, v = np.linalg.eigh(info)
    w = np.maximum(w, 1e-12)  # unobservable: variance 1e12, honest rather than infinite
    return (v / w) @ v.T  # type: ignore[no-any-return]


def degeneracy(hessian: F64, threshold: float) -> Degeneracy:
    """Eigenvalues of the translational information (the Schur complement, so a rotation
    that could explain the same residuals is accounted for): a corridor constrains the
    pose across itself, not along."""
    h = hessian
    t = h[:2, :2]
    if h[2, 2] > 0:
        t = t - np.outer(h[:2, 2], h[2, :2]) / h[2, 2]
    w, v = np.linalg.eigh(0.5 * (t + t.T))
    top = float(w[1])
    ratio = float(w[0]) / top if top > 0 else 0.0
    axis = (float(v[0, 0]), float(v[1, 0]))
    return Degeneracy(ratio < threshold, max(ratio, 0.0), axis)
