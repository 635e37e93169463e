"""Verification: distance-field support, free-space conflicts, the side a wall was seen from,
speckle, and how well the agreeing walls pin a placement down."""

from __future__ import annotations

import numpy as np

from merge_server.merging.config import MergeConfig
from merge_server.merging.gridmap import GridMap
from merge_server.merging.prepared import prepare
from merge_server.merging.verify import verify
from tests.unit.merging.helpers import l_room, walls_map

CFG = MergeConfig()
IDENTITY = np.eye(3)


def _shift(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def test_the_same_room_verifies_and_a_shifted_one_does_not() -> None:
    room = prepare(l_room(), 0.05, CFG)
    good = verify(room, room, IDENTITY, CFG)
    assert good.passes(CFG), good.reasons(CFG)
    assert good.score > 0.99 and good.conflict == 0
    bad = verify(room, room, _shift(12, -9), CFG)
    assert not bad.passes(CFG) and bad.conflict > 50


def test_speckle_is_neither_support_nor_conflict() -> None:
    clean = l_room()
    d = clean.data.copy()
    rng = np.random.default_rng(3)
    ys, xs = np.nonzero(d == 0)
    pick = rng.choice(len(ys), 150, replace=False)
    d[ys[pick], xs[pick]] = 100  # isolated hits, as passing people or lidar noise leave them
    noisy = GridMap(d, clean.resolution)
    v = verify(prepare(clean, 0.05, CFG), prepare(noisy, 0.05, CFG), IDENTITY, CFG)
    assert v.conflict < 5 and v.score > 0.99


def test_a_wall_where_the_other_map_saw_free_space_conflicts() -> None:
    room = l_room()
    d = room.data.copy()
    d[60, 110:175] = 100  # a wall across open floor of the first map
    blocked = GridMap(d, room.resolution)
    v = verify(prepare(room, 0.05, CFG), prepare(blocked, 0.05, CFG), IDENTITY, CFG)
    assert 40 <= v.conflict <= 80, v.conflict


def test_walls_back_to_back_do_not_support() -> None:
    # two maps that both end at a wall, one seen from the west and one from the east:
    # laid so the walls coincide, they share no free space and agree on nothing
    west = np.full((120, 120), -1, dtype=np.int8)
    west[10:110, 10:60] = 0
    west[10:110, 60] = 100
    east = np.fliplr(west).copy()  # its wall at x=59, free space to the east
    a = prepare(GridMap(west, 0.05), 0.05, CFG)
    b = prepare(GridMap(east, 0.05), 0.05, CFG)
    v = verify(a, b, _shift(1, 0), CFG)  # B's wall onto A's wall
    assert v.support == 0
    same_side = verify(a, a, IDENTITY, CFG)
    assert same_side.support > 100


def test_a_straight_corridor_pins_nothing_along_it_and_a_corner_pins_everything() -> None:
    corridor = prepare(walls_map([(10, 80, 190, 80), (10, 110, 190, 110)]), 0.05, CFG)
    v = verify(corridor, corridor, IDENTITY, CFG)
    assert v.support > 500 and v.pinning < 10
    assert "pinning" in " ".join(v.reasons(CFG))
    room = prepare(l_room(), 0.05, CFG)
    assert verify(room, room, IDENTITY, CFG).pinning > 5 * CFG.min_pinning
