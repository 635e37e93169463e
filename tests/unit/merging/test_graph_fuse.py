"""Cycle consistency, spanning-tree placement, and the log-odds fusion rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from merge_server.merging.fuse import fuse
from merge_server.merging.graph import Edge, inconsistent_edges, place
from merge_server.merging.gridmap import GridMap
from merge_server.merging.se2 import Rigid2


def _e(a: str, b: str, t: Rigid2, w: float) -> Edge:
    return Edge(a, b, t, w, w, "orb")


def test_place_composes_over_the_strongest_edges() -> None:
    t_ab, t_bc = Rigid2(1.0, 0.0, 0.5), Rigid2(0.0, 2.0, -0.2)
    wrong_ac = Rigid2(9.0, 9.0, 2.0)
    placed = place(
        ["a", "b", "c"],
        [_e("a", "b", t_ab, 0.9), _e("b", "c", t_bc, 0.8), _e("a", "c", wrong_ac, 0.1)],
        "a",
    )
    pc = placed["c"][0]
    expect = t_ab @ t_bc
    assert pc.distance_to(expect)[0] < 1e-9 and pc.distance_to(expect)[1] < 1e-9


def test_inconsistent_cycle_drops_its_weakest_edge() -> None:
    t_ab, t_bc = Rigid2(1.0, 0.0, 0.5), Rigid2(0.0, 2.0, -0.2)
    good_ac = t_ab @ t_bc
    edges = [_e("a", "b", t_ab, 0.9), _e("b", "c", t_bc, 0.8)]
    assert inconsistent_edges([*edges, _e("a", "c", good_ac, 0.5)], 0.03, 0.3) == []
    bad = _e("a", "c", good_ac @ Rigid2(0.0, 0.0, math.radians(10)), 0.5)
    dropped = inconsistent_edges([*edges, bad], 0.03, 0.3)
    assert dropped == [bad]


def _g(values: list[list[int]], origin: Rigid2 | None = None) -> GridMap:
    return GridMap(np.array(values, dtype=np.int8), 0.1, origin or Rigid2())


def test_fusion_keeps_unknown_reinforces_agreement_and_shows_disagreement() -> None:
    a = _g([[0, 0, -1, 100], [0, 100, -1, 0]])
    b = _g([[0, 100, -1, -1], [-1, 100, -1, 0]])
    f = fuse({"a": a, "b": b}, {"a": Rigid2(), "b": Rigid2()}, "a")
    d = f.grid.data
    assert d[0, 2] == -1 and d[1, 2] == -1  # nobody saw it
    assert d[0, 0] == 0 and d[1, 1] == 100  # agreement
    assert d[0, 1] == 50 and f.conflict[0, 1]  # free vs occupied: neither wins
    assert d[0, 3] == 100 and not f.conflict[0, 3]  # one robot's view alone is kept
    assert not f.conflict[0, 0]
    # not a cell-wise max: max would make the disputed cell occupied
    assert d[0, 1] != max(a.data[0, 1], b.data[0, 1])


def test_fusion_places_by_pose_on_the_reference_lattice() -> None:
    a = _g([[0, 0], [0, 0]], Rigid2(5.0, 5.0, 0.0))
    b = _g([[100]])  # one cell; its map frame is 0.2 m right and 0.1 m up of a's frame
    f = fuse({"a": a, "b": b}, {"a": Rigid2(), "b": Rigid2(5.2, 5.1, 0.0)}, "a")
    assert f.grid.shape == (2, 3)
    assert f.grid.origin.x == pytest.approx(5.0) and f.grid.origin.y == pytest.approx(5.0)
    assert f.grid.data[1, 2] == 100 and f.grid.data[0, 2] == -1
