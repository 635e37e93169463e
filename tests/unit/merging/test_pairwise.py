"""Pairwise estimation on real maps with known transforms, and what must be declined."""

from __future__ import annotations

import math

import numpy as np
import pytest

from merge_server.merging.config import MergeConfig
from merge_server.merging.gridmap import GridMap
from merge_server.merging.pairwise import PairEstimate, decide, estimate_pair, to_pixels
from merge_server.merging.prepared import prepare
from merge_server.merging.se2 import Rigid2
from merge_server.merging.verify import Verification, verify
from tests.unit.merging.helpers import (
    errors,
    featureless,
    grid,
    l_room,
    square_room,
    walls_map,
    willow_pair,
)

CFG = MergeConfig()


@pytest.mark.parametrize(("overlap", "seed"), [(0.3, 7), (0.5, 2), (0.7, 3)])
def test_known_transform_recovered_on_willow(overlap: float, seed: int) -> None:
    p = willow_pair(overlap, seed)
    a = prepare(grid(p.a), p.a.resolution, CFG)
    b = prepare(grid(p.b), p.a.resolution, CFG)
    r = estimate_pair(a, b, CFG)
    assert r.best is not None, r.reason
    rot, trans = errors(r.best.transform, p.truth, p.b)
    assert rot < 0.5 and trans < 1.5, (rot, trans, p.truth, r.best.transform)


def test_truth_verifies_and_a_wrong_placement_does_not() -> None:
    p = willow_pair(0.5, 4)
    a = prepare(grid(p.a), p.a.resolution, CFG)
    b = prepare(grid(p.b), p.a.resolution, CFG)
    good = verify(a, b, to_pixels(a, b, p.truth), CFG)
    bad = verify(a, b, to_pixels(a, b, p.truth @ Rigid2(0.0, 0.0, math.radians(40))), CFG)
    assert good.passes(CFG), good.reasons(CFG)
    assert not bad.passes(CFG)
    assert good.score > bad.score + 0.2


def test_rotationally_symmetric_room_is_declined() -> None:
    room = square_room()
    a = prepare(room, room.resolution, CFG)
    b = prepare(room, room.resolution, CFG)
    r = estimate_pair(a, b, CFG)
    assert r.best is None
    assert "ambiguous" in r.reason or "constraint" in r.reason


def test_a_straight_corridor_is_declined_not_slid_along() -> None:
    corridor = walls_map([(5, 90, 195, 90), (5, 110, 195, 110)])
    d = corridor.data.copy()
    d[:, 120:] = -1  # the second robot saw only the west end
    view = GridMap(d, 0.05, Rigid2(0.35, -0.2, 0.0))
    r = estimate_pair(prepare(corridor, 0.05, CFG), prepare(view, 0.05, CFG), CFG)
    assert r.best is None
    assert "pinning" in r.reason or "ambiguous" in r.reason, r.reason


def test_featureless_map_is_declined() -> None:
    p = willow_pair(0.5, 5)
    a = prepare(grid(p.a), p.a.resolution, CFG)
    empty = featureless()
    r = estimate_pair(a, prepare(empty, empty.resolution, CFG), CFG)
    assert r.best is None and r.reason


def test_different_resolution_and_origin_are_honoured() -> None:
    # the cut pairs render B at a random resolution ratio; find one that differs
    for seed in range(20, 40):
        p = willow_pair(0.6, seed)
        if abs(p.resolution_ratio - 1.0) > 0.03:
            break
    else:
        pytest.fail("no pair with a different resolution")
    assert p.b.resolution != p.a.resolution
    a = prepare(grid(p.a), p.a.resolution, CFG)
    b = prepare(grid(p.b), p.a.resolution, CFG)
    r = estimate_pair(a, b, CFG)
    assert r.best is not None, r.reason
    rot, trans = errors(r.best.transform, p.truth, p.b)
    assert rot < 0.5 and trans < 2.0


def test_wrong_guess_is_not_accepted_over_the_search() -> None:
    p = willow_pair(0.5, 6)
    a = prepare(grid(p.a), p.a.resolution, CFG)
    b = prepare(grid(p.b), p.a.resolution, CFG)
    wrong = to_pixels(a, b, p.truth @ Rigid2(3.0, -2.0, 1.0))
    r = estimate_pair(a, b, CFG, guesses=(wrong,))
    assert r.best is not None
    rot, trans = errors(r.best.transform, p.truth, p.b)
    assert rot < 0.5 and trans < 1.5
    assert np.isfinite(r.best.score)


def _estimate(shift: float, support: float, conflict: float, score: float) -> PairEstimate:
    h = np.array([[1.0, 0.0, shift], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    v = Verification(
        score=score,
        acceptance=0.99,
        overlap=0.5,
        overlap_cells=5000,
        wall_agreement=int(support / 2),
        constraint=0.5,
        support=support,
        conflict=conflict,
        coverage=0.9,
        pinning=300.0,
        spread=80.0,
    )
    return PairEstimate(Rigid2(shift * 0.05, 0.0, 0.0), h, v, "test")


@pytest.mark.parametrize(
    ("rival", "accepted"),
    [
        ((40.0, 300.0, 10.0, 0.97), True),  # far weaker: accepted
        ((1.5, 990.0, 10.0, 0.99), True),  # the same placement, a pixel off: not a rival
        ((40.0, 800.0, 5.0, 0.99), False),  # most of the walls, agreeing as well: ambiguous
        ((40.0, 700.0, 0.0, 1.0), False),  # 60 % of the evidence: ambiguous
        ((40.0, 1800.0, 300.0, 0.86), False),  # far more walls despite conflicts: ambiguous
        ((40.0, 1800.0, 900.0, 0.67), True),  # ... but not when most of it conflicts
    ],
)
def test_a_rival_placement_decides_whether_the_best_is_accepted(
    rival: tuple[float, float, float, float], accepted: bool
) -> None:
    room = l_room()
    b = prepare(room, room.resolution, CFG)
    best = _estimate(0.0, 1000.0, 10.0, 0.99)
    assert best.verification.passes(CFG), best.verification.reasons(CFG)
    res = decide(b, b, [best, _estimate(*rival)], CFG)
    assert res.accepted is accepted, res.reason
    assert accepted or "ambiguous" in res.reason
