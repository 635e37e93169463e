"""What the page receives over its WebSocket, as bytes.

Small messages are JSON text frames (``{"t": "poses", ...}``). Map updates are binary
frames: a little-endian ``uint32`` header length, the JSON header, then the zlib-compressed
cells of the changed rectangles, concatenated in header order, each rectangle row by row
from its bottom row (row 0 is the bottom of the map, as in :mod:`protocol.grid`). The page
inflates them with the browser's own ``DecompressionStream("deflate")``.

A rectangle is ``[col, row, width, height]`` in cells; ``known`` is the bounding box
``[col0, row0, col1, row1)`` of the known cells (what "fit" shows), or null. ``full``
means the rectangle list covers the whole grid and the page starts the map afresh (new
map, grown or shifted grid).
"""

from __future__ import annotations

import json
import struct
import zlib
from typing import Any

import numpy as np

from protocol.grid import OccupancyGrid
from protocol.messages import MapDelta

__all__ = ["Rect", "changed_rects", "decode_map_frame", "json_frame", "map_frame"]

Rect = tuple[int, int, int, int]
_HEAD = struct.Struct("<I")


def json_frame(obj: dict[str, Any]) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


def changed_rects(msg: MapDelta, base: OccupancyGrid | None) -> list[Rect] | None:
    """The cell rectangles a delta changed, or None when the page must redraw everything
    (no base, or the grid grew or shifted)."""
    if base is None or msg.shift_col or msg.shift_row:
        return None
    if (msg.width, msg.height) != (base.width, base.height):
        return None
    t = msg.tile_size
    idx = np.frombuffer(msg.tiles, dtype="<u2").reshape(-1, 2)
    rects = []
    for col, row in idx.tolist():
        c0, r0 = col * t, row * t
        rects.append((c0, r0, min(t, msg.width - c0), min(t, msg.height - r0)))
    return rects


def map_frame(
    source: str,
    grid: OccupancyGrid,
    *,
    map_id: str,
    seq: int,
    stamp: float,
    rects: list[Rect] | None,
    placed: bool = True,
) -> bytes:
    """A binary map frame with the cells of ``rects`` of ``grid`` (all of it when None)."""
    full = rects is None
    todo: list[Rect] = [(0, 0, grid.width, grid.height)] if rects is None else rects
    cells = grid.data.view(np.uint8)
    parts = [np.ascontiguousarray(cells[r : r + h, c : c + w]).tobytes() for c, r, w, h in todo]
    known = grid.data >= 0
    cols, rows = np.flatnonzero(known.any(axis=0)), np.flatnonzero(known.any(axis=1))
    bbox = [int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1] if cols.size else None
    header = json_frame(
        {
            "t": "map",
            "src": source,
            "map_id": map_id,
            "seq": seq,
            "stamp": stamp,
            "w": grid.width,
            "h": grid.height,
            "res": grid.resolution,
            "origin": [grid.origin_x, grid.origin_y, grid.origin_yaw],
            "full": full,
            "placed": placed,
            "rects": [list(r) for r in todo],
            "known": bbox,
        }
    ).encode()
    return _HEAD.pack(len(header)) + header + zlib.compress(b"".join(parts), 6)


def decode_map_frame(frame: bytes) -> tuple[dict[str, Any], list[np.ndarray]]:
    """The header and the rectangles' int8 cells of a map frame (what the page does, for
    tests and benchmarks). Raises ValueError on a malformed frame."""
    if len(frame) < _HEAD.size:
        raise ValueError("map frame shorter than its header length")
    (n,) = _HEAD.unpack_from(frame)
    try:
        header = json.loads(frame[_HEAD.size : _HEAD.size + n])
        raw = zlib.decompress(frame[_HEAD.size + n :])
    except (ValueError, zlib.error) as e:
        raise ValueError(f"map frame: {e}") from e
    out, at = [], 0
    for _c, _r, w, h in header["rects"]:
        out.append(np.frombuffer(raw, np.int8, w * h, at).reshape(h, w))
        at += w * h
    if at != len(raw):
        raise ValueError(f"map frame: {len(raw)} cell bytes, rectangles need {at}")
    return header, out
