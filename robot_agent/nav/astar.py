"""A* on a padded occupancy lattice stored as bytes (1 = open), 8-connected, octile metric.

The lattice is row-major with a one-cell ring of closed cells around it, so neighbours never
need bounds checks; cells are flat indices. Plain Python with ``heapq``: the loop touches a
few list and bytes items per neighbour, which is faster than numpy element access.
"""

from __future__ import annotations

import heapq
import math

__all__ = ["astar"]

_SQRT2 = math.sqrt(2.0)


def astar(
    open_flat: bytes, stride: int, start: int, goal: int, *, corner_cutting: bool = False
) -> list[int] | None:
    """Flat indices of a shortest path from ``start`` to ``goal`` (both included), or None.

    Without ``corner_cutting`` a diagonal step needs both cells beside it open."""
    gr, gc = divmod(goal, stride)
    steps = (
        (1, 0, 1.0),
        (-1, 0, 1.0),
        (stride, 0, 1.0),
        (-stride, 0, 1.0),
        (stride + 1, 1, _SQRT2),
        (stride - 1, -1, _SQRT2),
        (-stride + 1, 1, _SQRT2),
        (-stride - 1, -1, _SQRT2),
    )
    n = len(open_flat)
    cost = [math.inf] * n
    parent = [-1] * n
    cost[start] = 0.0
    parent[start] = start
    closed = bytearray(n)
    heap = [(0.0, start)]
    k = _SQRT2 - 2.0
    tie = 1.0 + 1e-3  # prefer deeper nodes among equal f: fewer expansions
    push, pop = heapq.heappush, heapq.heappop
    ok = open_flat
    while heap:
        _, cur = pop(heap)
        if cur == goal:
            break
        if closed[cur]:
            continue
        closed[cur] = 1
        base = cost[cur]
        for off, dcol, w in steps:
            nxt = cur + off
            if not ok[nxt] or closed[nxt]:
                continue
            if dcol and not corner_cutting and not (ok[cur + dcol] and ok[cur + off - dcol]):
                continue
            ng = base + w
            if ng < cost[nxt]:
                cost[nxt] = ng
                parent[nxt] = cur
                r, c = divmod(nxt, stride)
                dr, dc = abs(r - gr), abs(c - gc)
                push(heap, (ng + tie * (dr + dc + k * min(dr, dc)), nxt))
    if parent[goal] < 0:
        return None
    out = [goal]
    while out[-1] != start:
        out.append(parent[out[-1]])
    out.reverse()
    return out
