"""Gauss-Newton scan-to-map matching on bilinearly interpolated map values (Kohlbrecher
et al. 2011, section IV), coarse to fine, with a convergence test, an iteration budget,
an optional Gaussian prior, and optionally the scan's own velocity as unknowns.

For points s_i (base frame, metres) and pose xi = (x, y, psi):
    S_i(xi) = R(psi) s_i + (x, y)        xi* = argmin sum_i [1 - M(S_i(xi))]^2
    J_i = grad M(S_i) . dS_i/dxi         H = sum J_i^T J_i     b = sum J_i^T [1 - M(S_i)]
With a prior N(mu, Lambda^-1) the step solves (H + s2 Lambda) d = b + s2 Lambda (mu - xi),
s2 being the residual variance, so the scan's information is H / s2 (covariance s2 H^-1).

The points come de-skewed (:mod:`robot_agent.slam.scan`): the matcher is rigid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import Pose, wrap
from robot_agent.slam.grid import LogOddsGrid

__all__ = [
    "LevelMatch",
    "Prior",
    "Steps",
    "fit_cost",
    "match_level",
    "match_levels",
    "solve3",
]

F64 = NDArray[np.float64]
_MIN_SIGMA2 = 1e-4  # residual variance floor: keeps covariances honest on perfect data


@dataclass(frozen=True)
class Prior:
    """A Gaussian belief about the pose: mean and information (inverse covariance, 3x3),
    metres and radians."""

    mean: Pose
    information: F64


@dataclass(frozen=True)
class Steps:
    """Iteration budget and step limits of one level (metres and radians)."""

    iterations: int
    converge_xy: float
    converge_angle: float
    max_xy: float
    max_angle: float


@dataclass(frozen=True)
class LevelMatch:
    pose: Pose
    hessian: F64  # scan-only information sum J^T J (metres, radians), 3x3
    sigma2: float  # residual variance of the points that carry gradient
    iterations: int
    converged: bool
    score: float  # mean map value M at the points (1 = every point on an occupied cell)


class _Linearisation:
    """The normal equations at one pose on one level, computed in cell units (one matrix
    product rotates and scales all points) and scaled to metres."""

    __slots__ = ("b", "grad", "h", "res", "uv", "value")

    def __init__(
        self, grid: LogOddsGrid, pts: F64, pose: Pose, occupied_only: bool = False
    ) -> None:
        inv_r = 1.0 / grid.resolution
        c, s = math.cos(pose[2]) * inv_r, math.sin(pose[2]) * inv_r
        rot = np.array([[c, -s], [s, c]]) @ pts  # rotated points, cells
        shift = np.array(
            [[(pose[0] - grid.origin[0]) * inv_r], [(pose[1] - grid.origin[1]) * inv_r]]
        )
        uv = rot + shift
        self.uv = uv.copy()
        m = grid.sample(uv, occupied_only)
        j = np.empty((3, pts.shape[1]))
        j[0] = m.dx
        j[1] = m.dy
        np.subtract(m.dy * rot[0], m.dx * rot[1], out=j[2])  # dM/dpsi
        self.res = 1.0 - m.value
        scale = np.array([inv_r, inv_r, 1.0])
        self.h = j @ j.T * np.outer(scale, scale)
        self.b = j @ self.res * scale
        self.value = m.value
        self.grad = j[:2]

    def sigma2(self) -> float:
        """Residual variance of the points that carry a gradient (the others, in unknown
        or uniform cells, say nothing about the pose)."""
        informative = self.grad.any(axis=0)
        n = int(np.count_nonzero(informative))
        if n <= 3:
            return 1.0
        r = self.res[informative]
        return max(float(np.dot(r, r)) / (n - 3), _MIN_SIGMA2)


def solve3(a: list[list[float]], b: list[float]) -> tuple[float, float, float] | None:
    """Solve a symmetric 3x3 system by cofactors (numpy's solve costs 20x more here)."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = a
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not (abs(det) > 1e-300 and math.isfinite(det)):
        return None
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    b0, b1, b2 = b
    return (
        (c00 * b0 + c01 * b1 + c02 * b2) / det,
        (c01 * b0 + c11 * b1 + c12 * b2) / det,
        (c02 * b0 + c12 * b1 + c22 * b2) / det,
    )


def blind_projection(dim: int, axis: tuple[float, float] | None) -> F64 | None:
    """Q with Q H Q removing the scan's information along ``axis`` (a unit vector in the
    world frame) from the translation: what a degenerate scan cannot see."""
    if axis is None:
        return None
    q = np.eye(dim)
    a = np.array(axis, dtype=np.float64)
    q[:2, :2] -= np.outer(a, a)
    return q


def _solve(
    h: F64, b: F64, lam: F64 | None, err: F64 | None, blind: F64 | None = None
) -> F64 | None:
    if blind is not None:
        h = blind @ h @ blind
        b = blind @ b
    a = (h if lam is None else h + lam).tolist()
    rhs = b if lam is None or err is None else b + lam @ err
    eps = 1e-9 * (1.0 + a[0][0] + a[1][1] + a[2][2])  # defined where the scan is blind
    for i in range(3):
        a[i][i] += eps
    x = solve3(a, rhs.tolist())
    return None if x is None else np.array(x)


def match_level(
    grid: LogOddsGrid,
    pts: F64,
    start: Pose,
    steps: Steps,
    prior: Prior | None = None,
    *,
    final_linearisation: bool = True,
    blind: tuple[float, float] | None = None,
    occupied_only: bool = False,
) -> LevelMatch:
    """Gauss-Newton on one level: at most ``steps.iterations`` steps, stopping early when
    a step is below (``converge_xy``, ``converge_angle``). With ``blind`` (a world-frame
    unit vector) the scan's information along it is ignored: the prior alone moves the
    pose there (a corridor's axis). Without ``final_linearisation`` (coarse levels)
    hessian, sigma2 and score belong to the last step's start. With ``occupied_only``
    the map is read as :meth:`LogOddsGrid.sample` says (free reads as unknown)."""
    pose = start
    converged = False
    it = 0
    lin = _Linearisation(grid, pts, pose, occupied_only)
    project = blind_projection(3, blind)
    lam = None if prior is None else lin.sigma2() * prior.information
    last = np.zeros(3)
    scale = np.array([1.0, 1.0, steps.converge_xy / steps.converge_angle])  # rad ~ metres
    for it in range(1, steps.iterations + 1):
        err = None
        if prior is not None:
            err = np.array(
                [
                    prior.mean[0] - pose[0],
                    prior.mean[1] - pose[1],
                    wrap(prior.mean[2] - pose[2]),
                ]
            )
        step = _solve(lin.h, lin.b, lam, err, project)
        if step is None:
            break
        norm = math.hypot(float(step[0]), float(step[1]))
        if norm > steps.max_xy:
            step[:2] *= steps.max_xy / norm
        step[2] = max(-steps.max_angle, min(steps.max_angle, float(step[2])))
        # GN on a piecewise-bilinear surface can bounce across a cell edge: when a step
        # undoes the previous one, the optimum lies between, so take half and stop there
        scaled = step * scale
        turned = float(np.dot(scaled, last * scale)) < 0.0
        small = float(np.abs(scaled).max()) < 4 * steps.converge_xy
        if turned and small:
            step *= 0.5
        pose = (
            pose[0] + float(step[0]),
            pose[1] + float(step[1]),
            wrap(pose[2] + float(step[2])),
        )
        done = bool(np.abs(step * scale).max() < steps.converge_xy) or (turned and small)
        if done or it == steps.iterations:
            converged = done
            if final_linearisation:
                lin = _Linearisation(grid, pts, pose, occupied_only)
            break
        lin = _Linearisation(grid, pts, pose, occupied_only)
        last = step
    if not final_linearisation:
        return LevelMatch(pose, lin.h, 0.0, it, converged, float("nan"))
    return LevelMatch(pose, lin.h, lin.sigma2(), it, converged, float(lin.value.mean()))


def fit_cost(grid: LogOddsGrid, pts: F64, pose: Pose, sigma2: float) -> float:
    """Sum of squared residuals (1 - M)^2 of the (de-skewed) points at ``pose``, counting
    a point in unseen space as a typical one (``sigma2``): otherwise the pose that keeps a
    scan inside the mapped area always looks best, and a robot entering a new corridor
    would be pulled back into the known one."""
    lin = _Linearisation(grid, pts, pose)
    known = grid.knownness(lin.uv)
    return float(np.dot(known, lin.res * lin.res) + (known.size - known.sum()) * sigma2)


def match_levels(
    levels: list[LogOddsGrid],
    pts: F64,
    start: Pose,
    steps: list[Steps],
    prior: Prior | None = None,
    coarsest: int | None = None,
    finest: int = 0,
    blind: tuple[float, float] | None = None,
    occupied_only: bool = False,
) -> tuple[LevelMatch, int]:
    """Rigid matching coarse to fine, from level ``coarsest`` (default: the last) down to
    ``finest``; each level starts where the coarser one ended (world-frame poses).
    ``steps[i]`` belongs to level i. Returns the finest level's result and the total
    number of iterations."""
    pose = start
    total = 0
    result: LevelMatch | None = None
    top = len(levels) - 1 if coarsest is None else coarsest
    for i in range(top, finest - 1, -1):
        if steps[i].iterations == 0 and i != finest:
            continue
        result = match_level(
            levels[i],
            pts,
            pose,
            steps[i],
            prior,
            final_linearisation=i == finest,
            blind=blind,
            occupied_only=occupied_only,
        )
        pose = result.pose
        total += result.iterations
    if result is None:
        raise ValueError("match_levels: no level to match on")
    return result, total
