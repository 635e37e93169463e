"""Pictures of the merge benchmark: merged pairs as overlays (each map in its own colour,
cells they disagree on in magenta), tiled with captions."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from benchmarks.merge_tally import Outcome
from merge_server.cli.overlay import overlay_image
from merge_server.convert import from_occupancy
from merge_server.merging.fuse import fuse
from merge_server.merging.pairwise import PairResult
from merge_server.merging.se2 import Rigid2

__all__ = ["Examples", "mosaic", "pair_overlay"]

TILE = 320


def pair_overlay(p: Any, t: Rigid2) -> np.ndarray:
    """BGR overlay of the cut pair ``p`` with B placed by ``t``."""
    grids = {"a": from_occupancy(p.a), "b": from_occupancy(p.b)}
    return overlay_image(fuse(grids, {"a": Rigid2(), "b": t}, "a"))


def _tile(img: np.ndarray, caption: str) -> np.ndarray:
    s = TILE / max(img.shape[:2])
    size = (max(1, int(img.shape[1] * s)), max(1, int(img.shape[0] * s)))
    t = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    out = np.full((TILE + 18, TILE, 3), 205, np.uint8)
    out[18 : 18 + t.shape[0], : t.shape[1]] = t
    cv2.putText(out, caption[:52], (2, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1)
    return out


def mosaic(tiles: list[np.ndarray], cols: int = 3) -> np.ndarray:
    blank = np.full_like(tiles[0], 205)
    tiles = tiles + [blank] * (-len(tiles) % cols)
    return np.vstack([np.hstack(tiles[i : i + cols]) for i in range(0, len(tiles), cols)])


@dataclass
class Examples:
    """A few pictures of each outcome, collected while the benchmark runs."""

    success: list[np.ndarray] = field(default_factory=list)
    declined: list[np.ndarray] = field(default_factory=list)  # at the true placement
    false_accepts: list[np.ndarray] = field(default_factory=list)
    seen: dict[str, int] = field(default_factory=dict)

    def offer(
        self,
        o: Outcome,
        res: PairResult,
        p: Any,
        label: str,
    ) -> None:
        k = self.seen.get(o.kind, 0)
        self.seen[o.kind] = k + 1
        if o.kind == "success" and len(self.success) < 6 and k % 9 == 4 and res.best:
            self.success.append(_tile(pair_overlay(p, res.best.transform), f"{label} ok"))
        elif o.kind == "false_accept" and len(self.false_accepts) < 12 and res.best:
            self.false_accepts.append(_tile(pair_overlay(p, res.best.transform), f"{label} FA"))
            self.false_accepts.append(_tile(pair_overlay(p, p.truth), f"{label} truth"))
        elif o.kind == "declined" and k % 5 == 0 and len(self.declined) < 8:
            self.declined.append(_tile(pair_overlay(p, p.truth), f"{label} declined: truth"))

    def write(self, out: Path) -> list[Path]:
        written = []
        for name, tiles, cols in (
            ("merge_examples.png", self.success, 3),
            ("merge_declined.png", self.declined, 2),
            ("merge_false_accepts.png", self.false_accepts, 2),
        ):
            if tiles:
                path = out / name
                cv2.imwrite(str(path), mosaic(tiles, cols))
                written.append(path)
        return written
