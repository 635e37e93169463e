"""The multi-robot graph: verified pairwise transforms as edges, cycle consistency, and
placement of every robot in the reference robot's frame over a maximum spanning tree."""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass

from merge_server.merging.se2 import Rigid2

__all__ = ["Edge", "inconsistent_edges", "place"]


@dataclass(frozen=True)
class Edge:
    """``transform`` maps ``b``'s map frame into ``a``'s (metres)."""

    a: str
    b: str
    transform: Rigid2
    score: float
    weight: float
    method: str

    def key(self) -> tuple[str, str]:
        return (self.a, self.b) if self.a < self.b else (self.b, self.a)

    def towards(self, src: str) -> Rigid2:
        """The transform taking the other end's frame into ``src``'s frame."""
        return self.transform if src == self.a else self.transform.inverse()


def _between(edges: dict[tuple[str, str], Edge], x: str, y: str) -> Rigid2 | None:
    """Transform y -> x along the direct edge, if any."""
    e = edges.get((x, y) if x < y else (y, x))
    return None if e is None else e.towards(x)


def inconsistent_edges(
    edges: list[Edge], max_rotation: float, max_translation: float
) -> list[Edge]:
    """Edges to drop so that every triangle of edges closes (T_xy T_yz T_zx ~ identity):
    for each triangle that does not, its lowest-weight edge (repeated until all close)."""
    live = {e.key(): e for e in edges}
    dropped: list[Edge] = []
    changed = True
    while changed:
        changed = False
        nodes = sorted({n for e in live.values() for n in (e.a, e.b)})
        for x, y, z in itertools.combinations(nodes, 3):
            txy, tyz, tzx = _between(live, x, y), _between(live, y, z), _between(live, z, x)
            if txy is None or tyz is None or tzx is None:
                continue
            loop = txy @ tyz @ tzx
            if abs(loop.theta) > max_rotation or math.hypot(loop.x, loop.y) > max_translation:
                tri = [live[k] for k in ((x, y), (y, z), (x, z))]
                weakest = min(tri, key=lambda e: e.weight)
                dropped.append(live.pop(weakest.key()))
                changed = True
                break
    return dropped


def place(
    nodes: list[str], edges: list[Edge], reference: str
) -> dict[str, tuple[Rigid2, Edge | None]]:
    """Pose of each node reachable from ``reference`` (node frame -> reference frame) with
    the tree edge it was placed by, composed over a maximum spanning tree (Kruskal)."""
    parent = {n: n for n in nodes}

    def root(n: str) -> str:
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    tree: dict[str, list[Edge]] = {n: [] for n in nodes}
    for e in sorted(edges, key=lambda e: (-e.weight, e.key())):
        if e.a not in parent or e.b not in parent:
            continue
        ra, rb = root(e.a), root(e.b)
        if ra != rb:
            parent[ra] = rb
            tree[e.a].append(e)
            tree[e.b].append(e)
    out: dict[str, tuple[Rigid2, Edge | None]] = {}
    if reference not in tree:
        return out
    out[reference] = (Rigid2(), None)
    todo = deque([reference])
    while todo:
        n = todo.popleft()
        pose = out[n][0]
        for e in tree[n]:
            other = e.b if n == e.a else e.a
            if other not in out:
                out[other] = (pose @ e.towards(n), e)
                todo.append(other)
    return out
