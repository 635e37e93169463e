"""Shared bits of the benchmark scripts: where the real data is, and robust timing."""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("FLEETMAP_SHARED_DATA", ROOT.parent / "shared" / "data"))


def real_maps() -> list[Path]:
    """Every map_server YAML under the shared data's maps/ folder (skips *_BROKEN)."""
    maps_dir = SHARED / "maps"
    if not maps_dir.is_dir():
        raise SystemExit(f"real maps not found at {maps_dir}; set FLEETMAP_SHARED_DATA")
    return sorted(p for p in maps_dir.glob("*/*.yaml") if "BROKEN" not in p.name)


def median_time(fn: Callable[[], object], repeat: int = 7) -> float:
    """Median wall time of ``fn`` in seconds over ``repeat`` runs (after one warm-up)."""
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)
