"""The incremental multi-robot merger the merge server keeps for its whole life.

    engine = MergeEngine(reference="robot1")
    engine.update("robot2", grid)            # whenever a robot's map changed enough
    engine.update("robot2", grid, reestimate=False)  # grew a little: fuse, keep its placement
    placements = engine.solve()              # {robot_id: Placement}
    merged = engine.fuse()                   # FusedMap in robot1's map frame
    saved = engine.state(); MergeEngine(...).load_state(saved)   # across restarts

Temporal stability: each pair's accepted transform is kept and re-verified on the current
maps at every solve; a new estimate replaces it only when its evidence is higher by
``replace_margin`` (a refinement that lands on the same placement does not move it), and it
is dropped only when the current maps refute it (their walls no longer meet). The reference
robot never changes, so the merged map never flips to another robot's frame or jumps between
updates.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from typing import Any

from merge_server.merging.config import MergeConfig
from merge_server.merging.fuse import FusedMap, fuse
from merge_server.merging.graph import Edge, inconsistent_edges, place
from merge_server.merging.gridmap import GridMap
from merge_server.merging.pairwise import (
    PairEstimate,
    PairResult,
    estimate_pair,
    to_pixels,
)
from merge_server.merging.prepared import PreparedMap, prepare
from merge_server.merging.se2 import Rigid2
from merge_server.merging.verify import Verification, verify

__all__ = ["MergeEngine", "Placement"]

STATE_VERSION = 1


@dataclass(frozen=True)
class Placement:
    """Where a robot's map sits: ``transform`` maps its map frame (metres) into the reference
    robot's map frame. ``method``: reference, orb, hough, init_pose (or kept: restored)."""

    robot_id: str
    placed: bool
    transform: Rigid2 | None = None
    score: float = 0.0
    method: str = ""
    via: str | None = None  # the robot it was placed against
    reason: str = ""  # why it is not placed


class MergeEngine:
    def __init__(self, config: MergeConfig | None = None, reference: str | None = None) -> None:
        self.config = config or MergeConfig()
        self._reference = reference
        self._grids: dict[str, GridMap] = {}
        self._prepared: dict[str, PreparedMap] = {}
        self._resolution: float | None = None
        self._dirty: set[str] = set()
        self._edges: dict[tuple[str, str], Edge] = {}
        self._declined: dict[tuple[str, str], str] = {}
        self._init: dict[str, Rigid2] = {}
        self._placements: dict[str, Placement] = {}

    # -- inputs ------------------------------------------------------------------------
    @property
    def reference(self) -> str | None:
        """The robot whose map frame is the global frame (the first one updated, unless
        configured); it never changes."""
        return self._reference

    @property
    def robots(self) -> list[str]:
        return list(self._grids)

    def update(self, robot_id: str, grid: GridMap, *, reestimate: bool = True) -> None:
        """A robot's latest map (replaces the previous one; work happens in :meth:`solve`).

        With ``reestimate=False`` the map is only fused at the robot's current placement
        (a map that grew by a few scans does not move; the next re-estimation, on the
        newest map, still can), or stays unplaced until then: :meth:`solve` costs no pair
        work for it. A new robot is always estimated."""
        if self._reference is None:
            self._reference = robot_id
        new = robot_id not in self._grids
        self._grids[robot_id] = grid
        self._prepared.pop(robot_id, None)
        if reestimate or new:
            self._dirty.add(robot_id)

    def set_initial_pose(self, robot_id: str, pose: Rigid2) -> None:
        """Known pose of ``robot_id``'s map frame in the reference map frame (metres, rad)."""
        self._init[robot_id] = pose
        self._dirty.add(robot_id)

    # -- work --------------------------------------------------------------------------
    def _prep(self, rid: str) -> PreparedMap:
        ref = self._reference
        res = self._grids[ref].resolution if ref in self._grids else None
        if res is not None and res != self._resolution:
            self._resolution = res
            self._prepared.clear()
        if self._resolution is None:
            self._resolution = self._grids[rid].resolution
        p = self._prepared.get(rid)
        if p is None:
            p = prepare(self._grids[rid], self._resolution, self.config)
            self._prepared[rid] = p
        return p

    def _guess(self, a: str, b: str) -> Rigid2 | None:
        """Transform b -> a implied by known initial poses (the reference's is identity)."""
        pa = Rigid2() if a == self._reference else self._init.get(a)
        pb = Rigid2() if b == self._reference else self._init.get(b)
        if pa is None or pb is None or (a not in self._init and b not in self._init):
            return None
        return pa.inverse() @ pb

    def _edge(self, a: str, b: str, est: PairEstimate, method: str) -> Edge:
        v = est.verification
        weight = max(0.0, v.evidence(self.config))
        return Edge(a, b, est.transform, v.score, weight, method)

    def _solve_pair(self, a: str, b: str, fallback: bool) -> None:
        key = (a, b)
        pa, pb = self._prep(a), self._prep(b)
        kept = self._edges.get(key)
        init = self._guess(a, b)
        guesses = tuple(to_pixels(pa, pb, t) for t in (kept and kept.transform, init) if t)
        res: PairResult = estimate_pair(pa, pb, self.config, guesses=guesses, fallback=fallback)
        cfg = self.config
        if kept is not None:
            now: Verification = verify(pa, pb, to_pixels(pa, pb, kept.transform), cfg)
            best = res.best
            better = (1.0 + cfg.replace_margin) * max(0.0, now.evidence(cfg))
            if best is not None and best.verification.evidence(cfg) > better:
                self._edges[key] = self._edge(a, b, best, self._method(best, kept, init))
            elif not _refuted(now, cfg):
                est = PairEstimate(kept.transform, to_pixels(pa, pb, kept.transform), now, "")
                self._edges[key] = self._edge(a, b, est, kept.method)
            else:
                del self._edges[key]
                self._declined[key] = "the kept transform no longer verifies"
            return
        if res.best is not None:
            self._edges[key] = self._edge(a, b, res.best, self._method(res.best, None, init))
            self._declined.pop(key, None)
        elif init is not None:  # a known initial pose places it even without overlap
            est = PairEstimate(init, to_pixels(pa, pb, init), verify(pa, pb, guesses[-1], cfg), "")
            self._edges[key] = replace(self._edge(a, b, est, "init_pose"), weight=1e-6)
        else:
            self._declined[key] = res.reason

    @staticmethod
    def _method(best: PairEstimate, kept: Edge | None, init: Rigid2 | None) -> str:
        if best.method != "guess":
            return best.method
        if kept is not None and best.transform.distance_to(kept.transform)[1] < 0.05:
            return kept.method
        return "init_pose" if init is not None else "kept"

    def solve(self) -> dict[str, Placement]:
        """Re-estimate the pairs whose maps changed, then place every robot."""
        ids = list(self._grids)
        order = {r: i for i, r in enumerate(ids)}
        pairs = [
            (a, b) if order[a] < order[b] else (b, a)
            for a, b in itertools.combinations(ids, 2)
            if a in self._dirty or b in self._dirty
        ]
        for a, b in pairs:
            self._solve_pair(a, b, fallback=False)
        # the fallback method only where ORB left robots apart
        for a, b in pairs:
            if (a, b) not in self._edges and not self._connected(a, b):
                self._solve_pair(a, b, fallback=True)
        self._dirty.clear()
        for e in inconsistent_edges(
            list(self._edges.values()), self.config.cycle_rotation, self.config.cycle_translation
        ):
            del self._edges[(e.a, e.b)]
            self._declined[(e.a, e.b)] = "inconsistent with a cycle of other robots' transforms"
        self._placements = self._place(ids)
        return dict(self._placements)

    def _connected(self, a: str, b: str) -> bool:
        return b in place(list(self._grids), list(self._edges.values()), a)

    def _place(self, ids: list[str]) -> dict[str, Placement]:
        ref = self._reference
        out: dict[str, Placement] = {}
        if ref not in self._grids:
            for r in ids:
                out[r] = Placement(r, False, reason=f"the reference robot {ref!r} has no map yet")
            return out
        placed = place(ids, list(self._edges.values()), ref)
        for r in ids:
            if r not in placed:
                why = [self._declined[k] for k in self._declined if r in k]
                out[r] = Placement(r, False, reason=why[0] if why else "no verified overlap yet")
                continue
            pose, edge = placed[r]
            if edge is None:
                out[r] = Placement(r, True, pose, 1.0, "reference")
            else:
                via = edge.a if edge.b == r else edge.b
                out[r] = Placement(r, True, pose, edge.score, edge.method, via)
        return out

    @property
    def placements(self) -> dict[str, Placement]:
        return dict(self._placements)

    def fuse(self) -> FusedMap | None:
        """The global grid of every placed robot (None before the reference has a map)."""
        poses = {r: p.transform for r, p in self._placements.items() if p.transform is not None}
        if self._reference not in poses:
            return None
        c = self.config
        return fuse(
            self._grids, poses, self._reference, occupied_min=c.occupied_min, free_max=c.free_max
        )

    # -- persistence -------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """The accepted transforms and the reference, as plain JSON-able data."""
        return {
            "version": STATE_VERSION,
            "reference": self._reference,
            "edges": [
                {
                    "a": e.a,
                    "b": e.b,
                    "x": e.transform.x,
                    "y": e.transform.y,
                    "theta": e.transform.theta,
                    "score": e.score,
                    "weight": e.weight,
                    "method": e.method,
                }
                for e in self._edges.values()
            ],
            "initial_poses": {
                r: {"x": p.x, "y": p.y, "theta": p.theta} for r, p in self._init.items()
            },
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state` output (ValueError naming the bad field)."""
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
            raise ValueError(f"merge state: 'version' must be {STATE_VERSION}")
        ref = state.get("reference")
        if ref is not None and not isinstance(ref, str):
            raise ValueError("merge state: 'reference' must be a robot id")
        if self._reference is not None and ref is not None and ref != self._reference:
            raise ValueError(f"merge state: reference {ref!r} differs from {self._reference!r}")
        edges: dict[tuple[str, str], Edge] = {}
        for i, e in enumerate(state.get("edges", [])):
            try:
                t = Rigid2(float(e["x"]), float(e["y"]), float(e["theta"]))
                edge = Edge(
                    str(e["a"]),
                    str(e["b"]),
                    t,
                    float(e["score"]),
                    float(e["weight"]),
                    str(e["method"]),
                )
            except (KeyError, TypeError, ValueError) as err:
                raise ValueError(f"merge state: edges[{i}]: {err!r}") from err
            edges[(edge.a, edge.b)] = edge
        init: dict[str, Rigid2] = {}
        for r, p in dict(state.get("initial_poses", {})).items():
            try:
                init[str(r)] = Rigid2(float(p["x"]), float(p["y"]), float(p["theta"]))
            except (KeyError, TypeError, ValueError) as err:
                raise ValueError(f"merge state: initial_poses[{r!r}]: {err!r}") from err
        self._reference = ref if ref is not None else self._reference
        self._edges = edges
        self._init.update(init)
        self._dirty.update(self._grids)


def _refuted(v: Verification, cfg: MergeConfig) -> bool:
    """The current maps contradict a kept transform: they overlap, but their walls no longer
    meet and mostly land on each other's free space (noise or a worse map lowers the score,
    it does not take the agreeing walls away)."""
    return (
        v.overlap_cells >= cfg.min_overlap_cells
        and v.wall_agreement < cfg.min_wall_agreement // 2
        and v.score < 0.5
    )
