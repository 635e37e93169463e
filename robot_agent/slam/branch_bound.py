"""Real-time correlative scan matching by branch and bound (Olson 2009; Hess et al. 2016).

The score of a pose is the mean occupancy probability under the scan's points (unknown
cells count 0, so a scan cannot score in unexplored space). For a window of (x, y, theta)
around an estimate, theta is stepped so that a far point moves by at most one cell,
and translations are whole cells (the 90th percentile of the points' ranges sets the angular
step: a few far points do not multiply the work). Max-maps precomputed once per grid bound every
translation in a 2^h x 2^h block at once: ``maps[h][r, c]`` is the maximum of the grid over
rows r..r+2^h-1 and columns c..c+2^h-1, so the score of the block's corner on ``maps[h]``
is an upper bound of every pose in the block. Depth-first search, best child first,
prunes every block whose bound is not above the best score found so far (at least
``min_score``). The result is exactly the best pose of the discretised window; it equals
:func:`brute_force` (which the tests check).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import Pose, wrap

__all__ = [
    "Candidate",
    "Exclusion",
    "MatchGrid",
    "Window",
    "brute_force",
    "runner_up",
    "search",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


@dataclass(frozen=True)
class Candidate:
    pose: Pose  # in the grid's frame
    score: float  # mean probability under the points, 0..1
    on_edge: bool = False  # at the window's border: the true peak may lie outside it


@dataclass(frozen=True)
class Window:
    xy: float  # +- metres around the centre
    theta: float  # +- radians


@dataclass(frozen=True)
class Exclusion:
    """Poses within ``xy`` metres (both axes) and ``theta`` radians of ``pose`` are not
    candidates (to find the best pose far from a known one: the second peak)."""

    pose: Pose
    xy: float
    theta: float


class MatchGrid:
    """A probability grid (rows, cols; row 0 at the bottom, cell (0, 0)'s corner at
    ``origin``) and its max-maps up to height ``depth``, quantized to uint8 and padded on
    every side by ``pad`` zero cells: enough that any window of up to ``margin`` cells
    (+-) indexes the maps without bounds checks (points far off the grid are clamped
    into the zero padding)."""

    def __init__(
        self,
        prob: NDArray[np.float32],
        resolution: float,
        origin: tuple[float, float],
        depth: int,
        margin: int = 32,
    ) -> None:
        if prob.ndim != 2 or prob.size == 0:
            raise ValueError(f"MatchGrid: need a non-empty 2-D grid, got shape {prob.shape}")
        if depth < 0 or margin < 0:
            raise ValueError(f"MatchGrid: depth and margin must be >= 0, got {depth}, {margin}")
        self.resolution = float(resolution)
        self.origin = (float(origin[0]), float(origin[1]))
        self.margin = margin
        self.shape = (int(prob.shape[0]), int(prob.shape[1]))
        # a block reaches 2^depth - 1 cells up and right of its corner; a clamped point
        # sits ``margin`` cells into the padding and moves by at most ``margin``
        self.pad = pad = 2 * margin + (1 << depth) + 1
        q = np.rint(np.clip(prob, 0.0, 1.0) * 255.0).astype(np.uint8)
        base = np.pad(q, pad)
        self.maps: list[NDArray[np.uint8]] = [base]
        for h in range(1, depth + 1):
            st = 1 << (h - 1)
            m = self.maps[-1]
            p = np.pad(m, ((0, st), (0, st)))
            self.maps.append(
                np.maximum(
                    np.maximum(p[:-st, :-st], p[st:, :-st]), np.maximum(p[:-st, st:], p[st:, st:])
                )
            )
        self.flat = [m.ravel() for m in self.maps]
        self.stride = int(base.shape[1])

    @classmethod
    def from_log_odds(
        cls,
        log_odds: NDArray[np.float32],
        resolution: float,
        origin: tuple[float, float],
        depth: int,
        pool: int = 1,
        margin: int = 32,
    ) -> MatchGrid:
        """Occupancy probabilities of a log-odds grid (unknown = 0), max-pooled over
        ``pool`` x ``pool`` cells (a coarser grid that still scores every wall)."""
        p = np.where(log_odds != 0.0, 1.0 / (1.0 + np.exp(-log_odds)), 0.0).astype(np.float32)
        if pool > 1:
            rows, cols = -(-p.shape[0] // pool) * pool, -(-p.shape[1] // pool) * pool
            padded = np.zeros((rows, cols), dtype=np.float32)
            padded[: p.shape[0], : p.shape[1]] = p
            pooled = padded[::pool, ::pool].copy()
            for i in range(pool):  # strided maxima: many times faster than a 4-d reduce
                for j in range(pool):
                    if i or j:
                        np.maximum(pooled, padded[i::pool, j::pool], out=pooled)
            p = pooled
        return cls(p, resolution * pool, origin, depth, margin)

    @property
    def depth(self) -> int:
        return len(self.maps) - 1

    def cells(self, u: I64, v: I64) -> I64:
        """Flat indices of grid cells (u, v) in the padded maps; cells farther than
        ``margin`` off the grid are clamped to ``margin`` off it (all zero there, for
        any shift of up to ``margin``)."""
        m = self.margin
        uc = np.clip(u, -m, self.shape[1] + m - 1) + self.pad
        vc = np.clip(v, -m, self.shape[0] + m - 1) + self.pad
        out: I64 = vc * self.stride + uc
        return out

    def score(self, h: int, idx: I64) -> F64:
        """Sum over the last axis of maps[h] at flat indices ``idx`` (0..255 per cell)."""
        out: F64 = self.flat[h][idx].sum(axis=-1, dtype=np.int64).astype(np.float64)
        return out


class _Problem:
    """The discretised window: per angle, the points' cells at zero translation."""

    def __init__(self, grid: MatchGrid, pts: F64, centre: Pose, window: Window) -> None:
        self.grid = grid
        res = grid.resolution
        reach = float(np.percentile(np.hypot(pts[0], pts[1]), 90)) if pts.shape[1] else res
        step = math.acos(max(-1.0, 1.0 - res * res / (2.0 * max(reach, res) ** 2)))
        n = math.ceil(window.theta / step)
        self.angles = centre[2] + step * np.arange(-n, n + 1)
        c, s = np.cos(self.angles)[:, None], np.sin(self.angles)[:, None]
        x = c * pts[0] - s * pts[1] + centre[0] - grid.origin[0]
        y = s * pts[0] + c * pts[1] + centre[1] - grid.origin[1]
        self.w = math.ceil(window.xy / res - 1e-9)
        if self.w > grid.margin:
            raise ValueError(f"window {window.xy} m is wider than the grid's margin")
        u = np.floor(x / res).astype(np.int64)  # (angles, points)
        v = np.floor(y / res).astype(np.int64)
        self.idx = grid.cells(u, v)
        self.stride = grid.stride
        self.n = max(pts.shape[1], 1) * 255.0
        self.centre = centre

    def scores(self, h: int, a: I64, dx: I64, dy: I64) -> F64:
        return self.grid.score(h, self.idx[a] + (dy * self.stride + dx)[:, None]) / self.n

    def excluded(self, ex: Exclusion | None, a: I64, dx: I64, dy: I64) -> NDArray[np.bool_]:
        """Which leaves (a, dx, dy) fall inside ``ex``."""
        if ex is None:
            return np.zeros(a.shape, dtype=bool)
        r, c = self.grid.resolution, self.centre
        near_x = np.abs(c[0] + dx * r - ex.pose[0]) < ex.xy
        near_y = np.abs(c[1] + dy * r - ex.pose[1]) < ex.xy
        turn = np.abs(np.angle(np.exp(1j * (self.angles[a] - ex.pose[2]))))
        out: NDArray[np.bool_] = near_x & near_y & (turn < ex.theta)
        return out

    def candidate(self, a: int, dx: int, dy: int, score: float) -> Candidate:
        r = self.grid.resolution
        c = self.centre
        edge = max(abs(dx), abs(dy)) >= self.w or a in (0, self.angles.size - 1)
        return Candidate(
            (c[0] + dx * r, c[1] + dy * r, wrap(float(self.angles[a]))), float(score), edge
        )


def search(
    grid: MatchGrid,
    pts: F64,
    centre: Pose,
    window: Window,
    min_score: float,
    exclude: Exclusion | None = None,
) -> Candidate | None:
    """The best pose of ``pts`` (2 x N, in the scan's frame) in ``window`` around
    ``centre`` (the grid's frame) if its score exceeds ``min_score``.

    A greedy dive (best child first) from the best few top-level blocks finds a good
    pose quickly; then the tree is searched level by level, all surviving blocks of a
    level at once, pruning every block whose bound is not above the best pose so far.
    Pruning only ever uses scores of real poses (or ``min_score``), so the result is the
    window's optimum (outside ``exclude``: an excluded leaf never becomes the best, while
    a block that is only partly excluded keeps its bound, which still holds)."""
    if pts.shape[1] == 0:
        return None
    p = _Problem(grid, pts, centre, window)
    top = grid.depth
    offs = np.arange(-p.w, p.w + 1, 1 << top, dtype=np.int64)
    a, dx, dy = (
        g.ravel() for g in np.meshgrid(np.arange(p.angles.size), offs, offs, indexing="ij")
    )
    sc = p.scores(top, a, dx, dy)
    best = (min_score, -1, 0, 0)
    for i in np.argsort(-sc, kind="stable")[:_DIVES]:
        if sc[i] <= best[0]:
            break
        leaf = _dive(p, top, int(a[i]), int(dx[i]), int(dy[i]))
        ex = p.excluded(exclude, *(np.array([v], dtype=np.int64) for v in leaf[1:]))
        if leaf[0] > best[0] and not ex[0]:
            best = leaf
    for h in range(top, 0, -1):
        keep = sc > best[0]
        a, dx, dy = a[keep], dx[keep], dy[keep]
        if a.size == 0:
            break
        a, dx, dy = _children(p, h, a, dx, dy)
        sc = _chunked_scores(p, h - 1, a, dx, dy)
    else:
        if sc.size:
            sc = np.where(p.excluded(exclude, a, dx, dy), -np.inf, sc)
            i = int(np.argmax(sc))
            if sc[i] > best[0]:
                best = (float(sc[i]), int(a[i]), int(dx[i]), int(dy[i]))
    if best[1] < 0:
        return None
    return p.candidate(best[1], best[2], best[3], best[0])


def runner_up(
    grid: MatchGrid,
    pts: F64,
    centre: Pose,
    window: Window,
    best: Candidate,
    distinct: Window,
    min_score: float = 0.0,
) -> Candidate | None:
    """The second peak: the best pose of ``window`` that is ``distinct`` from ``best`` (at
    least ``distinct.xy`` away in x or y, or turned by ``distinct.theta``), if it scores
    above ``min_score``. A second peak nearly as good as the best says the scan fits
    another place as well (a corridor's length, a twin room): the best is not a fix.
    Given ``min_score`` (the least score that makes it a rival), the search prunes
    everything below it, so an unambiguous place costs little."""
    ex = Exclusion(best.pose, distinct.xy, distinct.theta)
    return search(grid, pts, centre, window, min_score, exclude=ex)


_DIVES = 4  # greedy dives that seed the bound
_CHUNK = 1 << 20  # cells scored per numpy call (memory bound)


def _children(p: _Problem, h: int, a: I64, dx: I64, dy: I64) -> tuple[I64, I64, I64]:
    """The four half-size blocks of each block at height ``h`` (inside the window)."""
    half = 1 << (h - 1)
    ox = np.array([0, half, 0, half], dtype=np.int64)
    oy = np.array([0, 0, half, half], dtype=np.int64)
    ca = np.repeat(a, 4)
    cx = (dx[:, None] + ox).ravel()
    cy = (dy[:, None] + oy).ravel()
    keep = (cx <= p.w) & (cy <= p.w)
    return ca[keep], cx[keep], cy[keep]


def _chunked_scores(p: _Problem, h: int, a: I64, dx: I64, dy: I64) -> F64:
    step = max(1, _CHUNK // max(p.idx.shape[1], 1))
    if a.size <= step:
        return p.scores(h, a, dx, dy)
    return np.concatenate(
        [
            p.scores(h, a[k : k + step], dx[k : k + step], dy[k : k + step])
            for k in range(0, a.size, step)
        ]
    )


def _dive(p: _Problem, h: int, a: int, dx: int, dy: int) -> tuple[float, int, int, int]:
    """Follow the best child down to a pose: (its score, angle, dx, dy)."""
    aa = np.array([a], dtype=np.int64)
    x, y = np.array([dx], dtype=np.int64), np.array([dy], dtype=np.int64)
    sc = p.scores(h, aa, x, y)
    i = 0
    while h > 0:
        aa, x, y = _children(p, h, aa, x, y)
        sc = p.scores(h - 1, aa, x, y)
        i = int(np.argmax(sc))
        aa, x, y = aa[i : i + 1], x[i : i + 1], y[i : i + 1]
        h -= 1
    return float(sc[i]), int(aa[0]), int(x[0]), int(y[0])


def brute_force(
    grid: MatchGrid,
    pts: F64,
    centre: Pose,
    window: Window,
    min_score: float,
    exclude: Exclusion | None = None,
) -> Candidate | None:
    """Every pose of the discretised window (outside ``exclude``) scored on the grid
    itself (the reference)."""
    if pts.shape[1] == 0:
        return None
    p = _Problem(grid, pts, centre, window)
    offs = np.arange(-p.w, p.w + 1, dtype=np.int64)
    best: Candidate | None = None
    for a in range(p.angles.size):
        dx, dy = (g.ravel() for g in np.meshgrid(offs, offs, indexing="ij"))
        aa = np.full(dx.size, a, dtype=np.int64)
        sc = np.where(p.excluded(exclude, aa, dx, dy), -np.inf, p.scores(0, aa, dx, dy))
        i = int(np.argmax(sc))
        if sc[i] > min_score and (best is None or sc[i] > best.score):
            best = p.candidate(a, int(dx[i]), int(dy[i]), float(sc[i]))
    return best
