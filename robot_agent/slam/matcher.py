"""Gauss-Newton scan-to-map matching on bilinearly interpolated map values (Kohlbrecher
et al. 2011, section IV), coarse to fine, with a convergence test, an iteration budget,
an optional Gaussian prior, and optionally the scan's own velocity as unknowns.

For points s_i (base frame, metres) and pose xi = (x, y, psi):
    S_i(xi) = R(psi) s_i + (x, y)        xi* = argmin sum_i [1 - M(S_i(xi))]^2
    J_i = grad M(S_i) . dS_i/dxi         H = sum J_i^T J_i     b = sum J_i^T [1 - M(S_i)]
With a prior N(mu, Lambda^-1) the step solves (H + s2 Lambda) d = b + s2 Lambda (mu - xi),
s2 being the residual variance, so the scan's information is H / s2 (covariance s2 H^-1).

With beam times dt_i the state grows to (x, y, psi, vx, vy, w): beam i is first moved by
the base's motion exp((vx, vy, w) dt_i) to the stamp, so a lidar that turns once per
180 ms while the robot turns is de-skewed by the velocity that best explains the scan
itself (its Jacobian is the pose Jacobian times dt_i), not by a guess from the past.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robot_agent.slam.grid import LogOddsGrid
from robot_agent.slam.scan import deskew
from robot_agent.slam.se2 import Pose, wrap_angle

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
Twist = tuple[float, float, float]
_MIN_SIGMA2 = 1e-4  # residual variance floor: keeps covariances honest on perfect data


@dataclass(frozen=True)
class Prior:
    """A Gaussian belief about the pose (and the twist, when ``information`` is 6x6 and
    ``twist`` is given): mean and information (inverse covariance), metres and radians."""

    mean: Pose
    information: F64
    twist: Twist | None = None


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
    hessian: F64  # scan-only information sum J^T J (metres, radians), 3x3 or 6x6
    sigma2: float  # residual variance of the points that carry gradient
    iterations: int
    converged: bool
    score: float  # mean map value M at the points (1 = every point on an occupied cell)
    twist: Twist | None = None  # the estimated velocity, when it was estimated


class _Linearisation:
    """The normal equations at one state on one level, computed in cell units (one matrix
    product rotates and scales all points) and scaled to metres."""

    __slots__ = ("b", "grad", "h", "res", "uv", "value")

    def __init__(
        self, grid: LogOddsGrid, pts: F64, pose: Pose, dt: F64 | None, twist: Twist | None
    ) -> None:
        inv_r = 1.0 / grid.resolution
        cos, sin = math.cos(pose[2]), math.sin(pose[2])
        q = pts if dt is None or twist is None else deskew(pts, dt, twist)
        c, s = cos * inv_r, sin * inv_r
        rot = np.array([[c, -s], [s, c]]) @ q  # rotated points, cells
        shift = np.array(
            [[(pose[0] - grid.origin[0]) * inv_r], [(pose[1] - grid.origin[1]) * inv_r]]
        )
        uv = rot + shift
        self.uv = uv.copy()
        m = grid.sample(uv)
        dim = 3 if dt is None else 6
        j = np.empty((dim, pts.shape[1]))
        j[0] = m.dx
        j[1] = m.dy
        np.subtract(m.dy * rot[0], m.dx * rot[1], out=j[2])  # dM/dpsi
        if dt is not None:
            np.multiply(dt, cos * m.dx + sin * m.dy, out=j[3])  # body-frame velocities
            np.multiply(dt, cos * m.dy - sin * m.dx, out=j[4])
            np.multiply(dt, j[2], out=j[5])
        self.res = 1.0 - m.value
        scale = np.array([inv_r, inv_r, 1.0, inv_r, inv_r, 1.0][:dim])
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
    a = np.asarray(h if lam is None else h + lam, dtype=np.float64)
    rhs = b if lam is None or err is None else b + lam @ err
    n = a.shape[0]
    if n == 3:
        al = a.tolist()
        eps = 1e-9 * (1.0 + al[0][0] + al[1][1] + al[2][2])  # defined where the scan is blind
        for i in range(3):
            al[i][i] += eps
        x = solve3(al, rhs.tolist())
        return None if x is None else np.array(x)
    a = a + np.eye(n) * (1e-9 * (1.0 + float(np.trace(a))))
    try:
        out = np.asarray(np.linalg.solve(a, rhs), dtype=np.float64)
    except np.linalg.LinAlgError:
        return None
    return out if np.all(np.isfinite(out)) else None


def match_level(
    grid: LogOddsGrid,
    pts: F64,
    start: Pose,
    steps: Steps,
    prior: Prior | None = None,
    *,
    final_linearisation: bool = True,
    dt: F64 | None = None,
    twist: Twist | None = None,
    max_twist: tuple[float, float] = (2.0, 6.0),
    blind: tuple[float, float] | None = None,
) -> LevelMatch:
    """Gauss-Newton on one level: at most ``steps.iterations`` steps, stopping early when
    a step is below (``converge_xy``, ``converge_angle``). With ``dt`` (beam times, s) the
    twist is estimated too, from ``twist`` and the prior's twist block if any; ``pts`` are
    then the raw (not de-skewed) base-frame points. With ``blind`` (a world-frame unit
    vector) the scan's information along it is ignored: the prior alone moves the pose
    there (a corridor's axis). Without ``final_linearisation`` (coarse levels) hessian,
    sigma2 and score belong to the last step's start."""
    estimate_twist = dt is not None
    if estimate_twist and twist is None:
        twist = (0.0, 0.0, 0.0)
    span = float(dt.max() - dt.min()) if dt is not None else 0.0
    pose = start
    converged = False
    it = 0
    lin = _Linearisation(grid, pts, pose, dt, twist)
    dim = lin.h.shape[0]
    project = blind_projection(dim, blind)
    lam: F64 | None = None
    if prior is not None:
        info = prior.information
        if info.shape[0] < dim:  # a pose-only prior: leave the twist free
            full = np.zeros((dim, dim))
            full[:3, :3] = info
            info = full
        lam = lin.sigma2() * info[:dim, :dim]
    last = np.zeros(dim)
    scale = np.ones(dim)
    scale[2] = steps.converge_xy / steps.converge_angle  # radians comparable with metres
    if dim == 6:
        scale[3:] = span * scale[[0, 1, 2]]
    for it in range(1, steps.iterations + 1):
        err = None
        if prior is not None:
            e = [
                prior.mean[0] - pose[0],
                prior.mean[1] - pose[1],
                wrap_angle(prior.mean[2] - pose[2]),
            ]
            if dim == 6 and twist is not None:
                pt = prior.twist if prior.twist is not None else twist
                e += [pt[0] - twist[0], pt[1] - twist[1], pt[2] - twist[2]]
            err = np.array(e)
        step = _solve(lin.h, lin.b, lam, err, project)
        if step is None:
            break
        dx, dy, dth = float(step[0]), float(step[1]), float(step[2])
        norm = math.hypot(dx, dy)
        if norm > steps.max_xy:
            step[:2] *= steps.max_xy / norm
        step[2] = max(-steps.max_angle, min(steps.max_angle, dth))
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
            wrap_angle(pose[2] + float(step[2])),
        )
        if dim == 6 and twist is not None:
            vx, vy, wz = twist[0] + step[3], twist[1] + step[4], twist[2] + step[5]
            sp = math.hypot(vx, vy)
            if sp > max_twist[0]:
                vx, vy = vx * max_twist[0] / sp, vy * max_twist[0] / sp
            twist = (float(vx), float(vy), float(max(-max_twist[1], min(max_twist[1], wz))))
        moved = np.abs(step * scale)
        done = bool(moved.max() < steps.converge_xy) or (turned and small)
        if done or it == steps.iterations:
            converged = done
            if final_linearisation:
                lin = _Linearisation(grid, pts, pose, dt, twist)
            break
        lin = _Linearisation(grid, pts, pose, dt, twist)
        last = step
    out_twist = twist if estimate_twist else None
    if not final_linearisation:
        return LevelMatch(pose, lin.h, 0.0, it, converged, float("nan"), out_twist)
    return LevelMatch(pose, lin.h, lin.sigma2(), it, converged, float(lin.value.mean()), out_twist)


def fit_cost(grid: LogOddsGrid, pts: F64, pose: Pose, sigma2: float) -> float:
    """Sum of squared residuals (1 - M)^2 of the (de-skewed) points at ``pose``, counting
    a point in unseen space as a typical one (``sigma2``): otherwise the pose that keeps a
    scan inside the mapped area always looks best, and a robot entering a new corridor
    would be pulled back into the known one."""
    lin = _Linearisation(grid, pts, pose, None, None)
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
            levels[i], pts, pose, steps[i], prior, final_linearisation=i == finest, blind=blind
        )
        pose = result.pose
        total += result.iterations
    if result is None:
        raise ValueError("match_levels: no level to match on")
    return result, total
