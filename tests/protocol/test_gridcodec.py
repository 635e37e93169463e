from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from protocol.errors import DecodeError, SequenceGap
from protocol.grid import OccupancyGrid
from protocol.gridcodec import (
    MapReceiver,
    MapStreamEncoder,
    apply_delta,
    decode_snapshot,
    encode_delta,
    encode_snapshot,
    grid_header,
)
from protocol.mapfile import read_map
from protocol.messages import COMPRESSIONS, GridHeader, MapDelta, MapSnapshot

DATA = Path(__file__).resolve().parents[1] / "data" / "maps"
MAP_ID = "00112233aabbccdd"


@pytest.fixture(scope="module")
def real_map() -> OccupancyGrid:
    return read_map(DATA / "aws_bookstore" / "map.yaml")


def _reveal(full: OccupancyGrid, steps: int) -> list[OccupancyGrid]:
    """Growing views of a real map: a disc around a moving point reveals cells, the way a
    robot's map fills in (rows/cols outside the disc stay unknown)."""
    h, w = full.data.shape
    rr, cc = np.mgrid[0:h, 0:w]
    known = np.zeros((h, w), dtype=bool)
    views = []
    for i in range(steps):
        t = i / max(steps - 1, 1)
        cy, cx = h * (0.3 + 0.4 * t), w * (0.2 + 0.6 * t)
        known |= (rr - cy) ** 2 + (cc - cx) ** 2 < (0.25 * w) ** 2
        data = np.where(known, full.data, np.int8(-1)).astype(np.int8)
        views.append(OccupancyGrid(data, full.resolution, full.origin_x, full.origin_y))
    return views


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_snapshot_reproduces_a_real_map_exactly(real_map: OccupancyGrid, compression: str) -> None:
    msg = encode_snapshot(
        real_map, source="r1", map_id=MAP_ID, seq=1, stamp=1.0, compression=compression
    )
    wire = MapSnapshot.decode(msg.encode())
    assert decode_snapshot(wire).equals(real_map)
    if compression != "none":
        assert len(msg.payload) < 0.05 * real_map.data.size


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_delta_chain_reproduces_the_map(real_map: OccupancyGrid, compression: str) -> None:
    enc = MapStreamEncoder("r1", MAP_ID, compression=compression)
    rx = MapReceiver()
    views = _reveal(real_map, 6)
    kinds = []
    for i, view in enumerate(views):
        msg = enc.update(view, float(i))
        assert msg is not None
        kinds.append(type(msg).__name__)
        if isinstance(msg, MapSnapshot):
            rx.on_snapshot(MapSnapshot.decode(msg.encode()))
        else:
            assert rx.on_delta(MapDelta.decode(msg.encode()))
        assert rx.grid is not None and rx.grid.equals(view)
    assert kinds == ["MapSnapshot"] + ["MapDelta"] * 5
    assert rx.grid is not None and rx.grid.equals(real_map) is False  # corners never revealed
    assert enc.update(views[-1], 9.0) is None  # unchanged map: nothing to send


def test_missed_delta_is_detected_and_snapshot_recovers(real_map: OccupancyGrid) -> None:
    enc = MapStreamEncoder("r1", MAP_ID)
    rx = MapReceiver()
    v = _reveal(real_map, 4)
    first = enc.update(v[0], 0.0)
    assert isinstance(first, MapSnapshot)
    rx.on_snapshot(first)
    enc.update(v[1], 1.0)  # lost on the way
    third = enc.update(v[2], 2.0)
    assert isinstance(third, MapDelta)
    with pytest.raises(SequenceGap):
        rx.on_delta(third)
    assert rx.grid is not None and rx.grid.equals(v[0])  # nothing half-applied
    rx.on_snapshot(enc.snapshot(2.5))
    assert rx.grid is not None and rx.grid.equals(v[2])
    fourth = enc.update(v[3], 3.0)
    assert isinstance(fourth, MapDelta) and rx.on_delta(fourth)
    assert rx.grid is not None and rx.grid.equals(v[3])
    assert not rx.on_delta(fourth)  # duplicate is ignored


def test_delta_from_a_restarted_robot_needs_a_snapshot(real_map: OccupancyGrid) -> None:
    rx = MapReceiver()
    rx.on_snapshot(MapStreamEncoder("r1", MAP_ID).snapshot(0.0))
    other = MapStreamEncoder("r1", "ffffffffffffffff")
    other.update(real_map, 0.0)
    d = other.update(_reveal(real_map, 1)[0], 1.0)
    assert isinstance(d, MapDelta)
    with pytest.raises(SequenceGap):
        rx.on_delta(d)


def test_grown_grid_round_trips(real_map: OccupancyGrid) -> None:
    res = real_map.resolution
    grown_data = np.full((real_map.height + 70, real_map.width + 45), -1, np.int8)
    grown_data[30 : 30 + real_map.height, 45:] = real_map.data
    grown_data[:10, :10] = 100
    grown = OccupancyGrid(
        grown_data, res, real_map.origin_x - 45 * res, real_map.origin_y - 30 * res
    )
    d = encode_delta(real_map, grown, source="r1", map_id=MAP_ID, base_seq=1, seq=2, stamp=0.0)
    assert d is not None and (d.shift_col, d.shift_row) == (45, 30)
    out = apply_delta(real_map, MapDelta.decode(d.encode()))
    assert out.equals(grown)
    assert d.n_tiles < 20  # only the corner changed: the shifted map costs nothing


def test_shrunk_grid_round_trips(real_map: OccupancyGrid) -> None:
    res = real_map.resolution
    crop = OccupancyGrid(
        real_map.data[20:-30, 10:-5].copy(),
        res,
        real_map.origin_x + 10 * res,
        real_map.origin_y + 20 * res,
    )
    d = encode_delta(real_map, crop, source="r1", map_id=MAP_ID, base_seq=1, seq=2, stamp=0.0)
    assert d is not None and d.n_tiles == 0
    assert apply_delta(real_map, d).equals(crop)


def test_unaligned_origin_needs_a_snapshot(real_map: OccupancyGrid) -> None:
    moved = OccupancyGrid(
        real_map.data, real_map.resolution, real_map.origin_x + 0.013, real_map.origin_y
    )
    assert (
        encode_delta(real_map, moved, source="r1", map_id=MAP_ID, base_seq=1, seq=2, stamp=0.0)
        is None
    )
    enc = MapStreamEncoder("r1", MAP_ID)
    enc.update(real_map, 0.0)
    assert isinstance(enc.update(moved, 1.0), MapSnapshot)


def _delta(real_map: OccupancyGrid) -> MapDelta:
    v = _reveal(real_map, 2)
    d = encode_delta(v[0], v[1], source="r1", map_id=MAP_ID, base_seq=1, seq=2, stamp=0.0)
    assert d is not None
    return d


def test_corrupt_delta_payload_is_rejected(real_map: OccupancyGrid) -> None:
    d = _delta(real_map)
    base = _reveal(real_map, 2)[0]
    for payload in (d.payload[:-5], d.payload[:10], b"garbage" * 10):
        bad = MapDelta(**{**d.__dict__, "payload": payload})
        with pytest.raises(DecodeError, match="payload"):
            apply_delta(base, bad)
    wrong_crc = MapDelta(**{**d.__dict__, "crc32": d.crc32 ^ 1})
    with pytest.raises(DecodeError, match="crc32"):
        apply_delta(base, wrong_crc)


def test_bad_tile_lists_are_rejected(real_map: OccupancyGrid) -> None:
    d = _delta(real_map)
    base = _reveal(real_map, 2)[0]
    dup = MapDelta(**{**d.__dict__, "tiles": d.tiles[:4] * 2, "payload": d.payload})
    with pytest.raises(DecodeError, match="tiles"):
        apply_delta(base, dup)
    far = MapDelta(**{**d.__dict__, "tiles": b"\xff\x00\x00\x00" + d.tiles[4:]})
    with pytest.raises(DecodeError, match="tile index"):
        apply_delta(base, far)


def test_snapshot_bomb_is_rejected() -> None:
    import zlib

    bomb = zlib.compress(b"\x00" * 10_000_000)
    msg = MapSnapshot("r1", MAP_ID, 1, 0.0, 10, 10, 0.05, 0.0, 0.0, 0.0, "zlib", 0, bomb)
    with pytest.raises(DecodeError, match="longer than 100 bytes"):
        decode_snapshot(msg)


def test_snapshot_with_bad_cell_values_is_rejected() -> None:
    raw = bytes([0, 1, 2, 200])  # 200 as int8 is -56
    msg = MapSnapshot("r1", MAP_ID, 1, 0.0, 2, 2, 0.05, 0.0, 0.0, 0.0, "none", 0, raw)
    with pytest.raises(DecodeError, match="cell values"):
        decode_snapshot(msg)


def test_snapshots_and_deltas_share_one_grid_header(real_map: OccupancyGrid) -> None:
    a, b = _reveal(real_map, 2)
    kw = {"source": "r1", "map_id": MAP_ID, "seq": 2, "stamp": 5.0, "compression": "zlib"}
    snap = encode_snapshot(b, **kw)
    delta = encode_delta(a, b, base_seq=1, **kw)
    assert delta is not None
    assert isinstance(snap.header, GridHeader) and snap.header == delta.header
    assert snap.header == GridHeader(**grid_header(b, **kw))
    assert (snap.header.width, snap.header.height) == (b.width, b.height)
    # on the wire too: the same header fields, decoded back to the same header
    header_keys = set(MapSnapshot.decode(snap.encode()).to_fields()) - {"payload"}
    assert header_keys <= set(delta.to_fields())
    assert MapSnapshot.decode(snap.encode()).header == MapDelta.decode(delta.encode()).header
    # and both place their cells where the header says
    grid = delta.header.grid(b.data)
    assert (grid.resolution, grid.origin_x, grid.origin_y) == (
        b.resolution,
        b.origin_x,
        b.origin_y,
    )
