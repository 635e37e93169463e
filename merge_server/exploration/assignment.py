"""Which robot explores which frontier (Burgard et al. 2005, coordinated multi-robot
exploration): greedily, the (robot, frontier) pair of highest ``utility - cost_weight *
cost`` is assigned, then every other frontier loses the utility the goal just given will
already gain (what the first robot will see there is no longer new), the chosen frontier
loses all of it, and so on until every robot has a goal or no frontier is left. Two robots
therefore never hold the same goal.

What a goal already gains: when the frontiers carry their ``view`` (where the unknown cells
a lidar would see from there lie, ray-cast on the global map), a frontier's utility is its
gain times the share of its view that no goal given so far sees (Burgard's "probability
that the target is visible from the goal", taken from the map instead of a distance); a
lidar that sees 12 m sees the same room from frontiers far more than a few metres apart.
Without views, the distance
rule: ``U *= d / discount_radius`` within ``discount_radius``.

Goals given earlier can be *kept* (``committed``: robot -> frontier index): those pairs are
taken first, with their discounts, and only the other robots are assigned. Re-assigning
every robot every round made goals hop between frontiers as the map grew (a new goal each
round for each robot in the benchmark), and each hop cost the robot a stop and a re-plan.

The cost is the path length over the global map's known free space (a breadth-first
distance on a grid coarsened to ``cell`` metres whose cells are passable when one of their
cells is free and none occupied, 8-connected; a goal takes the best of its coarse cell's
neighbours); a frontier a robot cannot
reach costs infinity and is never given to it.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from merge_server.exploration.frontiers import Frontier

__all__ = ["Assignment", "assign", "path_costs"]


@dataclass(frozen=True)
class Assignment:
    robot_id: str
    goal: tuple[float, float]  # fleet frame
    utility: float
    cost: float  # m


def _blocks(a: NDArray[np.bool_], f: int) -> NDArray[np.bool_]:
    """Whether each f x f block of ``a`` holds a True cell."""
    h, w = a.shape
    ch, cw = -(-h // f), -(-w // f)
    pad = np.zeros((ch * f, cw * f), dtype=bool)
    pad[:h, :w] = a
    return np.asarray(pad.reshape(ch, f, cw, f).any(axis=(1, 3)), dtype=bool)


def _coarse_free(
    free: NDArray[np.bool_], blocked: NDArray[np.bool_] | None, f: int
) -> NDArray[np.bool_]:
    """A coarse cell is passable when some cell in it is free and none is ``blocked`` (a
    lidar's free rays leave gaps far from the robot; a wall cell is never crossed)."""
    out = _blocks(free, f)
    if blocked is not None:
        out &= ~_blocks(blocked, f)
    return out


def path_costs(
    free: NDArray[np.bool_],
    resolution: float,
    origin: tuple[float, float],
    start: tuple[float, float],
    goals: Sequence[tuple[float, float]],
    *,
    blocked: NDArray[np.bool_] | None = None,
    cell: float = 0.2,
    own: NDArray[np.bool_] | None = None,
    foreign_cost: float = 0.0,
) -> list[float]:
    """Path length (m) from ``start`` to each goal through free cells, never through a
    ``blocked`` (occupied) one (inf: unreachable). With ``own`` (the cells of the robot's
    territory, see :mod:`~merge_server.exploration.territory`), a metre into a coarse cell
    with none of them costs ``1 + foreign_cost``."""
    f = max(1, round(cell / resolution))
    grid = _coarse_free(free, blocked, f)
    extra = np.zeros(grid.shape)
    if own is not None and foreign_cost > 0.0:
        if own.shape != free.shape:
            raise ValueError(f"own is {own.shape}, the map {free.shape}")
        extra[~_blocks(own, f)] = foreign_cost
    h, w = grid.shape
    size = f * resolution

    def cell_of(p: tuple[float, float]) -> tuple[int, int]:
        return int((p[1] - origin[1]) // size), int((p[0] - origin[0]) // size)

    dist = np.full((h, w), np.inf)
    r0, c0 = cell_of(start)
    if not (0 <= r0 < h and 0 <= c0 < w):
        return [math.inf] * len(goals)
    grid[r0, c0] = True
    dist[r0, c0] = 0.0
    queue = deque([(r0, c0)])
    steps = [(1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0)]
    steps += [(dr, dc, math.sqrt(2.0)) for dr in (1, -1) for dc in (1, -1)]
    # breadth-first with diagonal steps, a cell queued again whenever its distance falls
    # (label-correcting, so also right with the foreign cells' extra cost; Dijkstra's
    # heap is not worth it here)
    while queue:
        r, c = queue.popleft()
        base = dist[r, c]
        for dr, dc, wgt in steps:
            rr, cc = r + dr, c + dc
            if 0 <= rr < h and 0 <= cc < w and grid[rr, cc]:
                d = base + wgt * (1.0 + extra[rr, cc])
                if dist[rr, cc] > d:
                    dist[rr, cc] = d
                    queue.append((rr, cc))
    out = []
    for g in goals:
        r, c = cell_of(g)
        near = dist[max(0, r - 1) : r + 2, max(0, c - 1) : c + 2]
        out.append(float(near.min()) * size if near.size else math.inf)
    return out


def assign(
    frontiers: Sequence[Frontier],
    costs: Mapping[str, Sequence[float]],
    *,
    cost_weight: float = 1.0,
    discount_radius: float = 3.0,
    committed: Mapping[str, int] | None = None,
) -> list[Assignment]:
    """Goals for the robots of ``costs`` (robot id -> path cost to each frontier); the
    robots of ``committed`` keep their frontier (each index at most once)."""
    utility = np.array([f.gain for f in frontiers], dtype=np.float64)
    views = [f.view for f in frontiers]
    by_view = bool(views) and all(v is not None for v in views)
    claimed: NDArray[np.int64] = np.zeros(0, dtype=np.int64)
    xy = np.array([(f.x, f.y) for f in frontiers], dtype=np.float64).reshape(-1, 2)
    cost = {rid: np.asarray(c, dtype=np.float64) for rid, c in costs.items()}
    for rid, c in cost.items():
        if c.shape != utility.shape:
            raise ValueError(f"robot {rid}: {c.size} costs for {utility.size} frontiers")
    free_robots = sorted(cost)
    out: list[Assignment] = []
    taken = np.zeros(utility.shape, dtype=bool)

    def give(rid: str, i: int) -> None:
        out.append(
            Assignment(
                rid, (float(xy[i, 0]), float(xy[i, 1])), float(utility[i]), float(cost[rid][i])
            )
        )
        free_robots.remove(rid)
        taken[i] = True
        if by_view:
            nonlocal claimed
            claimed = np.union1d(claimed, views[i])  # type: ignore[arg-type]
            for j, v in enumerate(views):
                if not taken[j] and v is not None and v.size:
                    new = np.count_nonzero(~np.isin(v, claimed, assume_unique=True))
                    utility[j] = frontiers[j].gain * new / v.size
            return
        d = np.hypot(xy[:, 0] - xy[i, 0], xy[:, 1] - xy[i, 1])
        utility[:] = utility * np.clip(d / discount_radius, 0.0, 1.0)

    for rid, i in sorted((committed or {}).items()):
        if rid not in cost:
            raise ValueError(f"robot {rid}: committed but has no costs")
        if not 0 <= i < utility.size:
            raise ValueError(f"robot {rid}: committed to frontier {i} of {utility.size}")
        if not taken[i] and np.isfinite(cost[rid][i]):
            give(rid, i)
    while free_robots and not taken.all():
        best: tuple[float, str, int] | None = None
        for rid in free_robots:
            score = utility - cost_weight * cost[rid]
            score[taken | ~np.isfinite(cost[rid])] = -np.inf
            i = int(np.argmax(score))
            if np.isfinite(score[i]) and (best is None or score[i] > best[0]):
                best = (float(score[i]), rid, i)
        if best is None:
            break
        give(best[1], best[2])
    return out
