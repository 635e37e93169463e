"""Bookkeeping of the merge benchmark: outcomes per pair and the tables it prints.

Every cut pair ends as one of:

- ``success``: accepted, rotation error < 1 deg and translation error < 2 cells;
- ``false accept``: accepted but not a success (the number that must be 0);
- ``declined``: nothing accepted.

Every pair the benchmark cut is in every denominator. What a pair's overlap offers (true
shared walls, self-similarity) comes from the source map alone (synthetic/merge_truth.py)
and only splits the table into strata; the engine's own scores decide nothing here.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from merge_server.merging.pairwise import PairResult
from merge_server.merging.se2 import Rigid2
from protocol.grid import OccupancyGrid
from protocol.se2 import wrap

__all__ = ["OUTCOMES", "Outcome", "Tally", "classify", "errors"]

OUTCOMES = ("success", "false_accept", "declined")
ROT_TOL_DEG, CELL_TOL = 1.0, 2.0


def errors(
    est: np.ndarray, truth: Rigid2, a: OccupancyGrid, b: OccupancyGrid
) -> tuple[float, float]:
    """(rotation error deg, translation error in A cells at B's centre) of a 3x3 estimate."""
    c = np.array(
        [b.origin_x + b.width * b.resolution / 2, b.origin_y + b.height * b.resolution / 2, 1.0]
    )
    d = (est @ c)[:2] - (truth.matrix() @ c)[:2]
    rot = math.degrees(abs(wrap(math.atan2(est[1, 0], est[0, 0]) - truth.theta)))
    return rot, float(np.hypot(*d)) / a.resolution


@dataclass(frozen=True)
class Outcome:
    kind: str
    rot_err: float | None = None
    cell_err: float | None = None
    note: str = ""  # the engine's reason for its decision


def classify(res: PairResult, truth: Rigid2, a: OccupancyGrid, b: OccupancyGrid) -> Outcome:
    if res.best is None:
        return Outcome("declined", note=res.reason)
    rot, cells = errors(res.best.transform.matrix(), truth, a, b)
    ok = rot < ROT_TOL_DEG and cells < CELL_TOL
    return Outcome("success" if ok else "false_accept", rot, cells, res.reason)


@dataclass
class Tally:
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(OUTCOMES, 0))
    rot: list[float] = field(default_factory=list)
    cells: list[float] = field(default_factory=list)
    cpu_ms: list[float] = field(default_factory=list)
    wall_ms: list[float] = field(default_factory=list)
    false_accepts: list[tuple[float, float]] = field(default_factory=list)

    @property
    def n(self) -> int:
        return sum(self.counts.values())

    def add(self, o: Outcome, cpu_s: float, wall_s: float) -> None:
        self.counts[o.kind] += 1
        self.cpu_ms.append(1000 * cpu_s)
        self.wall_ms.append(1000 * wall_s)
        if o.kind == "success" and o.rot_err is not None and o.cell_err is not None:
            self.rot.append(o.rot_err)
            self.cells.append(o.cell_err)
        if o.kind == "false_accept" and o.rot_err is not None and o.cell_err is not None:
            self.false_accepts.append((round(o.rot_err, 2), round(o.cell_err, 1)))

    def row(self) -> dict[str, Any]:
        def med(v: list[float], nd: int = 3) -> float | None:
            return round(statistics.median(v), nd) if v else None

        c = self.counts
        return {
            "pairs": self.n,
            **c,
            "success_pct": round(100 * c["success"] / self.n, 1) if self.n else None,
            "false_accept_pct": round(100 * c["false_accept"] / self.n, 1) if self.n else None,
            "median_rot_err_deg": med(self.rot),
            "median_trans_err_cells": med(self.cells),
            "median_cpu_ms": med(self.cpu_ms, 1),
            "median_wall_ms": med(self.wall_ms, 1),
            "false_accept_errors_deg_cells": self.false_accepts,
        }
