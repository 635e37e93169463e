"""Verification of a pairwise hypothesis on the overlap of the two maps, both ways round.

Evidence is counted in cells on each map's samples mapped into the other map:

- support: walls that land within ``wall_tolerance`` of the other map's walls (a distance
  field, so blurred, thickened or resampled walls still agree) and were seen from the same
  side (their free side lands on the other map's free space: two maps put back to back along
  a wall agree on nothing);
- conflict: walls that land on the other map's *clear* free space (free and well away from
  any of its walls): where its lidar saw straight through, a wall cannot be. This is the
  free-space (ray) consistency test; unknown cells are neither;

and from these ``score = support / (support + conflict)``, Birk and Carpin's acceptance index
(free-on-free agreement counted as well), the overlap (the share of the smaller map's known
cells that land on the other's known cells), ``coverage`` (the share of the walls landing on
the other map's known cells that support) and how well the supporting walls pin the
placement down: the information matrix of the point-to-line fit they would make (wall
normals, and their torque about the centre for the turn). Its weakest eigenvalue,
``pinning`` (in wall cells), is ~0 along a straight corridor or around a round room, however
many walls agree; ``constraint`` is that over the strongest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.prepared import FREE, UNKNOWN, Level, PreparedMap, rescale

__all__ = ["NONE", "Verification", "level_evidence", "verify"]

FRONT = 3.0  # pixels in front of a wall where the other map must have seen free space


@dataclass(frozen=True)
class Verification:
    score: float
    acceptance: float
    overlap: float
    overlap_cells: int
    wall_agreement: int  # supporting wall cells, the smaller of the two directions
    constraint: float
    support: float = 0.0  # supporting wall cells, both directions
    conflict: float = 0.0  # wall cells on clear free space, both directions
    coverage: float = 0.0
    pinning: float = 0.0
    spread: float = 0.0  # RMS distance of the supporting walls from their centre (pixels)

    def evidence(self, cfg: MergeConfig) -> float:
        """Support net of conflicts (a wall where the other map saw through free space
        outweighs many that agree): what placements are ranked and compared by."""
        return self.support - cfg.conflict_weight * self.conflict

    def passes(self, cfg: MergeConfig) -> bool:
        return not self.reasons(cfg)

    def reasons(self, cfg: MergeConfig) -> list[str]:
        """Why :meth:`passes` is false (empty when it passes)."""
        checks = [
            ("wall agreement ratio", self.score, cfg.min_score),
            ("acceptance index", self.acceptance, cfg.min_acceptance),
            ("overlap", self.overlap, cfg.min_overlap),
            ("overlap cells", self.overlap_cells, cfg.min_overlap_cells),
            ("agreeing wall cells", self.wall_agreement, cfg.min_wall_agreement),
            ("constraint", self.constraint, cfg.min_constraint),
            ("pinning", self.pinning, cfg.min_pinning),
            ("evidence", self.evidence(cfg), cfg.min_evidence),
            ("spread", self.spread, cfg.min_spread),
        ]
        return [f"{n} {v:.3g} < {lo:g}" for n, v, lo in checks if v < lo]


NONE = Verification(0.0, 0.0, 0.0, 0, 0, 0.0)


@dataclass(frozen=True)
class _Side:
    support: float
    conflict: float
    landed: float  # walls on known cells
    agree_free: float
    overlap: float
    pts: NDArray[np.float64]  # supporting walls, in A's frame
    normals: NDArray[np.float64]  # their free-side normals, in A's frame
    weight: float


def _lookup(
    y: PreparedMap, q: NDArray[np.float64]
) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64]]:
    hh, ww = y.shape
    xi = np.rint(q[:, 0]).astype(np.int64)
    yi = np.rint(q[:, 1]).astype(np.int64)
    inside = (xi >= 0) & (xi < ww) & (yi >= 0) & (yi < hh)
    return inside, xi[inside], yi[inside]


def _one_way(x: PreparedMap, y: PreparedMap, h: NDArray[np.float64], tol: float) -> _Side:
    """``x``'s samples mapped by ``h`` into ``y`` (points and normals returned in ``x``'s
    frame)."""
    rot = h[:2, :2]
    q = x.wall_samples @ rot.T + h[:2, 2]
    inside, xi, yi = _lookup(y, q)
    d = y.dist[yi, xi]
    lab = y.labels[yi, xi]
    fronts = x.fronts[inside]
    ahead = q[inside] + FRONT * (fronts @ rot.T)
    ok, fx, fy = _lookup(y, ahead)
    seen = np.asarray(~fronts.any(1))  # free space on both sides or neither: no side to check
    seen[np.flatnonzero(ok)[y.labels[fy, fx] == FREE]] = True
    sup = (d <= tol) & seen
    con = np.count_nonzero((d > y.clear_margin) & (lab == FREE))
    landed = np.count_nonzero((lab != UNKNOWN) | (d <= tol))
    _, gx, gy = _lookup(y, x.free_samples @ rot.T + h[:2, 2])
    glab = y.labels[gy, gx]
    w, wf = x.wall_weight, x.free_weight
    return _Side(
        support=float(np.count_nonzero(sup)) * w,
        conflict=float(con) * w,
        landed=float(landed) * w,
        agree_free=float(np.count_nonzero(glab == FREE)) * wf,
        overlap=float(landed) * w + float(np.count_nonzero(glab != UNKNOWN)) * wf,
        pts=x.wall_samples[inside][sup],
        normals=x.normals[inside][sup],
        weight=w,
    )


def _information(
    pts: NDArray[np.float64], normals: NDArray[np.float64], weights: NDArray[np.float64]
) -> tuple[NDArray[np.float64], float]:
    """3x3 information matrix of a point-to-line fit on these walls (turn scaled by their
    RMS radius, so all three eigenvalues count wall cells), and that radius."""
    if len(pts) < 3:
        return np.zeros((3, 3)), 0.0
    c = (pts * weights[:, None]).sum(0) / weights.sum()
    p = pts - c
    r = float(np.sqrt((weights * (p * p).sum(1)).sum() / weights.sum())) or 1.0
    jac = np.stack(
        (normals[:, 0], normals[:, 1], (p[:, 0] * normals[:, 1] - p[:, 1] * normals[:, 0]) / r), 1
    )
    return np.asarray((jac * weights[:, None]).T @ jac, dtype=np.float64), r


def verify(
    a: PreparedMap, b: PreparedMap, h: NDArray[np.float64], cfg: MergeConfig
) -> Verification:
    """Score ``h`` (B working pixels -> A working pixels)."""
    if not len(a.wall_samples) or not len(b.wall_samples):
        return NONE
    tol = cfg.wall_tolerance
    ba = _one_way(b, a, h, tol)
    ab = _one_way(a, b, np.asarray(np.linalg.inv(h), dtype=np.float64), tol)
    sup = ba.support + ab.support
    con = ba.conflict + ab.conflict
    score = sup / (sup + con) if sup + con > 0 else 0.0
    agr = 0.5 * (sup + ba.agree_free + ab.agree_free)
    acceptance = agr / (agr + 0.5 * con) if agr + con > 0 else 0.0
    overlap_cells = 0.5 * (ba.overlap + ab.overlap)
    smaller = max(1, min(a.known_cells, b.known_cells))
    rot = h[:2, :2]
    info, spread = _information(
        np.concatenate((ba.pts @ rot.T + h[:2, 2], ab.pts)),
        np.concatenate((ba.normals @ rot.T, ab.normals)),
        np.concatenate((np.full(len(ba.pts), ba.weight), np.full(len(ab.pts), ab.weight))),
    )
    ev = np.linalg.eigvalsh(info)
    return Verification(
        score=float(score),
        acceptance=float(acceptance),
        overlap=float(min(1.0, overlap_cells / smaller)),
        overlap_cells=int(overlap_cells),
        wall_agreement=int(min(ba.support, ab.support)),
        constraint=float(ev[0] / ev[2]) if ev[2] > 0 else 0.0,
        support=float(sup),
        conflict=float(con),
        coverage=float(sup / (ba.landed + ab.landed)) if ba.landed + ab.landed > 0 else 0.0,
        pinning=float(max(0.0, ev[0])),
        spread=spread,
    )


def _level_one_way(x: Level, y: Level, h: NDArray[np.float64], n: int) -> tuple[float, float]:
    pts = x.pts
    if len(pts) > n:
        pts = pts[np.linspace(0, len(pts) - 1, n).astype(np.int64)]
    if not len(pts):
        return 0.0, 0.0
    _, xi, yi = _level_lookup(y, pts @ h[:2, :2].T + h[:2, 2])
    d = y.dist[yi, xi]
    w = len(x.pts) / len(pts) * x.factor
    sup = float(np.count_nonzero(d <= 1.0)) * w
    con = float(np.count_nonzero(y.clear[yi, xi])) * w
    return sup, con


def _level_lookup(
    y: Level, q: NDArray[np.float64]
) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64]]:
    hh, ww = y.walls.shape
    xi = np.rint(q[:, 0]).astype(np.int64)
    yi = np.rint(q[:, 1]).astype(np.int64)
    inside = (xi >= 0) & (xi < ww) & (yi >= 0) & (yi < hh)
    return inside, xi[inside], yi[inside]


def level_evidence(
    a: PreparedMap, b: PreparedMap, h: NDArray[np.float64], factor: int, n: int = 400
) -> tuple[float, float]:
    """Cheap (support, conflict) of ``h`` (working pixels) at search level ``factor``, on at
    most ``n`` walls of each map: to rank hypotheses before the full refinement."""
    la, lb = a.level(factor), b.level(factor)
    hl = rescale(h, 1, factor)
    s1, c1 = _level_one_way(lb, la, hl, n)
    s2, c2 = _level_one_way(la, lb, np.asarray(np.linalg.inv(hl), dtype=np.float64), n)
    return s1 + s2, c1 + c2
