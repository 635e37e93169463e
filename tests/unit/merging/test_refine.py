"""Refinement: point-to-line pulls on the squared distance field, coarse to fine, batched."""

from __future__ import annotations

import math

import numpy as np

from merge_server.merging.config import MergeConfig
from merge_server.merging.prepared import prepare
from merge_server.merging.refine import refine
from tests.unit.merging.helpers import l_room

CFG = MergeConfig()


def _about(cx: float, cy: float, deg: float, dx: float, dy: float) -> np.ndarray:
    """Turn by ``deg`` about (cx, cy), then shift by (dx, dy): a 3x3 pixel transform."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array(
        [
            [c, -s, cx - c * cx + s * cy + dx],
            [s, c, cy - s * cx - c * cy + dy],
            [0.0, 0.0, 1.0],
        ]
    )


def _error(h: np.ndarray) -> tuple[float, float]:
    """(turn in degrees, largest move of the room's corners in pixels) away from identity."""
    corners = np.array([[20.0, 20.0], [180.0, 20.0], [20.0, 180.0], [180.0, 100.0]])
    moved = corners @ h[:2, :2].T + h[:2, 2] - corners
    return math.degrees(abs(math.atan2(h[1, 0], h[0, 0]))), float(np.hypot(*moved.T).max())


def test_an_offset_room_is_pulled_back_to_a_fraction_of_a_cell() -> None:
    room = prepare(l_room(), 0.05, CFG)
    start = _about(100, 100, 2.5, 4.4, -3.6)
    assert _error(start)[1] > 5
    rot, move = _error(refine(room, room, start, CFG, from_factor=4))
    assert rot < 0.05 and move < 0.25, (rot, move)


def test_hypotheses_refined_together_match_one_at_a_time() -> None:
    room = prepare(l_room(), 0.05, CFG)
    starts = np.stack([_about(100, 100, 1.5, 3.0, 2.0), _about(60, 140, -2.0, -2.5, 1.0)])
    together = refine(room, room, starts, CFG, from_factor=4)
    for h, t in zip(starts, together, strict=True):
        np.testing.assert_allclose(refine(room, room, h, CFG, from_factor=4), t, atol=1e-9)
        assert _error(t)[1] < 0.25


def test_a_placement_far_away_is_not_pulled_onto_the_right_one() -> None:
    # 40 cells off: beyond every capture distance, so it is not dragged back to the truth
    room = prepare(l_room(), 0.05, CFG)
    far = _about(100, 100, 0.0, 40.0, 0.0)
    assert _error(refine(room, room, far, CFG, from_factor=2))[1] > 20
