"""How good a match is: agreement of the scan with the map, pose covariance, and
degenerate geometry read from the Hessian."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import Pose
from robot_agent.slam.grid import LogOddsGrid
from robot_agent.slam.matcher import Prior

__all__ = [
    "Agreement",
    "Degeneracy",
    "agreement",
    "covariance",
    "degeneracy",
    "surface_degeneracy",
    "surface_information",
]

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


def covariance(
    hessian: F64, sigma2: float, prior: Prior | None, blind: tuple[float, float] | None = None
) -> F64:
    """Pose covariance sigma^2 H^-1 (metres, radians), combined with the prior if any.
    Directions the scan cannot observe (``blind``, or where H is singular) get the prior's
    variance, or a huge one without."""
    h = hessian
    if blind is not None:
        q = np.eye(3)
        a = np.array(blind, dtype=np.float64)
        q[:2, :2] -= np.outer(a, a)
        h = q @ h @ q
    info = h / sigma2
    if prior is not None:
        info = info + prior.information
    info = 0.5 * (info + info.T)
    w, v = np.linalg.eigh(info)
    w = np.maximum(w, 1e-12)  # unobservable: variance 1e12, honest rather than infinite
    return (v / w) @ v.T  # type: ignore[no-any-return]


def surface_information(xy: F64, max_gap: float = 0.5) -> F64:
    """The translational Gauss-Newton Hessian of point-to-line matching for this scan:
    sum over points of n n^T, n being the surface normal at the point (from its
    neighbours). It depends on the geometry the scan sees, not on the map's cells, so a
    corridor's walls give (close to) no information along it. Base frame, per point."""
    if xy.shape[1] < 3:
        return np.zeros((2, 2))
    tx = xy[0, 2:] - xy[0, :-2]
    ty = xy[1, 2:] - xy[1, :-2]
    length = np.hypot(tx, ty)
    ok = (length > 1e-6) & (length < 2 * max_gap)
    if not ok.any():
        return np.zeros((2, 2))
    nx, ny = -ty[ok] / length[ok], tx[ok] / length[ok]
    sxx, sxy, syy = float(np.dot(nx, nx)), float(np.dot(nx, ny)), float(np.dot(ny, ny))
    info: F64 = np.array([[sxx, sxy], [sxy, syy]]) / float(ok.sum())
    return info


def surface_degeneracy(xy: F64) -> tuple[float, tuple[float, float]]:
    """(weakest / strongest eigenvalue, weakest axis in the base frame) of
    :func:`surface_information`."""
    return _ratio_axis(surface_information(xy))


def _ratio_axis(t: F64) -> tuple[float, tuple[float, float]]:
    w, v = np.linalg.eigh(0.5 * (t + t.T))
    top = float(w[1])
    return (max(float(w[0]), 0.0) / top if top > 0 else 0.0), (float(v[0, 0]), float(v[1, 0]))


def degeneracy(
    hessian: F64,
    threshold: float,
    surface: tuple[float, tuple[float, float]] | None = None,
    heading: float = 0.0,
) -> Degeneracy:
    """Translational information of the match: the map Hessian's (its Schur complement,
    so a rotation that explains the same residuals is accounted for) and, given the
    scan's :func:`surface_degeneracy`, the point-to-line Hessian of its surfaces (immune
    to the map's cell patterns, which can fake structure along a blank wall). The weaker
    decides: a corridor constrains the pose across itself, not along."""
    h = hessian
    t = h[:2, :2]
    if h[2, 2] > 0:
        t = t - np.outer(h[:2, 2], h[2, :2]) / h[2, 2]
    ratio, axis = _ratio_axis(t)
    if surface is not None:
        g_ratio, (ax, ay) = surface
        if g_ratio < ratio:
            c, s = math.cos(heading), math.sin(heading)
            ratio, axis = g_ratio, (c * ax - s * ay, s * ax + c * ay)
    return Degeneracy(ratio < threshold, ratio, axis)
