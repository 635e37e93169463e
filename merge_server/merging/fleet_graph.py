"""One pose graph for the whole fleet: every robot's submaps as nodes, each robot's own
relative constraints, and the inter-robot constraints that survive outlier rejection.

    fleet = FleetGraph(FleetConfig(), merge_config)
    fleet.add(trajectory_a)                      # the first one is the reference
    fleet.add(trajectory_b)                      # matched against every earlier one
    result = fleet.solve()                       # {trajectory id: TrajectoryPlacement}

Pipeline (per pair of trajectories A, earlier, and B):

1. *Candidates.* A's map is rendered from its submaps at its own poses; every submap of
   B, and every group of ``group_sizes`` consecutive submaps not all of which matched alone
   (rendered in its first submap's frame), is matched against it by the rigid engine
   (ORB + Hough, refinement, verification, rivals: :func:`estimate_pair`). Each accepted
   match is a candidate constraint between the group's middle submap and A's submap
   nearest to where the match put the group.
2. *Pairwise consistency maximization* (Mangelson et al. 2018). Two candidates are
   consistent when the B -> A transforms they imply move B's points between their two
   groups to within a tolerance that grows with the distance between them (how far either
   robot's map may have drifted or bent over it); the accepted set is the maximum clique of
   the consistency graph, and only if it has at least ``min_inliers`` members anchored at
   as many distinct submaps of each trajectory. Its matches count as independent only
   when they are of distinct *places* (:func:`places`: B-frame points farther apart than
   their submaps' size; several overlapping submaps of one spot see the same walls, so
   they are one match, however many): a set of ``min_places`` places is accepted; a set
   of one place only if it is *confirmed* (:func:`contradiction`): no other submap of B
   that its transform puts over A's map fails verification there.
3. *One graph.* Nodes: every submap of every trajectory connected to the reference;
   edges: each trajectory's links and the accepted constraints; the reference's first
   submap is pinned. Robust sparse Levenberg-Marquardt (:mod:`protocol.posegraph`, the
   solver the robots' graph SLAM uses too), warm-started from the last solution, re-solved
   only when something was added.
4. *Check.* Each placed trajectory's optimized map must pass the rigid engine's
   verification against the other placed maps where they overlap; one that does not is
   taken out and the rest re-solved.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.pairwise import estimate_pair, to_pixels
from merge_server.merging.prepared import PreparedMap, prepare
from merge_server.merging.se2 import Rigid2
from merge_server.merging.trajectory import Submap, Trajectory, render
from merge_server.merging.verify import verify
from protocol.posegraph import Edge, PoseGraph
from protocol.se2 import wrap

__all__ = [
    "Constraint",
    "FleetConfig",
    "FleetGraph",
    "GraphEdge",
    "TrajectoryPlacement",
    "consistent_set",
    "contradiction",
    "least_squares",
    "match_group",
    "max_clique",
    "places",
    "rigid_fit",
]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class FleetConfig:
    group_sizes: tuple[int, ...] = (1, 3)  # consecutive submaps matched together
    sigma_xy: float = 0.05  # m, of an inter-robot constraint (about one map cell)
    sigma_theta: float = math.radians(0.25)
    # pairwise consistency: tolerance = base + per-metre x distance between the two matches
    consistency_xy: float = 0.4
    consistency_xy_per_metre: float = 0.04
    consistency_theta: float = math.radians(3.0)
    consistency_theta_per_metre: float = math.radians(0.4)
    # a trajectory is placed on at least this many consistent matches, of as many distinct
    # submaps of each trajectory ...
    min_inliers: int = 2
    # ... of at least this many distinct places (see places); of fewer only when no other
    # submap of B that the set puts over A's map contradicts it (see contradiction)
    min_places: int = 2
    # the live graph publishes a robot only when it is tied to the reference through
    # accepted sets of at least this many places each, all but the last one (a chain of
    # sets of fewer places adds up their errors: see LiveGraph.published)
    strong_places: int = 3
    max_iterations: int = 50


@dataclass(frozen=True)
class Constraint:
    """Submap ``ib`` of trajectory ``b`` is at ``z`` in submap ``ia`` of ``a``'s frame.
    ``implied``: the B map frame -> A map frame transform it implies with both robots' own
    submap poses; ``where``: the B-frame point (metres) it was measured at."""

    a: str
    ia: int
    b: str
    ib: int
    z: Rigid2
    implied: Rigid2
    where: tuple[float, float]
    evidence: float
    group: tuple[int, ...]
    size: float = 0.0  # m: the radius of B's matched submaps (Submap.radius), its place's


@dataclass(frozen=True)
class TrajectoryPlacement:
    id: str
    placed: bool
    transform: Rigid2 | None  # best rigid fit: trajectory map frame -> fleet frame
    poses: tuple[Rigid2, ...] = ()  # every submap's optimized fleet-frame pose
    constraints: tuple[Constraint, ...] = ()  # the accepted inter-robot constraints
    candidates: int = 0  # verified matches before outlier rejection
    reason: str = ""


def _centres(t: Trajectory) -> F64:
    return np.array([s.centre() for s in t.submaps], dtype=np.float64)


def match_group(
    a: Trajectory,
    a_map: PreparedMap,
    b: Trajectory,
    group: tuple[int, ...],
    mcfg: MergeConfig,
    centres: tuple[F64, F64] | None = None,
    fallback: bool = True,
) -> Constraint | None:
    """One group of B's consecutive submaps (indices ``group``), rendered in its first
    submap's frame, matched against A's rendered map by the rigid engine: a candidate
    constraint between the group's middle submap and A's submap nearest to where the match
    put the group, or None. ``centres``: both trajectories' submap centres, if known;
    ``fallback``: the Hough-spectrum search where ORB finds nothing (slower)."""
    res = a_map.resolution
    ca, cb = centres if centres is not None else (_centres(a), _centres(b))
    first = b.submaps[group[0]].pose
    subs = [b.submaps[k] for k in group]
    g = render(subs, [s.pose for s in subs], res, first.inverse())
    pr = estimate_pair(a_map, prepare(g, res, mcfg), mcfg, fallback=fallback)
    if pr.best is None:
        return None
    t = pr.best.transform  # group frame -> A map frame
    where = cb[list(group)].mean(axis=0)
    local = first.inverse().apply(where[None, :])
    hit = t.apply(local)[0]
    ia = int(np.argmin(((ca - hit) ** 2).sum(axis=1)))
    # a rigid match of a group fits best near its middle: the constraint is there
    mid = group[len(group) // 2]
    return Constraint(
        a.id,
        ia,
        b.id,
        mid,
        a.submaps[ia].pose.inverse() @ t @ first.inverse() @ b.submaps[mid].pose,
        t @ first.inverse(),
        (float(where[0]), float(where[1])),
        pr.best.verification.evidence(mcfg),
        group,
        max(s.radius() for s in subs),
    )


def candidates(
    a: Trajectory,
    a_map: PreparedMap,
    b: Trajectory,
    fcfg: FleetConfig,
    mcfg: MergeConfig,
) -> list[Constraint]:
    """Step 1: every verified match of a group of B's submaps in A's rendered map."""
    centres = (_centres(a), _centres(b))
    out: list[Constraint] = []
    sizes = (1,) if b.piecewise else fcfg.group_sizes
    seen: set[tuple[int, ...]] = set()
    matched: set[tuple[int, ...]] = set()
    for size in sizes:
        for start in range(max(1, len(b.submaps) - size + 1)):
            group = tuple(range(start, min(len(b.submaps), start + size)))
            if group in seen or (size > 1 and all((k,) in matched for k in group)):
                continue  # groups are for submaps too small to match alone
            seen.add(group)
            c = match_group(a, a_map, b, group, mcfg, centres)
            if c is not None:
                matched.add(group)
                out.append(c)
    return out


def _consistent(k: Constraint, m: Constraint, ca: F64, cfg: FleetConfig) -> bool:
    """Do ``k`` and ``m`` (same trajectory pair) agree to within what the robots' maps may
    have drifted or bent between the two places?"""
    pk, pm = np.array(k.where), np.array(m.where)
    dist = float(np.hypot(*(pk - pm))) + float(np.hypot(*(ca[k.ia] - ca[m.ia])))
    mid = ((pk + pm) / 2.0)[None, :]
    d = float(np.hypot(*(k.implied.apply(mid) - m.implied.apply(mid))[0]))
    dth = abs(wrap(k.implied.theta - m.implied.theta))
    return (
        d <= cfg.consistency_xy + cfg.consistency_xy_per_metre * dist
        and dth <= cfg.consistency_theta + cfg.consistency_theta_per_metre * dist
    )


def max_clique(adj: list[set[int]]) -> list[int]:
    """Bron-Kerbosch with pivoting; ties broken towards lower indices (the caller sorts
    by evidence), so the result is deterministic."""
    best: list[int] = []

    def grow(r: list[int], p: set[int], x: set[int]) -> None:
        nonlocal best
        if not p and not x:
            if len(r) > len(best):
                best = sorted(r)
            return
        if len(r) + len(p) <= len(best):
            return
        pivot = max(p | x, key=lambda u: len(adj[u] & p))
        for v in sorted(p - adj[pivot]):
            grow([*r, v], p & adj[v], x & adj[v])
            p = p - {v}
            x = x | {v}

    grow([], set(range(len(adj))), set())
    return best


def consistent_set(cands: list[Constraint], a: Trajectory, cfg: FleetConfig) -> list[Constraint]:
    """Step 2: the largest pairwise-consistent subset (empty if below ``min_inliers``)."""
    order = sorted(cands, key=lambda c: -c.evidence)
    ca = _centres(a)
    adj: list[set[int]] = [set() for _ in order]
    for i, j in itertools.combinations(range(len(order)), 2):
        if _consistent(order[i], order[j], ca, cfg):
            adj[i].add(j)
            adj[j].add(i)
    kept = [order[i] for i in max_clique(adj)]
    # independent evidence: matches of different submaps of B at different submaps of A
    # (one place matched several ways, or by overlapping groups, is still one place)
    distinct = min(len({c.ia for c in kept}), len({c.ib for c in kept}))
    return kept if len(kept) >= cfg.min_inliers and distinct >= cfg.min_inliers else []


def places(cons: list[Constraint]) -> int:
    """How many distinct places the matches are of: greedily along B's trajectory, a
    match starts a new place when its B-frame point is farther than its submap's size
    (:attr:`Constraint.size`, or the earlier place's, the larger) from every earlier
    place. Neighbouring submaps of one spot see the same walls: a wrong match there is
    repeated by each of them, so together they are one piece of evidence."""
    kept: list[Constraint] = []
    for c in sorted(cons, key=lambda c: (c.ib, -c.evidence)):
        if all(
            math.hypot(c.where[0] - k.where[0], c.where[1] - k.where[1]) > max(c.size, k.size)
            for k in kept
        ):
            kept.append(c)
    return len(kept)


def contradiction(
    kept: list[Constraint],
    a_map: PreparedMap,
    b: Trajectory,
    prepared_b: Callable[[int], PreparedMap],
    mcfg: MergeConfig,
) -> str:
    """Why a set of matches of one place is not confirmed ("" when it is): the strongest
    match's transform puts each other submap of B (``prepared_b(k)``: its grid prepared,
    in its own frame) over A's map, and one that overlaps A's known cells by at least
    the engine's ``min_overlap`` must pass the engine's verification there. One spot can
    look alike in two places of a building; the rest of the map, where it overlaps, says
    which."""
    best = max(kept, key=lambda c: c.evidence)
    inset = {c.ib for c in kept} | {k for c in kept for k in c.group}
    box = _box(a_map.to_map, a_map.shape)
    for k, sub in enumerate(b.submaps):
        if k in inset:
            continue
        pose = best.implied @ sub.pose  # submap k's frame -> A's map frame
        if not _boxes_meet(box, _box(pose.matrix() @ sub.grid.pixel_to_map(), sub.grid.shape)):
            continue
        pb = prepared_b(k)
        v = verify(a_map, pb, to_pixels(a_map, pb, pose), mcfg)
        if v.overlap >= mcfg.min_overlap and not v.passes(mcfg):
            why = "; ".join(v.reasons(mcfg))
            return f"{len(kept)} matches of one place, and its submap {k} does not verify ({why})"
    return ""


def _box(to_map: F64, shape: tuple[int, int]) -> tuple[float, float, float, float]:
    h, w = shape
    px = np.array([[-0.5, -0.5, 1], [w - 0.5, -0.5, 1], [-0.5, h - 0.5, 1], [w - 0.5, h - 0.5, 1]])
    pts = (to_map @ px.T).T[:, :2]
    return (*pts.min(axis=0), *pts.max(axis=0))


def _boxes_meet(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return not (a[2] < b[0] or b[2] < a[0] or a[3] < b[1] or b[3] < a[1])


def rigid_fit(src: F64, dst: F64) -> Rigid2:
    """Least-squares rigid transform taking points ``src`` onto ``dst`` (2-D Kabsch)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    h = (src - ms).T @ (dst - md)
    th = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = math.cos(th), math.sin(th)
    t = md - np.array([[c, -s], [s, c]]) @ ms
    return Rigid2(float(t[0]), float(t[1]), th)


@dataclass
class GraphEdge:
    i: int  # global node index
    j: int
    z: Rigid2
    w: F64  # whitening (1/sigma) per component
    robust: bool = False  # an inter-robot constraint (graduated Cauchy kernel)


@dataclass
class FleetGraph:
    config: FleetConfig = field(default_factory=FleetConfig)
    merge_config: MergeConfig = field(default_factory=MergeConfig)
    trajectories: list[Trajectory] = field(default_factory=list)
    _rendered: dict[str, PreparedMap] = field(default_factory=dict)
    _single: dict[tuple[str, int], PreparedMap] = field(default_factory=dict)
    _declined: dict[tuple[str, str], str] = field(default_factory=dict)
    _cands: dict[tuple[str, str], list[Constraint]] = field(default_factory=dict)
    _poses: dict[tuple[str, int], Rigid2] = field(default_factory=dict)
    _dirty: bool = True
    _last: dict[str, TrajectoryPlacement] = field(default_factory=dict)

    @property
    def reference(self) -> str | None:
        return self.trajectories[0].id if self.trajectories else None

    def add(self, t: Trajectory) -> None:
        """A new trajectory (matched against every earlier one now) or a new version of
        one (its submaps and links replace the old; its matches are redone)."""
        old = [k for k, x in enumerate(self.trajectories) if x.id == t.id]
        if old:
            self.trajectories[old[0]] = t
            self._rendered.pop(t.id, None)
            self._single = {k: v for k, v in self._single.items() if k[0] != t.id}
            self._cands = {k: v for k, v in self._cands.items() if t.id not in k}
            self._poses = {k: v for k, v in self._poses.items() if k[0] != t.id}
        else:
            self.trajectories.append(t)
        for other in self.trajectories:
            if other.id == t.id:
                continue
            a, b = (other, t) if self._index(other.id) < self._index(t.id) else (t, other)
            self._cands[(a.id, b.id)] = candidates(
                a, self._map(a), b, self.config, self.merge_config
            )
        self._dirty = True

    def _index(self, tid: str) -> int:
        return next(k for k, t in enumerate(self.trajectories) if t.id == tid)

    def _map(self, t: Trajectory) -> PreparedMap:
        p = self._rendered.get(t.id)
        if p is None:
            res = t.submaps[0].grid.resolution
            g = render(list(t.submaps), t.poses, res)
            p = prepare(g, res, self.merge_config)
            self._rendered[t.id] = p
        return p

    def accepted(self) -> dict[tuple[str, str], list[Constraint]]:
        """Each pair's consistent set, if of ``min_places`` places or confirmed (the
        refused ones' reasons in :attr:`_declined`)."""
        ref = {t.id: t for t in self.trajectories}
        out: dict[tuple[str, str], list[Constraint]] = {}
        self._declined = {}
        for (a, b), v in self._cands.items():
            kept = consistent_set(v, ref[a], self.config)
            if kept and places(kept) < self.config.min_places:
                tb = ref[b]
                why = contradiction(
                    kept, self._map(ref[a]), tb, functools.partial(self._sub, tb), self.merge_config
                )
                if why:
                    self._declined[(a, b)] = why
                    kept = []
            out[(a, b)] = kept
        return out

    def _sub(self, t: Trajectory, k: int) -> PreparedMap:
        """Submap ``k`` of ``t``, prepared in its own frame (kept)."""
        p = self._single.get((t.id, k))
        if p is None:
            g = t.submaps[k].grid
            p = self._single[(t.id, k)] = prepare(g, g.resolution, self.merge_config)
        return p

    def candidate_count(self, tid: str) -> int:
        return sum(len(v) for k, v in self._cands.items() if tid in k)

    def solve(self) -> dict[str, TrajectoryPlacement]:
        """Place every trajectory connected to the reference; warm-started, and a no-op
        when nothing was added since the last call. A trajectory whose optimized map does
        not verify against the other placed maps (the rigid engine's verification at the
        identity, both rendered at their fleet-frame poses) is taken out and the rest
        re-solved: consistent matches between folded maps are not a merge."""
        if not self._dirty:
            return self._last
        acc = self.accepted()
        refuted: dict[str, str] = {}
        while True:
            out = self._solve(acc, refuted)
            bad = self._refuted(out)
            if not bad:
                break
            refuted.update(bad)
        self._last, self._dirty = out, False
        return out

    def _solve(
        self, acc: dict[tuple[str, str], list[Constraint]], refuted: dict[str, str]
    ) -> dict[str, TrajectoryPlacement]:
        acc = {k: v for k, v in acc.items() if not (set(k) & set(refuted))}
        placed, init = self._initial(acc)
        nodes = [
            (t.id, k) for t in self.trajectories if t.id in placed for k in range(len(t.submaps))
        ]
        index = {n: i for i, n in enumerate(nodes)}
        edges = self._edges(index, acc, placed)
        x0 = np.array([init[n].pose for n in nodes], dtype=np.float64)
        x0[0] = self.trajectories[0].submaps[0].pose.pose  # pinned at its own pose
        x = least_squares(x0, edges, self.config.max_iterations)
        self._poses = {n: Rigid2(*map(float, x[i])) for n, i in index.items()}
        out: dict[str, TrajectoryPlacement] = {}
        for t in self.trajectories:
            cons = tuple(c for k, v in acc.items() if t.id in k for c in v)
            ncand = self.candidate_count(t.id)
            if t.id not in placed:
                declined = [w for k, w in self._declined.items() if t.id in k]
                why = (
                    refuted.get(t.id)
                    or "; ".join(declined)
                    or (
                        f"{ncand} verified matches, no {self.config.min_inliers} of them"
                        " consistent and of distinct submaps"
                        if ncand
                        else "no group of its submaps matched a placed map"
                    )
                )
                out[t.id] = TrajectoryPlacement(t.id, False, None, candidates=ncand, reason=why)
                continue
            poses = tuple(self._poses[(t.id, k)] for k in range(len(t.submaps)))
            fleet = np.array([[p.x, p.y] for p in poses])
            local = np.array([[p.x, p.y] for p in t.poses])
            fit = rigid_fit(local, fleet) if len(local) > 1 else poses[0] @ t.poses[0].inverse()
            out[t.id] = TrajectoryPlacement(t.id, True, fit, poses, cons, ncand)
        return out

    def _refuted(self, out: dict[str, TrajectoryPlacement]) -> dict[str, str]:
        """Placed trajectories (not the reference) whose optimized map does not verify
        against the other placed ones, with why."""
        placed = [t for t in self.trajectories if out[t.id].placed]
        if len(placed) < 2:
            return {}
        res = self.trajectories[0].submaps[0].grid.resolution
        cfg = self.merge_config
        bad: dict[str, str] = {}
        for t in placed[1:]:
            others = [o for o in placed if o.id != t.id]
            subs = [s for o in others for s in o.submaps]
            poses = [q for o in others for q in out[o.id].poses]
            pa = prepare(render(subs, poses, res), res, cfg)
            pb = prepare(render(list(t.submaps), list(out[t.id].poses), res), res, cfg)
            v = verify(pa, pb, to_pixels(pa, pb, Rigid2()), cfg)
            if not v.passes(cfg):
                bad[t.id] = f"the optimized map does not verify ({'; '.join(v.reasons(cfg))})"
        return bad

    def _initial(
        self, acc: dict[tuple[str, str], list[Constraint]]
    ) -> tuple[set[str], dict[tuple[str, int], Rigid2]]:
        """Which trajectories are connected to the reference through accepted constraints,
        and a start for each submap: its last solution, or its robot's own pose moved by
        the strongest accepted constraint's implied transform."""
        ref = self.trajectories[0]
        frame: dict[str, Rigid2] = {ref.id: Rigid2()}
        changed = True
        while changed:
            changed = False
            for (a, b), cons in acc.items():
                if not cons:
                    continue
                best = max(cons, key=lambda c: c.evidence)
                if a in frame and b not in frame:
                    frame[b] = frame[a] @ best.implied
                    changed = True
                elif b in frame and a not in frame:
                    frame[a] = frame[b] @ best.implied.inverse()
                    changed = True
        init: dict[tuple[str, int], Rigid2] = {}
        for t in self.trajectories:
            if t.id not in frame:
                continue
            for k, s in enumerate(t.submaps):
                init[(t.id, k)] = self._poses.get((t.id, k), frame[t.id] @ s.pose)
        return set(frame), init

    def _edges(
        self,
        index: dict[tuple[str, int], int],
        acc: dict[tuple[str, str], list[Constraint]],
        placed: set[str],
    ) -> list[GraphEdge]:
        edges: list[GraphEdge] = []  # node 0, the reference's first submap, is the gauge
        for t in self.trajectories:
            if t.id not in placed:
                continue
            for k in t.links:
                w = np.array([1 / k.sigma_xy, 1 / k.sigma_xy, 1 / k.sigma_theta])
                edges.append(GraphEdge(index[(t.id, k.i)], index[(t.id, k.j)], k.z, w))
        cfg = self.config
        w = np.array([1 / cfg.sigma_xy, 1 / cfg.sigma_xy, 1 / cfg.sigma_theta])
        for (a, b), cons in acc.items():
            if a not in placed or b not in placed:
                continue
            for c in cons:
                edges.append(GraphEdge(index[(a, c.ia)], index[(b, c.ib)], c.z, w, robust=True))
        return edges


GNC_SCALES = (64.0, 16.0, 8.0)  # Cauchy scales (standard deviations), coarse to fine


def least_squares(x0: F64, edges: list[GraphEdge], max_iterations: int) -> F64:
    """Graduated non-convexity: Levenberg-Marquardt solves (:class:`PoseGraph`, the one
    solver the robots use too) with a Cauchy kernel on the inter-robot constraints whose
    scale shrinks (:data:`GNC_SCALES`), each warm-started from the last; a constraint a
    map's bend made biased (a group of submaps matched rigidly across the bend) then pulls
    less than the ones the solution agrees with. Node 0 (the reference's first submap) is
    the gauge: it stays at ``x0[0]``."""
    if len(x0) == 0:
        return x0
    graph = PoseGraph("cauchy", GNC_SCALES[0])
    for p in x0:
        graph.add_node((float(p[0]), float(p[1]), float(p[2])))
    for e in edges:
        kind = "inter-robot" if e.robust else "link"
        graph.add_edge(Edge(e.i, e.j, e.z.pose, np.diag(e.w * e.w), e.robust, kind))
    for k in GNC_SCALES:
        graph.kernel_scale = k
        graph.optimize(max_iterations, tolerance=1e-9)
    return np.array([graph.pose(i) for i in range(graph.nodes)], dtype=np.float64)


def render_fleet(
    trajectories: list[Trajectory], placements: dict[str, TrajectoryPlacement]
) -> tuple[list[Submap], list[Rigid2]]:
    """Every placed submap with its fleet-frame pose (for :func:`render` or fusion)."""
    subs: list[Submap] = []
    poses: list[Rigid2] = []
    for t in trajectories:
        p = placements.get(t.id)
        if p is None or not p.placed:
            continue
        subs += list(t.submaps)
        poses += list(p.poses)
    return subs, poses
