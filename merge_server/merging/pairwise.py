"""Where does map B sit in map A? Hypotheses from ORB (and, where ORB finds too little, from
the Hough-spectrum method), each refined by ICP and verified; the best one is accepted only
if it passes verification and no distinct rival (including the map's own 90/180/270-degree
symmetries) verifies nearly as well: declining is fine, a wrong merge is not."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.features import match_features, orb_features
from merge_server.merging.hough import correlate, hough_hypotheses
from merge_server.merging.prepared import PreparedMap
from merge_server.merging.refine import icp
from merge_server.merging.rigid import ransac_rigid
from merge_server.merging.se2 import Rigid2, rigid_from_matrix
from merge_server.merging.verify import Verification, quick_score, verify

__all__ = ["PairEstimate", "PairResult", "estimate_pair", "evaluate", "search_factor"]


@dataclass(frozen=True, eq=False)
class PairEstimate:
    """One verified hypothesis: ``transform`` maps B's map frame (metres) into A's."""

    transform: Rigid2
    pixels: NDArray[np.float64]  # the same, B working pixels -> A working pixels (3x3)
    verification: Verification
    method: str

    @property
    def score(self) -> float:
        return self.verification.score


@dataclass(frozen=True, eq=False)
class PairResult:
    best: PairEstimate | None  # the accepted estimate, or None when declined
    candidates: tuple[PairEstimate, ...] = field(default=())  # every verified one, best first
    reason: str = ""  # why it was declined

    @property
    def accepted(self) -> bool:
        return self.best is not None


def search_factor(a: PreparedMap, b: PreparedMap, cfg: MergeConfig) -> int:
    return max(1, math.ceil(max(*a.shape, *b.shape) / cfg.search_size))


def _up(h: NDArray[np.float64], f: int) -> NDArray[np.float64]:
    """Search-level transform -> working-level transform."""
    if f == 1:
        return h
    s = np.array([[f, 0.0, (f - 1) / 2], [0.0, f, (f - 1) / 2], [0.0, 0.0, 1.0]])
    return np.asarray(s @ h @ np.linalg.inv(s))


def to_metric(a: PreparedMap, b: PreparedMap, h: NDArray[np.float64]) -> Rigid2:
    return rigid_from_matrix(a.to_map @ h @ np.linalg.inv(b.to_map))


def to_pixels(a: PreparedMap, b: PreparedMap, t: Rigid2) -> NDArray[np.float64]:
    return np.asarray(np.linalg.inv(a.to_map) @ t.matrix() @ b.to_map)


def evaluate(
    a: PreparedMap, b: PreparedMap, h: NDArray[np.float64], cfg: MergeConfig, method: str
) -> PairEstimate:
    """Refine ``h`` by ICP and verify it (the unrefined one is kept if it verifies better)."""
    r = icp(a, b, h, cfg)
    v = verify(a, b, r, cfg)
    return PairEstimate(to_metric(a, b, r), r, v, method)


def orb_hypotheses(
    a: PreparedMap, b: PreparedMap, f: int, cfg: MergeConfig
) -> list[NDArray[np.float64]]:
    ka, da = orb_features(a.level(f), cfg)
    kb, db = orb_features(b.level(f), cfg)
    ia, ib = match_features(da, db, cfg.ratio)
    if len(ia) < cfg.min_inliers:
        return []
    models = ransac_rigid(
        ka[ia],
        kb[ib],
        iterations=cfg.ransac_iterations,
        threshold=cfg.ransac_threshold,
        min_inliers=cfg.min_inliers,
        hypotheses=cfg.hypotheses,
    )
    return [_up(m, f) for m, _ in models]


def _distinct(b: PreparedMap, h1: NDArray[np.float64], h2: NDArray[np.float64]) -> bool:
    """True when two hypotheses put B in clearly different places (> 3 px or > 2 degrees)."""
    c = b.occ_pts.mean(0) if len(b.occ_pts) else np.zeros(2)
    p1, p2 = h1[:2, :2] @ c + h1[:2, 2], h2[:2, :2] @ c + h2[:2, 2]
    d_rot = abs(math.atan2(h1[1, 0], h1[0, 0]) - math.atan2(h2[1, 0], h2[0, 0]))
    d_rot = min(d_rot, 2 * math.pi - d_rot)
    return bool(np.hypot(*(p1 - p2)) > 3.0 or d_rot > math.radians(2.0))


def _coarse_factor(a: PreparedMap, b: PreparedMap, cfg: MergeConfig) -> int:
    return max(1, math.ceil(max(*a.shape, *b.shape) / (cfg.search_size / 2)))


def _rivals(
    a: PreparedMap, b: PreparedMap, best: PairEstimate, cfg: MergeConfig
) -> list[PairEstimate]:
    """Other placements a symmetric or repetitive map would allow: the best rotation turned
    by 0, 90, 180 and 270 degrees (give or take a degree), each with its best translations by
    correlation; the most promising few are refined and verified."""
    hf = _coarse_factor(a, b, cfg)
    th = math.atan2(best.pixels[1, 0], best.pixels[0, 0])
    thetas = [th + k * math.pi / 2 for k in range(4)]
    raw = [_up(h, hf) for _, h in correlate(a.level(hf), b.level(hf), thetas, 4)]
    raw = [h for h in raw if _distinct(b, h, best.pixels)]
    return _refine_best(a, b, raw, cfg, best.method, cfg.rivals)


def _refine_best(
    a: PreparedMap,
    b: PreparedMap,
    raw: list[NDArray[np.float64]],
    cfg: MergeConfig,
    method: str,
    k: int,
) -> list[PairEstimate]:
    """Refine and verify the ``k`` mutually distinct raw hypotheses that score best."""
    scored = sorted(((quick_score(a, b, h, cfg), i) for i, h in enumerate(raw)), reverse=True)
    out: list[PairEstimate] = []
    for q, i in scored:
        if len(out) == k or q < 0.1:
            break
        if all(_distinct(b, raw[i], o.pixels) for o in out):
            out.append(evaluate(a, b, raw[i], cfg, method))
    return out


def estimate_pair(
    a: PreparedMap,
    b: PreparedMap,
    cfg: MergeConfig,
    *,
    guesses: tuple[NDArray[np.float64], ...] = (),
    fallback: bool = True,
) -> PairResult:
    """Estimate B -> A. ``guesses`` (working-pixel 3x3, e.g. the kept transform or a known
    initial pose) are refined and verified alongside the searched hypotheses."""
    if len(a.occ_pts) < cfg.min_wall_agreement or len(b.occ_pts) < cfg.min_wall_agreement:
        return PairResult(None, (), "too few occupied cells to match")
    f = search_factor(a, b, cfg)
    cands = [evaluate(a, b, g, cfg, "guess") for g in guesses]
    cands += _refine_best(a, b, orb_hypotheses(a, b, f, cfg), cfg, "orb", 3)
    if fallback and not any(c.verification.passes(cfg) for c in cands):
        hf = _coarse_factor(a, b, cfg)
        hyps = hough_hypotheses(a.level(hf), b.level(hf), cfg.hough_rotations)
        cands += _refine_best(a, b, [_up(h, hf) for h in hyps], cfg, "hough", 3)
    cands.sort(key=lambda c: (c.score, c.verification.wall_agreement), reverse=True)
    ok = [c for c in cands if c.verification.passes(cfg)]
    if not ok:
        why = "; ".join(cands[0].verification.reasons(cfg)) if cands else "no hypothesis"
        return PairResult(None, tuple(cands), f"not verified ({why})")
    pool = ok + [c for c in _rivals(a, b, ok[0], cfg) if c.verification.passes(cfg)]
    pool.sort(key=lambda c: (c.score, c.verification.wall_agreement), reverse=True)
    best = pool[0]
    for r in pool[1:]:
        if r.score >= best.score - cfg.ambiguity_margin and _distinct(b, r.pixels, best.pixels):
            return PairResult(
                None,
                tuple(cands),
                f"ambiguous: a rival placement {math.degrees(r.transform.theta):.1f} deg "
                f"scores {r.score:.3f} vs {best.score:.3f}",
            )
    return PairResult(best, tuple(cands), "")
