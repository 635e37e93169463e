"""The view's map frames: applying a delta's rectangles to the old grid gives the new grid,
a grown or shifted grid is sent whole, and malformed frames are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fleetmap.view.command import parse_listen, read_token
from fleetmap.view.frames import changed_rects, decode_map_frame, map_frame
from protocol.grid import OccupancyGrid
from protocol.gridcodec import MapStreamEncoder
from protocol.messages import MapDelta


def grid(w: int = 130, h: int = 70, seed: int = 0) -> OccupancyGrid:
    rng = np.random.default_rng(seed)
    return OccupancyGrid(rng.integers(-1, 101, (h, w), dtype=np.int8), 0.05, -1.0, 2.0)


def apply(frame: bytes, onto: np.ndarray | None) -> np.ndarray:
    """What the page does with a frame (in map rows, row 0 at the bottom)."""
    head, rects = decode_map_frame(frame)
    out = np.full((head["h"], head["w"]), -2, np.int8) if head["full"] else onto.copy()
    for (c, r, w, h), cells in zip(head["rects"], rects, strict=True):
        out[r : r + h, c : c + w] = cells
    return out


def test_a_delta_frame_turns_the_old_grid_into_the_new_one() -> None:
    enc = MapStreamEncoder("global", "00000000000000aa")
    old = grid()
    enc.update(old, 1.0)
    data = old.data.copy()
    data[3:9, 40:45] = 100  # one tile
    data[69, 129] = 0  # the clipped corner tile
    new = OccupancyGrid(data, old.resolution, old.origin_x, old.origin_y)
    msg = enc.update(new, 2.0)
    assert isinstance(msg, MapDelta)
    rects = changed_rects(msg, old)
    assert rects is not None and len(rects) == 2
    assert (128, 64, 2, 6) in rects  # edge tiles clipped to the grid
    frame = map_frame("global", new, map_id="00000000000000aa", seq=2, stamp=2.0, rects=rects)
    assert np.array_equal(apply(frame, old.data), new.data)
    head, _ = decode_map_frame(frame)
    assert (head["full"], head["seq"], head["stamp"], head["src"]) == (False, 2, 2.0, "global")


def test_a_grown_or_shifted_grid_is_sent_whole() -> None:
    enc = MapStreamEncoder("r1", "00000000000000ab")
    old = grid(64, 64)
    enc.update(old, 1.0)
    bigger = OccupancyGrid(
        old.placed_into(96, 64, 32, 0), old.resolution, old.origin_x - 32 * 0.05, old.origin_y
    )
    msg = enc.update(bigger, 2.0)
    assert isinstance(msg, MapDelta) and msg.shift_col == 32
    assert changed_rects(msg, old) is None
    assert changed_rects(msg, None) is None
    frame = map_frame("r1", bigger, map_id="00000000000000ab", seq=2, stamp=0.0, rects=None)
    assert np.array_equal(apply(frame, None), bigger.data)


def test_malformed_frames_are_refused() -> None:
    frame = map_frame("global", grid(), map_id="00000000000000aa", seq=1, stamp=0.0, rects=None)
    with pytest.raises(ValueError, match="shorter"):
        decode_map_frame(frame[:2])
    with pytest.raises(ValueError):
        decode_map_frame(frame[:-5])


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("127.0.0.1:8080", ("127.0.0.1", 8080)),
        ("[::1]:0", ("::1", 0)),
        ("0.0.0.0:80", ("0.0.0.0", 80)),
    ],
)
def test_listen_addresses(text: str, want: tuple[str, int]) -> None:
    assert parse_listen(text) == want


@pytest.mark.parametrize("text", ["8080", "localhost", ":8080", "host:port", "h:70000"])
def test_bad_listen_addresses_are_named(text: str) -> None:
    with pytest.raises(ValueError, match=f"--listen {text!r}"):
        parse_listen(text)


def test_a_token_file_needs_a_long_single_word(tmp_path: Path) -> None:
    f = tmp_path / "token"
    f.write_text("short\n")
    with pytest.raises(ValueError, match="at least 16"):
        read_token(f)
    f.write_text("two words that are long enough\n")
    with pytest.raises(ValueError, match="one word"):
        read_token(f)
    f.write_text("abcdefghijklmnopqrstuvwxyz\n")
    assert read_token(f) == "abcdefghijklmnopqrstuvwxyz"
    with pytest.raises(ValueError, match="missing"):
        read_token(tmp_path / "missing")
