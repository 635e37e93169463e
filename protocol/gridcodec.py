"""Occupancy grid <-> compressed snapshots and tile deltas.

A publisher sends a snapshot once (or when asked) and then deltas: the fixed-size tiles that
changed since the previous update, XOR-ed with the previous cells so that unchanged cells
compress to nothing. Every update names its map id, its sequence number and the sequence it
applies on, and carries a CRC of the resulting cells, so a receiver that missed an update
(or whose robot restarted with a new map) detects it and asks for a snapshot instead of
applying a wrong delta. Grids may grow or shift by whole cells between updates.
"""

from __future__ import annotations

import dataclasses
import lzma
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.errors import DecodeError, SequenceGap
from protocol.grid import OccupancyGrid
from protocol.messages import MAX_CELLS, GridHeader, MapDelta, MapSnapshot

__all__ = [
    "MapReceiver",
    "MapStreamEncoder",
    "apply_delta",
    "decode_snapshot",
    "encode_delta",
    "encode_snapshot",
    "grid_header",
]

DEFAULT_TILE = 32


def _compress(raw: bytes, mode: str, level: int) -> bytes:
    if mode == "none":
        return raw
    if mode == "zlib":
        # Z_RLE: occupancy grids are long runs of a few values; RLE-only deflate is ~4x
        # faster than the default strategy at level 6 and smaller on every real map we have.
        c = zlib.compressobj(level, zlib.DEFLATED, 15, 9, zlib.Z_RLE)
        return c.compress(raw) + c.flush()
    if mode == "lzma":
        return lzma.compress(raw, preset=min(level, 9))
    raise ValueError(f"unknown compression {mode!r}")


def _decompress(data: bytes, mode: str, expected: int, where: str) -> bytes:
    """Decompress at most ``expected`` bytes; anything else is a DecodeError (no bombs)."""
    try:
        if mode == "none":
            out = data
        elif mode == "zlib":
            d = zlib.decompressobj()
            out = d.decompress(data, expected + 1)
            if len(out) == expected and not d.eof:
                out += d.decompress(d.unconsumed_tail, 1)
            if not d.eof:
                raise DecodeError(
                    f"{where}.payload: zlib stream truncated or longer than {expected} bytes"
                )
        else:
            ld = lzma.LZMADecompressor()
            out = ld.decompress(data, expected + 1)
            if not ld.eof:
                raise DecodeError(
                    f"{where}.payload: lzma stream truncated or longer than {expected} bytes"
                )
    except (zlib.error, lzma.LZMAError) as e:
        raise DecodeError(f"{where}.payload: corrupt {mode} data: {e}") from e
    if len(out) != expected:
        raise DecodeError(f"{where}.payload: decompressed to {len(out)} bytes, expected {expected}")
    return out


def _crc(data: NDArray[np.int8]) -> int:
    return zlib.crc32(np.ascontiguousarray(data).view(np.uint8).data) & 0xFFFFFFFF


def _cells(raw: bytes, height: int, width: int, where: str) -> NDArray[np.int8]:
    cells = np.frombuffer(raw, dtype=np.int8).reshape(height, width)
    if cells.size and (int(cells.min()) < -1 or int(cells.max()) > 100):
        raise DecodeError(f"{where}.payload: cell values outside -1..100")
    return cells.copy()


def grid_header(
    grid: OccupancyGrid, *, source: str, map_id: str, seq: int, stamp: float, compression: str
) -> dict[str, Any]:
    """The :class:`~protocol.messages.GridHeader` fields of a message carrying ``grid``."""
    return dataclasses.asdict(
        GridHeader(
            source=source,
            map_id=map_id,
            seq=seq,
            stamp=stamp,
            width=grid.width,
            height=grid.height,
            resolution=grid.resolution,
            origin_x=grid.origin_x,
            origin_y=grid.origin_y,
            origin_yaw=grid.origin_yaw,
            compression=compression,
            crc32=_crc(grid.data),
        )
    )


def encode_snapshot(
    grid: OccupancyGrid,
    *,
    source: str,
    map_id: str,
    seq: int,
    stamp: float,
    compression: str = "zlib",
    level: int = 6,
) -> MapSnapshot:
    raw = np.ascontiguousarray(grid.data).tobytes()
    return MapSnapshot(
        **grid_header(
            grid, source=source, map_id=map_id, seq=seq, stamp=stamp, compression=compression
        ),
        payload=_compress(raw, compression, level),
    )


def decode_snapshot(msg: MapSnapshot) -> OccupancyGrid:
    where = f"map_snapshot[{msg.source}#{msg.seq}]"
    raw = _decompress(msg.payload, msg.compression, msg.width * msg.height, where)
    cells = _cells(raw, msg.height, msg.width, where)
    if _crc(cells) != msg.crc32:
        raise DecodeError(f"{where}.crc32: cells do not match the checksum")
    return msg.grid(cells)


def _padded(a: NDArray[np.int8], tile: int) -> NDArray[np.uint8]:
    h, w = a.shape
    ph, pw = -h % tile, -w % tile
    out = np.pad(a.view(np.uint8), ((0, ph), (0, pw)), constant_values=0)
    return out


def encode_delta(
    base: OccupancyGrid,
    new: OccupancyGrid,
    *,
    source: str,
    map_id: str,
    base_seq: int,
    seq: int,
    stamp: float,
    tile_size: int = DEFAULT_TILE,
    compression: str = "zlib",
    level: int = 6,
) -> MapDelta | None:
    """The delta turning ``base`` into ``new``, or ``None`` when no delta can express it
    (different resolution or yaw, or origins not on a common lattice): send a snapshot."""
    shift = base.offset_in(new)
    if shift is None:
        return None
    placed = base.placed_into(new.width, new.height, *shift)
    diff = _padded(placed, tile_size) ^ _padded(new.data, tile_size)
    ty, tx = diff.shape[0] // tile_size, diff.shape[1] // tile_size
    blocks = diff.reshape(ty, tile_size, tx, tile_size).transpose(0, 2, 1, 3)
    rows, cols = np.nonzero(blocks.any(axis=(2, 3)))
    tiles = np.stack([cols, rows], axis=1).astype("<u2").tobytes()
    payload = np.ascontiguousarray(blocks[rows, cols]).tobytes()
    return MapDelta(
        **grid_header(
            new, source=source, map_id=map_id, seq=seq, stamp=stamp, compression=compression
        ),
        base_seq=base_seq,
        shift_col=shift[0],
        shift_row=shift[1],
        tile_size=tile_size,
        tiles=tiles,
        payload=_compress(payload, compression, level),
    )


def apply_delta(base: OccupancyGrid, msg: MapDelta) -> OccupancyGrid:
    """Apply ``msg`` to ``base`` (the grid of sequence ``msg.base_seq``).

    Raises DecodeError when the delta is inconsistent with itself or with ``base``.
    """
    where = f"map_delta[{msg.source}#{msg.seq}]"
    if msg.resolution != base.resolution or msg.origin_yaw != base.origin_yaw:
        raise DecodeError(f"{where}.resolution: delta geometry does not match the base grid")
    t = msg.tile_size
    ty, tx = -(-msg.height // t), -(-msg.width // t)
    if msg.n_tiles > ty * tx:
        raise DecodeError(f"{where}.tiles: {msg.n_tiles} tiles but the grid has {ty * tx}")
    idx = np.frombuffer(msg.tiles, dtype="<u2").reshape(-1, 2).astype(np.int64)
    cols, rows = idx[:, 0], idx[:, 1]
    if idx.size and (int(cols.max()) >= tx or int(rows.max()) >= ty):
        raise DecodeError(f"{where}.tiles: tile index outside the {tx}x{ty} tile grid")
    flat = rows * tx + cols
    if np.unique(flat).size != flat.size:
        raise DecodeError(f"{where}.tiles: a tile is listed twice")
    if msg.width * msg.height > MAX_CELLS:
        raise DecodeError(f"{where}.width: grid too large")
    raw = _decompress(msg.payload, msg.compression, msg.n_tiles * t * t, where)
    placed = base.placed_into(msg.width, msg.height, msg.shift_col, msg.shift_row)
    grid = _padded(placed, t)
    blocks = grid.reshape(ty, t, tx, t).transpose(0, 2, 1, 3)  # a view into grid
    blocks[rows, cols] ^= np.frombuffer(raw, dtype=np.uint8).reshape(-1, t, t)
    cells = grid[: msg.height, : msg.width].view(np.int8)
    cells = _cells(cells.tobytes(), msg.height, msg.width, where)
    if _crc(cells) != msg.crc32:
        raise DecodeError(f"{where}.crc32: result does not match the checksum")
    return msg.grid(cells)


@dataclass
class MapStreamEncoder:
    """Sender side: turns successive grids into a delta stream (snapshot when needed)."""

    source: str
    map_id: str
    compression: str = "zlib"
    level: int = 6
    tile_size: int = DEFAULT_TILE
    seq: int = 0
    last: OccupancyGrid | None = None

    def update(self, grid: OccupancyGrid, stamp: float) -> MapDelta | MapSnapshot | None:
        """Record ``grid`` as the new state; return the message to publish (None: unchanged)."""
        if self.last is not None and self.last.equals(grid):
            return None
        prev, prev_seq = self.last, self.seq
        self.seq += 1
        self.last = grid
        if prev is not None:
            delta = encode_delta(
                prev,
                grid,
                source=self.source,
                map_id=self.map_id,
                base_seq=prev_seq,
                seq=self.seq,
                stamp=stamp,
                tile_size=self.tile_size,
                compression=self.compression,
                level=self.level,
            )
            if delta is not None:
                return delta
        return self.snapshot(stamp)

    def snapshot(self, stamp: float) -> MapSnapshot:
        """The full current map (what the map queryable answers)."""
        grid = self.last if self.last is not None else OccupancyGrid.unknown(0, 0, 0.05)
        return encode_snapshot(
            grid,
            source=self.source,
            map_id=self.map_id,
            seq=self.seq,
            stamp=stamp,
            compression=self.compression,
            level=self.level,
        )


@dataclass
class MapReceiver:
    """Receiver side: keeps the latest grid of one source and detects gaps.

    ``on_delta`` raises :class:`SequenceGap` when the delta does not apply on what we have
    (missed update, restarted robot, nothing received yet): fetch a snapshot then.
    """

    grid: OccupancyGrid | None = None
    map_id: str | None = None
    seq: int = -1

    def on_snapshot(self, msg: MapSnapshot) -> bool:
        """Adopt a snapshot; returns False (and keeps the current grid) if it is older."""
        if msg.map_id == self.map_id and msg.seq < self.seq:
            return False
        self.grid = decode_snapshot(msg)
        self.map_id, self.seq = msg.map_id, msg.seq
        return True

    def on_delta(self, msg: MapDelta) -> bool:
        """Apply a delta; returns False for a duplicate/old one. Raises SequenceGap."""
        if self.grid is None or msg.map_id != self.map_id:
            raise SequenceGap(
                f"{msg.source}: delta for map {msg.map_id} seq {msg.seq} but "
                f"we hold map {self.map_id} seq {self.seq}"
            )
        if msg.seq <= self.seq:
            return False
        if msg.base_seq != self.seq:
            raise SequenceGap(
                f"{msg.source}: delta {msg.base_seq}->{msg.seq} but we hold seq {self.seq}"
            )
        self.grid = apply_delta(self.grid, msg)
        self.seq = msg.seq
        return True
