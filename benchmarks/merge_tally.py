"""Bookkeeping of the merge benchmark: outcomes per pair, why declined pairs were declined,
and the tables the benchmark prints.

Every cut pair ends as one of:

- ``success``: accepted, rotation error < 1 deg and translation error < 2 cells;
- ``false accept``: accepted but not a success (the number that must be 0);
- ``declined``, split by what the data allow (judged at the *true* placement, so it does not
  depend on what our search found):
  - ``insufficient``: at the true placement the maps share too little structure for any
    method held to our evidence floor (e.g. fewer than 60 agreeing wall cells, walls that do
    not pin the placement down, all of them within a cell or two of each other);
  - ``ambiguous``: the true placement has the evidence, but a distinct placement (found by
    the search and shown in the report) explains the maps nearly as well;
  - ``missed``: neither: a correct method should have found and accepted it.

The pairs a correct method can disambiguate are the successes, false accepts and misses.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from merge_server.merging.config import MergeConfig
from merge_server.merging.pairwise import PairResult, rivalry, to_pixels
from merge_server.merging.prepared import PreparedMap
from merge_server.merging.refine import refine
from merge_server.merging.se2 import Rigid2
from merge_server.merging.verify import Verification, verify
from protocol.grid import OccupancyGrid
from protocol.se2 import wrap

__all__ = ["OUTCOMES", "Outcome", "Tally", "classify", "errors", "truth_check"]

OUTCOMES = ("success", "false_accept", "insufficient", "ambiguous", "missed")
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


def truth_check(
    pa: PreparedMap, pb: PreparedMap, truth: Rigid2, cfg: MergeConfig
) -> tuple[np.ndarray, Verification]:
    """The true placement, refined (the maps' own walls decide the last fraction of a cell),
    and its verification."""
    h = refine(pa, pb, to_pixels(pa, pb, truth), cfg, from_factor=2)
    return h, verify(pa, pb, h, cfg)


@dataclass(frozen=True)
class Outcome:
    kind: str
    rot_err: float | None = None
    cell_err: float | None = None
    note: str = ""  # why it was declined, or the rival that makes it ambiguous


def classify(
    res: PairResult,
    truth: Rigid2,
    a: OccupancyGrid,
    b: OccupancyGrid,
    pa: PreparedMap,
    pb: PreparedMap,
    cfg: MergeConfig,
) -> Outcome:
    if res.best is not None:
        rot, cells = errors(res.best.transform.matrix(), truth, a, b)
        ok = rot < ROT_TOL_DEG and cells < CELL_TOL
        return Outcome("success" if ok else "false_accept", rot, cells, res.reason)
    ht, vt = truth_check(pa, pb, truth, cfg)
    if not vt.passes(cfg):
        return Outcome("insufficient", note="at the true placement: " + "; ".join(vt.reasons(cfg)))
    for c in res.candidates:
        why = rivalry(vt, ht, c, pb, cfg)
        if why:
            rot, cells = errors(c.transform.matrix(), truth, a, b)
            return Outcome("ambiguous", note=f"{rot:.0f} deg / {cells:.0f} cells away, {why}")
    return Outcome("missed", note=res.reason)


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
        solvable = c["success"] + c["false_accept"] + c["missed"]
        return {
            "pairs": self.n,
            **c,
            "declined": c["insufficient"] + c["ambiguous"] + c["missed"],
            "success_pct": round(100 * c["success"] / self.n, 1) if self.n else None,
            "disambiguable": solvable,
            "success_pct_disambiguable": round(100 * c["success"] / solvable, 1)
            if solvable
            else None,
            "median_rot_err_deg": med(self.rot),
            "median_trans_err_cells": med(self.cells),
            "median_cpu_ms": med(self.cpu_ms, 1),
            "median_wall_ms": med(self.wall_ms, 1),
            "false_accept_errors_deg_cells": self.false_accepts,
        }
