"""Grid codec numbers on every real map: snapshot size and speed, one-scan delta size.

    .venv/bin/python benchmarks/codec.py [--repeat 7] [--json out.json]

Per map: raw int8 size; encoded snapshot (msgpack message, zlib level 1 and 6, lzma) as a
percentage of raw; median encode and decode time; the size of a one-scan delta. The
baseline, measured in the same run, is what a ROS map topic sends per update: the whole raw
grid (nav_msgs/OccupancyGrid), and PNG of the whole map via OpenCV.

One-scan delta: a robot's map is simulated as what 360 beams (12 m) saw from a free pose;
the robot moves 0.25 m and one more scan is added ("reveal": new cells become known), and a
worst case where every cell the second scan touches also changes value ("churn", as a
probabilistic map's cells drift while the robot sees them again).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import zlib
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import median_time, real_maps
from fleetmap.devtools.progress import progress
from protocol.grid import OccupancyGrid
from protocol.gridcodec import (
    apply_delta,
    decode_snapshot,
    encode_delta,
    encode_snapshot,
)
from protocol.mapfile import read_map
from protocol.messages import MapDelta, MapSnapshot

MAP_ID = "0123456789abcdef"


def visible(
    grid: OccupancyGrid, col: float, row: float, beams: int = 360, max_cells: int = 240
) -> np.ndarray:
    """Boolean mask of cells seen by a scan from (col, row): rays stop at occupied cells."""
    h, w = grid.data.shape
    mask = np.zeros((h, w), dtype=bool)
    ang = np.linspace(0, 2 * math.pi, beams, endpoint=False)
    steps = np.arange(0, max_cells, 0.5)
    cc = (col + np.cos(ang)[:, None] * steps[None, :]).astype(np.int64)
    rr = (row + np.sin(ang)[:, None] * steps[None, :]).astype(np.int64)
    inside = (cc >= 0) & (cc < w) & (rr >= 0) & (rr < h)
    occ = np.zeros_like(inside)
    occ[inside] = grid.data[rr[inside], cc[inside]] >= 50
    blocked = np.cumsum(occ, axis=1) - occ  # cells after the first hit
    keep = inside & (blocked == 0)
    mask[rr[keep], cc[keep]] = True
    return mask


def scan_deltas(grid: OccupancyGrid, rng: np.random.Generator) -> tuple[int, int]:
    free_r, free_c = np.nonzero(grid.data == 0)
    if free_r.size == 0:
        return 0, 0
    for _ in range(50):
        i = rng.integers(free_r.size)
        r0, c0 = float(free_r[i]), float(free_c[i])
        a = rng.uniform(0, 2 * math.pi)
        step = 0.25 / grid.resolution
        r1, c1 = r0 + step * math.sin(a), c0 + step * math.cos(a)
        if (
            0 <= int(r1) < grid.height
            and 0 <= int(c1) < grid.width
            and grid.data[int(r1), int(c1)] == 0
        ):
            break
    seen0 = visible(grid, c0, r0)
    seen1 = visible(grid, c1, r1)
    base = OccupancyGrid(np.where(seen0, grid.data, -1).astype(np.int8), grid.resolution)
    reveal = OccupancyGrid(np.where(seen0 | seen1, grid.data, -1).astype(np.int8), grid.resolution)
    churn_data = reveal.data.copy()
    touched = seen1 & (churn_data >= 0)
    churn_data[touched] = np.clip(
        churn_data[touched].astype(np.int16) + np.where(churn_data[touched] > 50, -3, 3), 0, 100
    )
    churn = OccupancyGrid(churn_data.astype(np.int8), grid.resolution)
    sizes = []
    for new in (reveal, churn):
        d = encode_delta(base, new, source="r1", map_id=MAP_ID, base_seq=1, seq=2, stamp=0.0)
        assert d is not None and apply_delta(base, MapDelta.decode(d.encode())).equals(new)
        sizes.append(len(d.encode()))
    return sizes[0], sizes[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--json", type=Path, help="also write the rows as JSON here")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(1)
    rows = []
    for path in progress(real_maps(), label="codec"):
        g = read_map(path)
        raw = g.data.size
        row: dict[str, Any] = {
            "map": f"{path.parent.name}/{path.name}",
            "cells": f"{g.width}x{g.height}",
            "raw_bytes": raw,
        }
        for mode, level in (("zlib", 6), ("lzma", 6)):
            snap = encode_snapshot(
                g, source="r1", map_id=MAP_ID, seq=1, stamp=0.0, compression=mode, level=level
            )
            wire = snap.encode()
            tag = f"{mode}{level}"
            row[f"{tag}_pct"] = round(100 * len(wire) / raw, 2)

            def enc(mode: str = mode, level: int = level, g: OccupancyGrid = g) -> bytes:
                return encode_snapshot(
                    g, source="r1", map_id=MAP_ID, seq=1, stamp=0.0, compression=mode, level=level
                ).encode()

            def dec(wire: bytes = wire) -> OccupancyGrid:
                return decode_snapshot(MapSnapshot.decode(wire))

            row[f"{tag}_enc_ms"] = round(1000 * median_time(enc, args.repeat), 2)
            row[f"{tag}_dec_ms"] = round(1000 * median_time(dec, args.repeat), 2)
        png = cv2.imencode(".png", g.data.view(np.uint8))[1]
        row["png_pct"] = round(100 * png.size / raw, 2)
        plain = zlib.compress(g.data.tobytes(), 6)
        row["plain_zlib6_pct"] = round(100 * len(plain) / raw, 2)
        row["plain_zlib6_ms"] = round(
            1000
            * median_time(
                lambda g=g: zlib.decompress(zlib.compress(g.data.tobytes(), 6)), args.repeat
            ),
            2,
        )
        row["speedup_vs_plain"] = round(
            row["plain_zlib6_ms"] / (row["zlib6_enc_ms"] + row["zlib6_dec_ms"]), 2
        )
        reveal, churn = zip(*(scan_deltas(g, rng) for _ in range(5)), strict=True)
        row["scan_delta_bytes"] = int(statistics.median(reveal))
        row["scan_churn_bytes"] = int(statistics.median(churn))
        row["delta_vs_ros_full_map"] = round(row["scan_delta_bytes"] / raw, 4)
        rows.append(row)
    cols = [
        "map",
        "cells",
        "raw_bytes",
        "zlib6_pct",
        "lzma6_pct",
        "plain_zlib6_pct",
        "png_pct",
        "zlib6_enc_ms",
        "zlib6_dec_ms",
        "plain_zlib6_ms",
        "speedup_vs_plain",
        "scan_delta_bytes",
        "scan_churn_bytes",
        "delta_vs_ros_full_map",
    ]
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(str(r[c]) for c in cols))
    big = [r for r in rows if r["raw_bytes"] >= 800_000]
    med = statistics.median
    print(
        f"snapshot (zlib, the default): median {med(r['zlib6_pct'] for r in rows):.2f}% of raw, "
        f"max {max(r['zlib6_pct'] for r in rows):.2f}%; plain zlib-6 median "
        f"{med(r['plain_zlib6_pct'] for r in rows):.2f}%"
    )
    print(
        f"encode+decode on maps of >= 0.8 Mcells: median "
        f"{med(r['zlib6_enc_ms'] + r['zlib6_dec_ms'] for r in big):.1f} ms, "
        f"{med(r['speedup_vs_plain'] for r in rows):.2f}x faster than plain zlib-6"
    )
    print(
        f"one-scan delta: median {med(r['scan_delta_bytes'] for r in rows):.0f} B, max "
        f"{max(r['scan_delta_bytes'] for r in rows)} B; with value churn median "
        f"{med(r['scan_churn_bytes'] for r in rows):.0f} B; a ROS full-map update is the "
        f"raw grid: median {med(r['raw_bytes'] for r in rows):.0f} B"
    )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
