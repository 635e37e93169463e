"""Verification of a pairwise hypothesis on the overlap of the two maps, both ways round.

Counts, in cells: walls of one map that land on (within ``wall_tolerance`` of) walls of the
other (agreement), walls that land on the other's free space far from any of its walls
(disagreement), free cells on free cells (agreement). From these:

- ``score``: the wall agreement ratio ``agr_occ / (agr_occ + dis)``, the discriminating part;
- ``acceptance``: Birk and Carpin's acceptance index ``agr / (agr + dis)``;
- ``overlap``: the share of the smaller map's known cells that land on the other's;
- ``constraint``: how well the agreeing walls pin down translation in every direction
  (weakest over strongest eigenvalue of the sum of wall-normal outer products; a single
  straight corridor gives ~0, which would let the maps slide along it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.prepared import FREE, OCC, UNKNOWN, PreparedMap

__all__ = ["Verification", "quick_score", "verify"]


@dataclass(frozen=True)
class Verification:
    score: float
    acceptance: float
    overlap: float
    overlap_cells: int
    wall_agreement: int
    constraint: float

    def passes(self, cfg: MergeConfig) -> bool:
        return (
            self.score >= cfg.min_score
            and self.acceptance >= cfg.min_acceptance
            and self.overlap >= cfg.min_overlap
            and self.overlap_cells >= cfg.min_overlap_cells
            and self.wall_agreement >= cfg.min_wall_agreement
            and self.constraint >= cfg.min_constraint
        )

    def reasons(self, cfg: MergeConfig) -> list[str]:
        """Why :meth:`passes` is false (empty when it passes)."""
        checks = (
            ("wall agreement ratio", self.score, cfg.min_score),
            ("acceptance index", self.acceptance, cfg.min_acceptance),
            ("overlap", self.overlap, cfg.min_overlap),
            ("overlap cells", self.overlap_cells, cfg.min_overlap_cells),
            ("agreeing wall cells", self.wall_agreement, cfg.min_wall_agreement),
            ("constraint", self.constraint, cfg.min_constraint),
        )
        return [f"{n} {v:.3g} < {lo:g}" for n, v, lo in checks if v < lo]


NONE = Verification(0.0, 0.0, 0.0, 0, 0, 0.0)


@dataclass(frozen=True)
class _Side:
    agree_occ: float
    disagree: float
    agree_free: float
    overlap: float
    tensor: NDArray[np.float64]


def _one_way(x: PreparedMap, y: PreparedMap, h: NDArray[np.float64], tol: float) -> _Side:
    """Samples of ``x`` mapped by ``h`` into ``y``."""
    q = x.samples @ h[:2, :2].T + h[:2, 2]
    hh, ww = y.shape
    xi = np.rint(q[:, 0]).astype(np.int64)
    yi = np.rint(q[:, 1]).astype(np.int64)
    inside = (xi >= 0) & (xi < ww) & (yi >= 0) & (yi < hh)
    xi, yi = xi[inside], yi[inside]
    lab = x.sample_labels[inside]
    ylab = y.labels[yi, xi]
    yd = y.dist[yi, xi]
    occ = lab == OCC
    near = yd <= tol
    agree_occ_m = occ & near
    dis_m = occ & ~near & (ylab == FREE)
    free = lab == FREE
    agree_free = float((free & (ylab == FREE)).sum()) * x.free_weight
    known = (ylab != UNKNOWN) | near
    overlap = float((occ & known).sum()) * x.occ_weight + float((free & known).sum()) * (
        x.free_weight
    )
    nrm = x.sample_normals[inside][agree_occ_m]
    return _Side(
        agree_occ=float(agree_occ_m.sum()) * x.occ_weight,
        disagree=float(dis_m.sum()) * x.occ_weight,
        agree_free=agree_free,
        overlap=overlap,
        tensor=nrm.T @ nrm,
    )


def verify(
    a: PreparedMap, b: PreparedMap, h: NDArray[np.float64], cfg: MergeConfig
) -> Verification:
    """Score ``h`` (B working pixels -> A working pixels)."""
    if not len(a.samples) or not len(b.samples):
        return NONE
    tol = cfg.wall_tolerance
    ba = _one_way(b, a, h, tol)
    ab = _one_way(a, b, np.asarray(np.linalg.inv(h), dtype=np.float64), tol)
    agree_occ = ba.agree_occ + ab.agree_occ
    dis = ba.disagree + ab.disagree
    score = agree_occ / (agree_occ + dis) if agree_occ + dis > 0 else 0.0
    agr = 0.5 * agree_occ + 0.5 * (ba.agree_free + ab.agree_free)
    acceptance = agr / (agr + 0.5 * dis) if agr + dis > 0 else 0.0
    ev = np.linalg.eigvalsh(ba.tensor + ab.tensor)
    constraint = float(ev[0] / ev[1]) if ev[1] > 0 else 0.0
    overlap_cells = 0.5 * (ba.overlap + ab.overlap)
    smaller = max(1, min(a.known_cells, b.known_cells))
    return Verification(
        score=float(score),
        acceptance=float(acceptance),
        overlap=float(min(1.0, overlap_cells / smaller)),
        overlap_cells=int(overlap_cells),
        wall_agreement=int(min(ba.agree_occ, ab.agree_occ)),
        constraint=constraint,
    )


def quick_score(
    a: PreparedMap, b: PreparedMap, h: NDArray[np.float64], cfg: MergeConfig, n: int = 1500
) -> float:
    """A cheap one-way wall agreement ratio (B's walls onto A), to rank raw hypotheses
    before the expensive refinement; 0 when fewer than 20 walls land on A's known cells."""
    k = b.occ_pts[np.linspace(0, len(b.occ_pts) - 1, min(n, len(b.occ_pts))).astype(np.int64)]
    q = k @ h[:2, :2].T + h[:2, 2]
    hh, ww = a.shape
    xi = np.rint(q[:, 0]).astype(np.int64)
    yi = np.rint(q[:, 1]).astype(np.int64)
    inside = (xi >= 0) & (xi < ww) & (yi >= 0) & (yi < hh)
    d = a.dist[yi[inside], xi[inside]]
    agree = int((d <= 2 * cfg.wall_tolerance).sum())
    dis = int(((a.labels[yi[inside], xi[inside]] == FREE) & (d > 2 * cfg.wall_tolerance)).sum())
    return agree / (agree + dis) if agree >= 20 else 0.0
