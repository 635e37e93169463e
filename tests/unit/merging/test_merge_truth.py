"""The merge benchmark's ground-truth strata (fleetmap/devtools/synthetic/merge_truth.py): a
corridor and a symmetric hall are self-similar, an asymmetric room is not; wall length counts
what both views saw."""

from __future__ import annotations

import numpy as np
import pytest

from fleetmap.devtools.synthetic.merge_truth import (
    SELF_SIMILAR,
    overlap_truth,
    self_similarity,
    wall_bin,
)
from protocol.grid import OccupancyGrid


def _grid(walls: np.ndarray, res: float = 0.1) -> OccupancyGrid:
    return OccupancyGrid(np.where(walls, 100, 0).astype(np.int8), res, 0.0, 0.0)


def test_an_l_of_walls_is_not_self_similar() -> None:
    g = np.zeros((60, 60), bool)
    g[5, 5:55] = True
    g[5:30, 5] = True
    assert self_similarity(g, 10) < SELF_SIMILAR


def test_a_corridor_fits_itself_shifted_along_its_walls() -> None:
    g = np.zeros((30, 100), bool)
    g[5, :] = True
    g[20, :] = True
    assert self_similarity(g, 10) > SELF_SIMILAR


def test_a_symmetric_hall_fits_itself_turned_by_180_degrees() -> None:
    g = np.zeros((40, 60), bool)
    g[5, 5:55] = g[35, 5:55] = True
    g[5:36, 5] = g[5:36, 54] = True
    assert self_similarity(g, 10) > SELF_SIMILAR


def test_an_asymmetric_room_is_not_and_the_identity_does_not_count() -> None:
    g = np.zeros((60, 60), bool)
    g[5, 5:55] = g[5:55, 5] = True
    g[30, 5:20] = True  # an inner wall on one side
    g[40:55, 40] = True  # and a different one on the other
    assert self_similarity(g, 10) < SELF_SIMILAR
    assert self_similarity(g, 0) == pytest.approx(1.0)  # a one-cell shift is within tolerance


def test_overlap_truth_counts_only_shared_walls() -> None:
    walls = np.zeros((50, 50), bool)
    walls[10, 5:45] = True  # 40 cells = 4 m at 0.1 m
    walls[40, 5:45] = True
    shared = np.zeros_like(walls)
    shared[:25] = True  # both views saw only the first wall
    t = overlap_truth(_grid(walls), shared)
    assert t.shared_wall_m == pytest.approx(4.0)
    assert t.self_similar  # one straight wall shifted along itself
    assert wall_bin(t.shared_wall_m) == "< 5 m"
    assert wall_bin(5.0) == "5-15 m" and wall_bin(15.0) == ">= 15 m"
    assert overlap_truth(_grid(walls), np.zeros_like(walls)).shared_wall_m == 0.0
