"""Where does map B sit in map A? Hypotheses from both estimators (ORB and the Hough
spectrum), screened at a coarse level, refined coarse to fine and verified on the
full-resolution maps, all by the same evidence; the best is accepted only if it passes
verification and no distinct placement found along the way (its 90, 180 and 270-degree
turns are always searched) explains the maps nearly as well: declining is fine, a wrong
merge is not."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.prepared import PreparedMap
from merge_server.merging.refine import refine
from merge_server.merging.se2 import Rigid2, rigid_from_matrix
from merge_server.merging.search import Hypothesis, hough_hypotheses, level_factor, orb_hypotheses
from merge_server.merging.verify import Verification, level_evidence, verify

__all__ = [
    "PairEstimate",
    "PairResult",
    "candidates",
    "estimate_pair",
    "rivalry",
    "to_metric",
    "to_pixels",
]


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


def to_metric(a: PreparedMap, b: PreparedMap, h: NDArray[np.float64]) -> Rigid2:
    return rigid_from_matrix(a.to_map @ h @ np.linalg.inv(b.to_map))


def to_pixels(a: PreparedMap, b: PreparedMap, t: Rigid2) -> NDArray[np.float64]:
    return np.asarray(np.linalg.inv(a.to_map) @ t.matrix() @ b.to_map)


def displacement(b: PreparedMap, h1: NDArray[np.float64], h2: NDArray[np.float64]) -> float:
    """How far apart two placements put B's walls (the largest move of a wall sample, in
    working pixels)."""
    pts = b.wall_samples
    if len(pts) > 64:
        pts = pts[np.linspace(0, len(pts) - 1, 64).astype(np.int64)]
    if not len(pts):
        return 0.0
    d = pts @ (h1[:2, :2] - h2[:2, :2]).T + (h1[:2, 2] - h2[:2, 2])
    return float(np.sqrt((d * d).sum(1).max()))


def evaluate(
    a: PreparedMap, b: PreparedMap, hyps: list[Hypothesis], cfg: MergeConfig
) -> list[PairEstimate]:
    """The distinct placements among ``hyps``, refined and verified, best evidence first.

    Every hypothesis is first aligned at a coarse screening level and scored there,
    cheaply; the ``refine_candidates`` best distinct ones are refined to the working
    resolution and verified there, and so are the ``wide_candidates`` that agree on the most
    walls despite conflicts (where the maps are distorted, the right placement can look like
    that, and it must be seen to make a local fit ambiguous)."""
    if not hyps:
        return []
    screen = level_factor(a, b, cfg.screen_size)
    scored: list[tuple[float, float, NDArray[np.float64], str]] = []
    for start in sorted({max(hy.factor, screen) for hy in hyps}):
        group = [hy for hy in hyps if max(hy.factor, screen) == start]
        hs = refine(
            a, b, np.stack([hy.pixels for hy in group]), cfg, from_factor=start, to_factor=screen
        )
        for hy, h in zip(group, hs, strict=True):
            sup, con = level_evidence(a, b, h, screen)
            scored.append((sup - cfg.conflict_weight * con, sup, h, hy.method))
    kept: list[tuple[NDArray[np.float64], str]] = []

    def keep(order: list[tuple[float, float, NDArray[np.float64], str]], n: int) -> None:
        for value, _, h, method in order:
            if n == 0 or value == -math.inf:
                return
            if all(displacement(b, h, k) > 2.0 * screen + 1.0 for k, _ in kept):
                kept.append((h, method))  # (the same placement found twice is refined once)
                n -= 1

    keep(sorted((t for t in scored if t[0] > 0), key=lambda t: -t[0]), cfg.refine_candidates)
    keep(sorted((t for t in scored if t[0] <= 0), key=lambda t: -t[1]), cfg.wide_candidates)
    if not kept:
        return []
    final = refine(a, b, np.stack([h for h, _ in kept]), cfg, from_factor=screen, aligned=True)
    return _merge(
        [],
        [
            PairEstimate(to_metric(a, b, r), r, verify(a, b, r, cfg), m)
            for r, (_, m) in zip(final, kept, strict=True)
        ],
        b,
        cfg,
    )


def _merge(
    old: list[PairEstimate], new: list[PairEstimate], b: PreparedMap, cfg: MergeConfig
) -> list[PairEstimate]:
    """The union of two candidate lists, a placement found in both kept once (the better
    evidenced), best evidence first."""
    out: list[PairEstimate] = []
    for e in sorted([*old, *new], key=lambda e: -e.verification.evidence(cfg)):
        if all(displacement(b, e.pixels, o.pixels) > cfg.distinct_pixels for o in out):
            out.append(e)
    return out


def _turns(e: PairEstimate) -> list[float]:
    """The rotation of ``e`` (B pixels -> A pixels) and its 90, 180 and 270-degree turns."""
    th = math.atan2(e.pixels[1, 0], e.pixels[0, 0])
    return [th + k * math.pi / 2 for k in range(4)]


def candidates(
    a: PreparedMap,
    b: PreparedMap,
    cfg: MergeConfig,
    *,
    guesses: tuple[NDArray[np.float64], ...] = (),
    fallback: bool = True,
) -> list[PairEstimate]:
    """Every distinct verified placement the search found, best evidence first.

    ORB (and the guesses) first. If their best passes verification, its rivals are
    searched (by correlation at its rotation and its 90, 180 and 270-degree turns, where a
    symmetric or repetitive map would put B as well); if not, and with ``fallback``, the
    Hough-spectrum estimator searches every dominant wall direction, and its best's
    rivals are searched in turn. Every candidate is judged by the same verification."""
    hyps = [Hypothesis(g, cfg.guess_factor, math.inf, "guess") for g in guesses]
    cands = evaluate(a, b, hyps + orb_hypotheses(a, b, cfg), cfg)
    passed = bool(cands) and cands[0].verification.passes(cfg)
    if not passed and fallback:
        found = hough_hypotheses(a, b, cfg)[: cfg.hough_candidates]
        cands = _merge(cands, evaluate(a, b, found, cfg), b, cfg)
        passed = bool(cands) and cands[0].verification.passes(cfg)
    if passed:
        rivals = hough_hypotheses(a, b, cfg, _turns(cands[0]))[: cfg.hough_candidates]
        cands = _merge(cands, evaluate(a, b, rivals, cfg), b, cfg)
    return cands


def estimate_pair(
    a: PreparedMap,
    b: PreparedMap,
    cfg: MergeConfig,
    *,
    guesses: tuple[NDArray[np.float64], ...] = (),
    fallback: bool = True,
) -> PairResult:
    """Estimate B -> A. ``guesses`` (working-pixel 3x3, e.g. the kept transform or a known
    initial pose) are refined and verified alongside the searched hypotheses; without
    ``fallback`` the Hough-spectrum estimator only searches for rivals of what ORB found."""
    if len(a.wall_pts) < cfg.min_wall_agreement or len(b.wall_pts) < cfg.min_wall_agreement:
        return PairResult(None, (), "too few walls to match")
    return decide(a, b, candidates(a, b, cfg, guesses=guesses, fallback=fallback), cfg)


def rivalry(
    best: Verification,
    best_pixels: NDArray[np.float64],
    r: PairEstimate,
    b: PreparedMap,
    cfg: MergeConfig,
) -> str:
    """Why the distinct placement ``r`` makes ``best`` ambiguous ("" when it does not): it
    has ``ambiguity_ratio`` of the evidence, or nearly as many agreeing walls at nearly the
    same score, or far more agreeing walls at a fair score (distorted maps look like that).
    Placements within ``rival_pixels`` of the best are the same one."""
    if displacement(b, r.pixels, best_pixels) < cfg.rival_pixels:
        return ""
    rv = r.verification
    close = (
        rv.support >= cfg.rival_support * best.support and rv.score >= best.score - cfg.rival_score
    )
    wider = rv.support >= cfg.wider_support * best.support and rv.score >= cfg.wider_score
    if not (close or wider or rv.evidence(cfg) >= cfg.ambiguity_ratio * best.evidence(cfg)):
        return ""
    return (
        f"a placement turned {math.degrees(r.transform.theta):.1f} deg explains the maps "
        f"{'nearly as well' if close or not wider else 'more widely'} ({rv.support:.0f} agreeing "
        f"and {rv.conflict:.0f} conflicting wall cells, against {best.support:.0f} and "
        f"{best.conflict:.0f})"
    )


def decide(
    a: PreparedMap, b: PreparedMap, cands: list[PairEstimate], cfg: MergeConfig
) -> PairResult:
    """Accept the best-evidenced candidate if it passes verification and no rival makes it
    ambiguous (:func:`rivalry`)."""
    if not cands:
        return PairResult(None, (), "no hypothesis")
    best = cands[0]
    v = best.verification
    if not v.passes(cfg):
        return PairResult(None, tuple(cands), f"not verified ({'; '.join(v.reasons(cfg))})")
    for r in cands[1:]:
        why = rivalry(v, best.pixels, r, b, cfg)
        if why:
            return PairResult(None, tuple(cands), f"ambiguous: {why}")
    return PairResult(best, tuple(cands), "")
