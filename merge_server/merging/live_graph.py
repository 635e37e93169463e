"""The fleet pose graph the merge server keeps for its whole life, fed one finished submap
at a time: the pipeline of :mod:`fleet_graph` (candidates from the rigid engine, pairwise
consistency maximization, one graph with the reference's first submap pinned), incremental.

    g = LiveGraph(FleetConfig(), MergeConfig(), reference="r1")
    g.add_submap("r2", 7, submap)      # a finished submap, at the robot's own map-frame pose
    g.set_poses("r2", {7: pose, ...})  # the robot's own graph moved its submaps
    g.retire("r2", "r2@9f")            # the robot started a new map: the old one is renamed
    g.step(budget=8)                   # match queued submaps, consistency, solve if needed
    g.placements()                     # {trajectory id: LivePlacement}

*Incremental.* A new submap whose place is known (its robot placed, or hinted) is
matched at once against the known trajectories whose maps it can overlap, by refining
the prediction. A submap of a trajectory of unknown place is searched (ORB, in the
other's map rendered from its submaps; alone, and with its two predecessors when one of
them matched nothing there) in the maps of its trajectory's :data:`SHORTLIST` most
similar trajectories, placed or not: similarity is the share of its submaps' ORB
descriptors with a near twin in the other's (each submap's features computed once), an
order for the work, never evidence. These searches are scheduled by priority
(:meth:`LiveGraph._due`), each (submap, other map) once until that map grew, and share
:meth:`LiveGraph.step`'s budget with the new submaps. Matches between two unplaced
trajectories are accepted as a consistent set like any other, so a group of mutually
matched unplaced robots is solved in the solve that places one of them (a chain A-B-C
where C overlaps only B is solved together once B meets A); but it is *given out*
(:meth:`LiveGraph.placements`) only as the sets tying it to the reference grow strong
(:meth:`LiveGraph._publish`). A pair that gained a candidate re-runs consistency; the
graph is re-solved (Levenberg-Marquardt with graduated non-convexity, warm-started from
the last solution) only when an accepted set or a robot's own poses changed; a new
submap of a placed robot with no new constraint is placed through its link to its
predecessor, without a solve.

*Checked.* A trajectory placed for the first time (or on a new accepted set) is rendered at
its optimized poses and verified against the trajectories it was matched to; if that fails
its accepted set is refused until the candidates change.
"""

from __future__ import annotations

import math
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Generic, TypeVar

import cv2
import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.features import orb_features
from merge_server.merging.fleet_graph import (
    Constraint,
    FleetConfig,
    GraphEdge,
    consistent_set,
    contradiction,
    least_squares,
    match_group,
    places,
    rigid_fit,
)
from merge_server.merging.gridmap import GridMap
from merge_server.merging.pairwise import evaluate, to_pixels
from merge_server.merging.prepared import PreparedMap, prepare
from merge_server.merging.se2 import Rigid2
from merge_server.merging.search import Hypothesis
from merge_server.merging.trajectory import Link, Submap, Trajectory, chain, render, shared
from merge_server.merging.verify import verify

__all__ = ["LIVE_SIGMA", "FleetGraphState", "LiveGraph", "LivePlacement", "Match", "OwnLink"]

F64 = NDArray[np.float64]
K = TypeVar("K")
V = TypeVar("V")
# a robot's consecutive submaps held by the drift model of ``fleetmap merge`` sessions
LIVE_SIGMA = (0.05, 0.02, math.radians(0.5), math.radians(0.2))
WHOLE = -1  # a queue entry's submap id in older saved states: dropped on restore
MAX_CANDIDATES = 40  # per trajectory pair, the strongest (bounds the clique search)
REACH = 2.0  # m beyond a placed map's bounding box a submap is still matched against it
SHORTLIST = 3  # a trajectory of unknown place is searched for in its most similar others
GROWTH = 1.5  # a submap is searched again in a map that grew by this factor ...
GROWTH_SUBMAPS = 3  # ... or by this many submaps
DESCRIPTOR_MATCH = 40  # Hamming distance: a submap descriptor "seen" in another trajectory
SIMILARITY_LEVEL = 2  # the search level (1/2 resolution) the similarity's ORB runs at
# prepared grids (distance fields, search levels, ORB) held at once, least recently used
# dropped and rebuilt on demand: a submap's are needed only while searches touch it, and
# kept for all they grew with the fleet (3.3 GB at 32 robots)
SUBMAP_GRIDS_KEPT = 64  # single submaps'
# a constraint (fixed 5 cm, 0.25 deg) ties two submaps that share at least this much of the
# first one's extent: matched where they share a sliver (a group of B's submaps matched
# across A's map, the constraint put on its middle one at the end of A's), the turn is
# pinned by a strip of walls, and such constraints were off by up to 0.67 deg (against
# 0.12 deg at most where they share more) in the 32-robot benchmark; a few of them bent
# the chain of robots after them by 0.4 deg
MIN_SHARED = 0.25
WHOLE_GRIDS_KEPT = 6  # whole trajectories' maps (rendered from their submaps)


@dataclass(frozen=True)
class Match:
    """Submap ``sb`` of trajectory ``b`` is at ``z`` in submap ``sa`` of ``a``'s frame
    (submap ids, not indices); ``a`` was added to the graph before ``b``."""

    a: str
    sa: int
    b: str
    sb: int
    z: Rigid2
    evidence: float


@dataclass(frozen=True)
class LivePlacement:
    id: str
    placed: bool
    transform: Rigid2 | None = None  # best rigid fit: the trajectory's map frame -> fleet
    poses: dict[int, Rigid2] = field(default_factory=dict)  # submap id -> fleet-frame pose
    constraints: int = 0  # accepted inter-robot constraints
    candidates: int = 0  # verified matches before outlier rejection
    reason: str = ""


@dataclass(frozen=True)
class FleetGraphState:
    """What the fleet graph keeps across a restart, all but the submaps' grids (the caller
    keeps those): each trajectory's submap ids and poses, the (submap, other map) pairs
    searched, the candidate and accepted constraints, the last solution, the placed
    trajectories, the searches still queued, the operators' hints and (the merger's) each
    robot's map id. The server saves it in its one state record (:mod:`merge_server.state`)."""

    reference: str | None = None
    trajectories: dict[str, dict[int, Rigid2]] = field(default_factory=dict)
    matched: frozenset[tuple[str, int, str]] = frozenset()
    matches: tuple[Match, ...] = ()
    accepted: tuple[Match, ...] = ()
    poses: dict[tuple[str, int], Rigid2] = field(default_factory=dict)
    placed: frozenset[str] = frozenset()
    queue: tuple[tuple[str, int, str], ...] = ()
    hints: dict[str, Rigid2] = field(default_factory=dict)
    map_ids: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class OwnLink:
    """The robot's own constraint between two of its submaps (ids): ``j`` at ``z`` in
    ``i``'s frame, with standard deviations (m, rad)."""

    i: int
    j: int
    z: Rigid2
    sigma_xy: float
    sigma_theta: float


@dataclass(eq=False)
class _Track:
    id: str
    submaps: dict[int, Submap] = field(default_factory=dict)
    links: tuple[OwnLink, ...] = ()  # the robot's own, when it published them
    version: int = 0
    _traj: tuple[int, Trajectory, list[int]] | None = None

    def trajectory(self) -> tuple[Trajectory, list[int]]:
        """The submaps in id order as a :class:`Trajectory` (cached per version), and the
        submap id of each index: held together by the robot's own links where it sent
        them, by the drift model (:data:`LIVE_SIGMA`) between consecutive submaps the
        robot's links do not connect."""
        if self._traj is None or self._traj[0] != self.version:
            ids = sorted(self.submaps)
            t = chain(self.id, [self.submaps[k] for k in ids], LIVE_SIGMA)
            at = {s: i for i, s in enumerate(ids)}
            own = [
                Link(at[k.i], at[k.j], k.z, k.sigma_xy, k.sigma_theta)
                for k in self.links
                if k.i in at and k.j in at and k.i != k.j
            ]
            if own:
                linked = {(min(k.i, k.j), max(k.i, k.j)) for k in own}
                drift = [k for k in t.links if (k.i, k.j) not in linked]
                t = Trajectory(self.id, t.submaps, tuple(own + drift))
            self._traj = (self.version, t, ids)
        return self._traj[1], self._traj[2]


class LiveGraph:
    def __init__(
        self,
        config: FleetConfig | None = None,
        merge_config: MergeConfig | None = None,
        reference: str | None = None,
    ) -> None:
        self.config = config or FleetConfig()
        self.merge_config = merge_config or MergeConfig()
        self.reference = reference
        self._tracks: dict[str, _Track] = {}
        # (trajectory, submap id, only against this trajectory: "" = whichever may overlap)
        self._queue: deque[tuple[str, int, str]] = deque()
        self._turn = 0
        # searches of the submaps of trajectories of unknown place (see _due): the other
        # trajectory's submap count when (tid, submap id, other) was last searched
        self._tried: dict[tuple[str, int, str], int] = {}
        self._descriptors: dict[str, tuple[int, NDArray[np.uint8]]] = {}
        # each submap's ORB descriptors (similarity level): small, kept for good
        self._sub_desc: dict[tuple[str, int], NDArray[np.uint8]] = {}
        self._similar: dict[str, tuple[int, int, dict[str, float]]] = {}
        self._sim_memo: dict[str, tuple[int, dict[str, float]]] = {}
        self._rescores = 1
        self._due_cache: tuple[int, list[tuple[str, int, str]]] | None = None
        self._gen = 0  # bumped whenever what _due depends on may have changed
        self._hints: dict[str, Rigid2] = {}
        self._matched: set[tuple[str, int, str]] = set()  # (b, submap id, a): matched alone
        self._matches: dict[tuple[str, str], list[Match]] = {}
        self._accepted: dict[tuple[str, str], list[Match]] = {}
        self._refused: dict[str, tuple[frozenset[Match], str]] = {}
        self._rendered: _Lru[str, tuple[int, PreparedMap]] = _Lru(WHOLE_GRIDS_KEPT)
        self._single: _Lru[tuple[str, int], PreparedMap] = _Lru(SUBMAP_GRIDS_KEPT)
        self._own: dict[str, tuple[int, GridMap]] = {}
        self._poses: dict[tuple[str, int], Rigid2] = {}  # the last solution (fleet frame)
        self._placed: set[str] = set()
        # placed and given out (see _publish): tied to the reference well enough
        self._published: set[str] = set()
        # a one-place accepted set's confirmation, per pair: (the matches, both versions,
        # why it is refused or "")
        self._confirmed: dict[tuple[str, str], tuple[frozenset[Match], int, int, str]] = {}
        self._needs_solve = False
        self.solves = 0
        self.match_calls = 0

    # -- inputs ------------------------------------------------------------------------
    @property
    def trajectories(self) -> list[str]:
        return list(self._tracks)

    def has(self, tid: str) -> bool:
        return tid in self._tracks

    def submap_ids(self, tid: str) -> list[int]:
        t = self._tracks.get(tid)
        return sorted(t.submaps) if t is not None else []

    def submap(self, tid: str, sid: int) -> Submap:
        return self._tracks[tid].submaps[sid]

    def add_submap(self, tid: str, sid: int, submap: Submap) -> bool:
        """A finished submap (immutable: a second one with the same id is ignored); it is
        queued for matching. Returns whether it was new."""
        t = self._tracks.setdefault(tid, _Track(tid))
        if sid in t.submaps:
            return False
        t.submaps[sid] = submap
        t.version += 1
        self._gen += 1
        self._queue.append((tid, sid, ""))
        if tid in self._placed and sid not in {k for (i, k) in self._poses if i == tid}:
            self._extend(tid, sid)
        return True

    def set_poses(
        self,
        tid: str,
        poses: dict[int, Rigid2],
        links: tuple[OwnLink, ...] | None = None,
        tolerance: float = 0.005,
    ) -> bool:
        """The robot's own (optimized) map-frame poses of its submaps, and its own links
        between them if it publishes them (unknown ids are ignored). Returns whether
        anything moved by more than ``tolerance`` metres (or ``tolerance`` / 10 rad) or
        the links changed."""
        t = self._tracks.get(tid)
        if t is None:
            return False
        moved = False
        if links is not None and tuple(links) != t.links:
            t.links = tuple(links)
            moved = True
        for sid, p in poses.items():
            s = t.submaps.get(sid)
            if s is None:
                continue
            d, dth = s.pose.distance_to(p)
            if d > tolerance or dth > tolerance / 10.0:
                t.submaps[sid] = Submap(s.grid, p)
                moved = True
        if moved:
            t.version += 1
            self._gen += 1
            self._needs_solve = self._needs_solve or tid in self._placed
        return moved

    def retire(self, tid: str, new_name: str) -> None:
        """``tid`` started a new map: its trajectory keeps everything under ``new_name``
        (it stays placed where it was; the reference's stays the fleet frame) and ``tid``
        starts empty, a new trajectory placed only on its own evidence."""
        if tid not in self._tracks:
            return
        if new_name in self._tracks:
            raise ValueError(f"trajectory {new_name!r} exists")

        def rn(x: str) -> str:
            return new_name if x == tid else x

        t = self._tracks.pop(tid)
        t.id, t._traj = new_name, None
        self._tracks[new_name] = t
        self._queue = deque((rn(a), s, rn(o) if o else o) for a, s, o in self._queue)
        self._tried = {(rn(a), s, rn(b)): v for (a, s, b), v in self._tried.items()}
        self._descriptors = {rn(k): v for k, v in self._descriptors.items()}
        self._similar, self._sim_memo = {}, {}  # recomputed under the new names
        self._gen += 1
        self._hints.pop(tid, None)
        self._matched = {(rn(b), s, rn(a)) for b, s, a in self._matched}
        self._matches = {
            (rn(a), rn(b)): [replace(m, a=rn(m.a), b=rn(m.b)) for m in v]
            for (a, b), v in self._matches.items()
        }
        self._accepted = {
            (rn(a), rn(b)): [replace(m, a=rn(m.a), b=rn(m.b)) for m in v]
            for (a, b), v in self._accepted.items()
        }
        self._refused = {rn(k): v for k, v in self._refused.items()}
        self._sub_desc = {(rn(a), s): v for (a, s), v in self._sub_desc.items()}
        self._rendered = self._rendered.renamed(rn)
        self._single = self._single.renamed(lambda k: (rn(k[0]), k[1]))
        self._own = {rn(k): v for k, v in self._own.items()}
        self._poses = {(rn(a), s): p for (a, s), p in self._poses.items()}
        self._placed = {rn(x) for x in self._placed}
        self._published = {rn(x) for x in self._published}
        self._confirmed = {}
        if self.reference == tid:
            self.reference = new_name

    # -- work --------------------------------------------------------------------------
    @property
    def pending(self) -> int:
        """Queued submaps plus searches due (:meth:`_due`), as of the last :meth:`step`
        (plus one when something changed since: cheap to ask, the work is in
        :meth:`step`)."""
        c = self._due_cache
        stale = c is None or c[0] != self._gen
        due = len(c[1]) if c is not None else 0
        return len(self._queue) + due + int(stale)

    def step(self, budget: int = 8, solve: bool = True) -> bool:
        """Do up to ``budget`` units of work (a queued submap's matches, or one search due
        of a submap of a trajectory of unknown place), re-run consistency on the pairs that
        got a candidate, solve if anything changed (unless ``solve`` is false: a caller
        doing many small steps solves once, at the last). Returns whether the placements
        changed."""
        touched: set[tuple[str, str]] = set()
        for _ in range(max(0, budget)):
            # the new submaps and the searches due take turns (neither starves the other)
            due = self._due()
            if not self._queue and not due:
                break
            self._turn += 1
            if self._queue and (self._turn % 2 or not due):
                tid, sid, only = self._queue.popleft()
                if tid in self._tracks and sid in self._tracks[tid].submaps:
                    touched |= self._match(tid, sid, only)
            else:
                tid, sid, other = due[0]
                self._tried[(tid, sid, other)] = len(self._tracks[other].submaps)
                touched |= self._match(tid, sid, other)
            self._gen += 1
        for key in touched:
            acc = self._consistent(key)
            if acc != self._accepted.get(key, []):
                self._accepted[key] = acc
                self._needs_solve = True
        if not any(self._where(t) is None for t in self._tracks):
            self._rendered.clear()  # whole maps are searched only for robots of unknown place
        changed = self._needs_solve and solve
        if changed:
            self._solve()
        self._gen += 1
        self._due()  # what is left, for :attr:`pending`
        return changed

    def hint(self, tid: str, transform: Rigid2 | None) -> None:
        """Where a trajectory the graph has not placed sits as a whole (the rigid engine's
        placement, the first guess): its submaps are then matched only where they can
        overlap. None takes the hint back."""
        old = self._hints.get(tid)
        known = self._where(tid) is not None if tid in self._tracks else True
        if transform is None:
            self._hints.pop(tid, None)
        else:
            self._hints[tid] = transform
        if old != transform:
            self._gen += 1
        if not known and transform is not None:
            self._known_now(tid)

    def _known_now(self, tid: str) -> None:
        """``tid``'s place just became known: its submaps are matched again, now where it
        puts them (a refinement each), against every known map they can overlap that
        they did not match yet (:meth:`_match` skips those they did): while unknown, a
        submap that matched one neighbour was never tried against the other, and the
        sets tying a group of robots solved together must grow before it is given out
        (:meth:`_publish`)."""
        queued = {(t, s) for t, s, _ in self._queue}
        for sid in sorted(self._tracks[tid].submaps):
            if (tid, sid) not in queued:
                self._queue.append((tid, sid, ""))

    def _where(self, tid: str) -> Rigid2 | None:
        """The trajectory's map frame in the fleet frame, if known (solved, the
        reference before any solve, or hinted)."""
        fit = self._fit(tid) if tid in self._placed else None
        if fit is not None:
            return fit
        if tid == self.reference:
            return Rigid2()
        return self._hints.get(tid)

    def _others(self, tid: str, sid: int) -> list[str]:
        """The trajectories a new submap is matched against at once: if its place in the
        fleet frame is known, those known to be near it (unknown ones search their own
        submaps in its map: :meth:`_due`); if not, none here: its searches are scheduled
        by :meth:`_due`, in its trajectory's most similar maps only, so that its cost does
        not grow with the fleet."""
        mine = self._fleet_box(tid, [sid])
        if mine is None:
            return []
        out = []
        for other in self._tracks:
            if other == tid or not self._tracks[other].submaps:
                continue
            if self._where(other) is None:
                continue
            ob = self._fleet_box(other, None)
            if ob is None or not _overlap(mine, ob, REACH):
                continue
            out.append(other)
        return out

    def _components(self) -> dict[str, int]:
        """Each trajectory's group of trajectories held together by accepted sets (placed
        or not): a group is placed as a whole once one member is."""
        comp = {t: i for i, t in enumerate(self._tracks)}
        for a, b in self._usable():
            ca, cb = comp[a], comp[b]
            if ca != cb:
                comp = {t: ca if c == cb else c for t, c in comp.items()}
        return comp

    def _due(self) -> list[tuple[str, int, str]]:
        """The searches due, best first, as (trajectory of unknown place, submap id,
        other): each submap of a trajectory whose place is unknown is searched in the
        maps of its :data:`SHORTLIST` most similar trajectories outside its group, placed
        or not (two unknowns that match are placed together as soon as one is: see
        :meth:`_components`), once, and again when the other map grew by
        :data:`GROWTH` (or :data:`GROWTH_SUBMAPS` submaps) since. Each search is a
        submap's own (ORB) search, so matches are independent evidence for the
        consistency check. Priority: the pair's similarity over the searches it had."""
        if self._due_cache is not None and self._due_cache[0] == self._gen:
            return self._due_cache[1]
        self._rescores = 1  # stale similarities brought up to date per call (see _scores)
        comp = self._components()
        ranked: list[tuple[float, int, str, int, str]] = []
        for tid, t in self._tracks.items():
            if not t.submaps or self._where(tid) is not None:
                continue
            others = [
                o
                for o, ot in self._tracks.items()
                if o != tid and ot.submaps and comp[o] != comp[tid]
            ]
            for o in sorted(others, key=lambda o: -self._similarity(tid, o))[:SHORTLIST]:
                n = len(self._tracks[o].submaps)
                done = 0
                todo = []
                for sid in sorted(t.submaps, reverse=True):
                    last = self._tried.get((tid, sid, o))
                    if (tid, sid, o) in self._matched or (last is not None and not _grew(last, n)):
                        done += 1
                    else:
                        todo.append(sid)
                for i, sid in enumerate(todo):
                    pri = self._similarity(tid, o) / (1.0 + done + i)
                    ranked.append((-pri, len(ranked), tid, sid, o))
        out = [(tid, sid, o) for _, _, tid, sid, o in sorted(ranked)]
        self._due_cache = (self._gen, out)
        return out

    def _descriptors_of(self, tid: str) -> NDArray[np.uint8]:
        """The ORB descriptors of the trajectory's submaps (each submap's computed once)."""
        t = self._tracks[tid]
        got = self._descriptors.get(tid)
        if got is None or got[0] != len(t.submaps):
            parts = [self._submap_descriptors(tid, s) for s in sorted(t.submaps)]
            got = (len(t.submaps), np.concatenate(parts) if parts else np.zeros((0, 32), np.uint8))
            self._descriptors[tid] = got
        return got[1]

    def _submap_descriptors(self, tid: str, sid: int) -> NDArray[np.uint8]:
        key = (tid, sid)
        d = self._sub_desc.get(key)
        if d is None:
            pm = self._prepared_submap(tid, sid)
            d = orb_features(pm, SIMILARITY_LEVEL, self.merge_config).descriptors
            self._sub_desc[key] = d
        return d

    def _similarity(self, tid: str, other: str) -> float:
        return self._similarities(tid).get(other, 0.0)

    def _similarities(self, tid: str) -> dict[str, float]:
        """:meth:`_scores`, looked up once per change of the graph."""
        got = self._sim_memo.get(tid)
        if got is None or got[0] != self._gen:
            got = (self._gen, self._scores(tid))
            self._sim_memo[tid] = got
        return got[1]

    def _scores(self, tid: str) -> dict[str, float]:
        """For each other trajectory, the share of ``tid``'s submap descriptors that have a
        near twin (Hamming distance at most :data:`DESCRIPTOR_MATCH`) among its submaps'
        (one brute-force match against all of them, the nearest few kept): only an order
        for the searches (what places a robot is verified matches, never this).
        Recomputed when ``tid`` grew (:func:`_grew`) or the others grew by
        :data:`GROWTH`, one trajectory's per :meth:`_due` (a fleet arriving at once
        would otherwise recompute them all in one unit of work, past the worker's slice:
        the global map waits for it); the others keep their last scores until then."""
        mine = len(self._tracks[tid].submaps)
        others = [o for o, t in self._tracks.items() if o != tid and t.submaps]
        total = sum(len(self._tracks[o].submaps) for o in others)
        got = self._similar.get(tid)
        if got is not None and not _grew(got[0], mine) and total < got[1] * GROWTH:
            return got[2]
        if got is not None and self._rescores <= 0:
            return got[2]  # one brute-force match per unit of work: the rest wait their turn
        self._rescores -= 1
        da = self._descriptors_of(tid)
        parts = [self._descriptors_of(o) for o in others]
        scores: dict[str, float] = {}
        if len(da) and sum(len(p) for p in parts) >= SHORTLIST + 1:
            owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(parts)])
            found = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(
                da, np.concatenate(parts), k=SHORTLIST + 1
            )
            counts = np.zeros(len(others))
            for ms in found:
                near = {int(owner[m.trainIdx]) for m in ms if m.distance <= DESCRIPTOR_MATCH}
                for i in near:
                    counts[i] += 1
            scores = {o: float(counts[i]) / len(da) for i, o in enumerate(others)}
        self._similar[tid] = (mine, total, scores)
        return scores

    def _match(self, tid: str, sid: int, only: str = "") -> set[tuple[str, str]]:
        t = self._tracks[tid]
        b, ids = t.trajectory()
        k = ids.index(sid)
        touched: set[tuple[str, str]] = set()
        others = [only] if only else self._others(tid, sid)
        for other in others:
            if other not in self._tracks or (tid, sid, other) in self._matched:
                continue
            groups: list[tuple[int, ...]] = [(k,)]
            if k >= 2 and not all((tid, ids[j], other) in self._matched for j in (k - 2, k - 1)):
                groups.append((k - 2, k - 1, k))
            for g in groups:
                m = self._match_group(other, tid, b, ids, g)
                if m is None:
                    continue
                if len(g) == 1:
                    self._matched.add((tid, sid, other))
                touched.add(self._add_match(m))
                if len(g) == 1:
                    break  # a group is for submaps too small to match alone
        return touched

    def _match_group(
        self,
        other: str,
        tid: str,
        b: Trajectory,
        ids: list[int],
        group: tuple[int, ...],
        pred: tuple[Rigid2, list[int]] | None = None,
    ) -> Match | None:
        """Where both places are known, refine the prediction on ``other``'s submaps
        nearest it; else search the group in ``other``'s whole map (ORB), then refine it on
        the single submaps of ``other`` nearest the hit: a constraint is between two
        submaps, and where the other map is bent its rendered map holds two versions of a
        wall, only one of which belongs to the submap the constraint names. ``pred``: the
        group's middle submap's frame -> ``other``'s map frame and ``other``'s submaps
        nearest it, when the caller knows them."""
        self.match_calls += 1
        a, aids = self._tracks[other].trajectory()
        mid = group[len(group) // 2]
        pred = pred or self._predict(other, tid, ids[mid])
        if pred is not None:
            t, near = pred  # submap mid's frame -> other's map frame; other's nearest
        else:
            c = match_group(a, self._prepared(other), b, group, self.merge_config, fallback=False)
            if c is None:
                return None
            t = c.implied @ b.submaps[mid].pose
            near = [j for j in (c.ia - 1, c.ia, c.ia + 1) if 0 <= j < len(a.submaps)]
        cfg = self.merge_config
        # the mid submap alone first (a group rendered across a bend of b's map is
        # biased), the whole group where the mid submap alone does not verify
        tries = [self._prepared_submap(tid, ids[mid])]
        if len(group) > 1:
            res = a.submaps[0].grid.resolution
            subs = [b.submaps[j] for j in group]
            g = render(subs, [s.pose for s in subs], res, b.submaps[mid].pose.inverse())
            tries.append(prepare(g, res, cfg))
        for pg in tries:
            best: tuple[float, int, Rigid2] | None = None
            for j in near:
                ps = self._prepared_submap(other, aids[j])
                guess = a.submaps[j].pose.inverse() @ t  # mid's frame -> submap j's frame
                hyp = Hypothesis(to_pixels(ps, pg, guess), cfg.guess_factor, math.inf, "guess")
                for e in evaluate(ps, pg, [hyp], cfg)[:1]:
                    ev = e.verification.evidence(cfg)
                    if not e.verification.passes(cfg) or (best is not None and ev <= best[0]):
                        continue
                    if shared(b.submaps[mid], a.submaps[j], e.transform) < MIN_SHARED:
                        continue  # a sliver: see MIN_SHARED
                    best = (ev, j, e.transform)
            if best is not None:
                ev, j, z = best  # submap mid in submap j's frame
                return Match(other, aids[j], tid, ids[mid], z, ev)
        return None

    def _predict(self, other: str, tid: str, sid: int) -> tuple[Rigid2, list[int]] | None:
        """Both trajectories placed (by the graph or the whole-map hint): submap ``sid``'s
        frame -> ``other``'s map frame as their fleet poses put it, and the indices of
        ``other``'s three submaps nearest it."""
        wo, wt = self._where(other), self._where(tid)
        if wo is None or wt is None:
            return None
        sub = self._tracks[tid].submaps[sid]
        fleet = self._poses.get((tid, sid)) or wt @ sub.pose
        a, aids = self._tracks[other].trajectory()
        # other's own frame through its local correction near there (its nearest submap)
        cx, cy = (fleet @ sub.pose.inverse()).apply(np.array([sub.centre()]))[0]
        best = None
        for j, s in enumerate(a.submaps):
            pj = self._poses.get((other, aids[j])) or wo @ s.pose
            ox, oy = (pj @ s.pose.inverse()).apply(np.array([s.centre()]))[0]
            d = (ox - cx) ** 2 + (oy - cy) ** 2
            if best is None or d < best[0]:
                best = (d, j, pj @ s.pose.inverse())
        assert best is not None
        corr = best[2]  # other's map frame -> fleet frame, near there
        t = corr.inverse() @ fleet
        mx, my = (t @ sub.pose.inverse()).apply(np.array([sub.centre()]))[0]
        cs = [a.submaps[j].centre() for j in range(len(a.submaps))]
        order = sorted(range(len(cs)), key=lambda j: (cs[j][0] - mx) ** 2 + (cs[j][1] - my) ** 2)
        return t, order[:3]

    def _prepared_submap(self, tid: str, sid: int) -> PreparedMap:
        key = (tid, sid)
        p = self._single.get(key)
        if p is None:
            g = self._tracks[tid].submaps[sid].grid
            p = prepare(g, g.resolution, self.merge_config)
            self._single.put(key, p)
        return p

    @property
    def grids_held(self) -> int:
        """Prepared grids held (single submaps' and whole maps'), at most
        :data:`SUBMAP_GRIDS_KEPT` + :data:`WHOLE_GRIDS_KEPT`."""
        return len(self._single) + len(self._rendered)

    def _add_match(self, m: Match) -> tuple[str, str]:
        order = list(self._tracks)
        if order.index(m.a) > order.index(m.b):
            m = Match(m.b, m.sb, m.a, m.sa, m.z.inverse(), m.evidence)
        key = (m.a, m.b)
        v = self._matches.setdefault(key, [])
        v.append(m)
        v.sort(key=lambda x: -x.evidence)
        del v[MAX_CANDIDATES:]
        return key

    def _prepared(self, tid: str) -> PreparedMap:
        t = self._tracks[tid]
        got = self._rendered.get(tid)
        if got is None or got[0] != t.version:
            g = self.own_map(tid)
            got = (t.version, prepare(g, g.resolution, self.merge_config))
            self._rendered.put(tid, got)
        return got[1]

    def own_map(self, tid: str) -> GridMap:
        """The trajectory's submaps rendered at its robot's own poses, in its map frame
        (cached per version)."""
        t = self._tracks[tid]
        got = self._own.get(tid)
        if got is None or got[0] != t.version:
            traj, _ = t.trajectory()
            res = traj.submaps[0].grid.resolution
            got = (t.version, render(list(traj.submaps), traj.poses, res))
            self._own[tid] = got
        return got[1]

    def version(self, tid: str) -> int:
        t = self._tracks.get(tid)
        return t.version if t is not None else -1

    def _constraints(self, key: tuple[str, str], ms: list[Match]) -> list[Constraint]:
        """The matches as :class:`Constraint` s on the robots' current own poses."""
        ta, tb = self._tracks[key[0]], self._tracks[key[1]]
        _, aids = ta.trajectory()
        _, bids = tb.trajectory()
        ia, ib = {s: i for i, s in enumerate(aids)}, {s: i for i, s in enumerate(bids)}
        out = []
        for m in ms:
            sa, sb = ta.submaps[m.sa], tb.submaps[m.sb]
            implied = sa.pose @ m.z @ sb.pose.inverse()
            out.append(
                Constraint(
                    m.a,
                    ia[m.sa],
                    m.b,
                    ib[m.sb],
                    m.z,
                    implied,
                    sb.centre(),
                    m.evidence,
                    (ib[m.sb],),
                    sb.radius(),
                )
            )
        return out

    def _consistent(self, key: tuple[str, str]) -> list[Match]:
        ms = self._matches.get(key, [])
        if not ms:
            return []
        a, _ = self._tracks[key[0]].trajectory()
        cons = self._constraints(key, ms)
        kept = consistent_set(cons, a, self.config)
        ids = {id(c) for c in kept}
        acc = [m for m, c in zip(ms, cons, strict=True) if id(c) in ids]
        if kept and places(kept) < self.config.min_places and self._contradiction(key, kept, acc):
            return []
        return sorted(acc, key=lambda m: (m.sa, m.sb, -m.evidence))

    def _contradiction(self, key: tuple[str, str], kept: list[Constraint], ms: list[Match]) -> str:
        """:func:`contradiction` of a one-place set (B's other submaps over A's map), kept
        until the matches or either trajectory change."""
        ta, tb = self._tracks[key[0]], self._tracks[key[1]]
        got = self._confirmed.get(key)
        mine = frozenset(ms)
        if got is not None and got[:3] == (mine, ta.version, tb.version):
            return got[3]
        b, ids = tb.trajectory()
        why = contradiction(
            kept,
            self._prepared(key[0]),
            b,
            lambda k: self._prepared_submap(key[1], ids[k]),
            self.merge_config,
        )
        self._confirmed[key] = (mine, ta.version, tb.version, why)
        return why

    def _usable(self) -> dict[tuple[str, str], list[Match]]:
        """The accepted sets, less those of a trajectory whose map did not verify on
        exactly its current accepted matches."""
        mine: dict[str, set[Match]] = {}
        for key, v in self._accepted.items():
            for t in key:
                mine.setdefault(t, set()).update(v)
        out = {}
        for key, v in self._accepted.items():
            if not v:
                continue
            refused = [(self._refused.get(t), t) for t in key]
            if any(r is not None and r[0] == frozenset(mine[t]) for r, t in refused):
                continue
            out[key] = v
        return out

    def _connected(self, acc: dict[tuple[str, str], list[Match]]) -> dict[str, Rigid2]:
        """Trajectories connected to the reference: each one's map frame -> fleet frame,
        from the last solution or the strongest accepted match."""
        ref = self.reference
        if ref is None or ref not in self._tracks:
            return {}
        frame: dict[str, Rigid2] = {ref: Rigid2()}
        changed = True
        while changed:
            changed = False
            for (a, b), v in acc.items():
                for x, y in ((a, b), (b, a)):
                    if x in frame and y not in frame:
                        frame[y] = self._frame_of(y, frame[x], x, v)
                        changed = True
        return frame

    def _frame_of(self, y: str, fx: Rigid2, x: str, v: list[Match]) -> Rigid2:
        last = self._fit(y)
        if last is not None:
            return last
        m = max(v, key=lambda m: m.evidence)
        ta, tb = self._tracks[m.a], self._tracks[m.b]
        implied = ta.submaps[m.sa].pose @ m.z @ tb.submaps[m.sb].pose.inverse()  # b -> a
        return fx @ (implied if y == m.b else implied.inverse())

    def _fit(self, tid: str) -> Rigid2 | None:
        t = self._tracks[tid]
        have = [s for s in sorted(t.submaps) if (tid, s) in self._poses]
        if not have:
            return None
        if len(have) == 1:
            s = have[0]
            return self._poses[(tid, s)] @ t.submaps[s].pose.inverse()
        local = np.array([[t.submaps[s].pose.x, t.submaps[s].pose.y] for s in have])
        fleet = np.array([[self._poses[(tid, s)].x, self._poses[(tid, s)].y] for s in have])
        return rigid_fit(local, fleet)

    def _extend(self, tid: str, sid: int) -> None:
        """Place a placed trajectory's new submap through its link to its predecessor."""
        t = self._tracks[tid]
        prev = [s for s in sorted(t.submaps) if s < sid and (tid, s) in self._poses]
        if prev:
            p = prev[-1]
            rel = t.submaps[p].pose.inverse() @ t.submaps[sid].pose
            self._poses[(tid, sid)] = self._poses[(tid, p)] @ rel
        else:
            fit = self._fit(tid)
            if fit is not None:
                self._poses[(tid, sid)] = fit @ t.submaps[sid].pose

    def _solve(self) -> None:
        self._needs_solve = False
        while True:
            acc = self._usable()
            frame = self._connected(acc)
            # the reference first: node 0, its first submap, is the solver's gauge and stays
            # at its own pose, so the fleet frame never moves
            tids = sorted(frame, key=lambda t: t != self.reference)
            nodes = [(tid, s) for tid in tids for s in sorted(self._tracks[tid].submaps)]
            if not nodes:
                self._placed, self._published = set(), set()
                return
            index = {n: i for i, n in enumerate(nodes)}
            x0: list[tuple[float, float, float]] = []
            for tid, s in nodes:
                own = self._tracks[tid].submaps[s].pose
                p = self._poses.get((tid, s))
                x0.append((own if not x0 else p or frame[tid] @ own).pose)
            edges = self._edges(index, acc, set(frame))
            x = least_squares(np.array(x0, dtype=np.float64), edges, self.config.max_iterations)
            self.solves += 1
            newly = set(frame) - self._placed
            self._poses = {n: Rigid2(*map(float, x[i])) for n, i in index.items()}
            self._placed = set(frame)
            bad = self._check(newly, acc)
            if not bad:
                for tid in sorted(newly):
                    self._known_now(tid)
                self._publish(acc)
                self._gen += 1
                return
            for tid, (v, why) in bad.items():
                self._refused[tid] = (v, why)
                self._poses = {k: p for k, p in self._poses.items() if k[0] != tid}

    def _publish(self, acc: dict[tuple[str, str], list[Match]]) -> None:
        """Which placed trajectories are given out (:meth:`placements`): those tied to the
        reference by a path of accepted sets each of at least ``strong_places`` places
        (:func:`places`), except that its last set may be any accepted one. A group of
        robots matched to each other while unplaced is solved as soon as one of them
        meets a placed robot, but a chain of sets of two or three matches each adds up
        their errors (0.1 m at its first robot, metres twenty robots on): its members are
        placed in the graph (their submaps are then matched where they lie, which brings
        more constraints) and given out only as the sets tying them grow. Once given out,
        a trajectory stays given out while it stays placed."""
        ref = self.reference
        if ref is None or ref not in self._placed:
            self._published = set()
            return
        strong = [
            k
            for k, v in acc.items()
            if set(k) <= self._placed
            and places(self._constraints(k, v)) >= self.config.strong_places
        ]
        held = {ref}
        grew = True
        while grew:
            grew = False
            for a, b in strong:
                if (a in held) != (b in held):
                    held |= {a, b}
                    grew = True
        tied = {x for k in acc if set(k) <= self._placed and set(k) & held for x in k}
        self._published = (self._published & self._placed) | held | tied

    def published(self) -> set[str]:
        """The placed trajectories given out (see :meth:`_publish`)."""
        return set(self._published)

    def _edges(
        self,
        index: dict[tuple[str, int], int],
        acc: dict[tuple[str, str], list[Match]],
        placed: set[str],
    ) -> list[GraphEdge]:
        edges: list[GraphEdge] = []  # node 0 (the reference's first submap) is the gauge
        for tid in placed:
            traj, ids = self._tracks[tid].trajectory()
            for k in traj.links:
                w = np.array([1 / k.sigma_xy, 1 / k.sigma_xy, 1 / k.sigma_theta])
                edges.append(GraphEdge(index[(tid, ids[k.i])], index[(tid, ids[k.j])], k.z, w))
        c = self.config
        w = np.array([1 / c.sigma_xy, 1 / c.sigma_xy, 1 / c.sigma_theta])
        for (a, b), v in acc.items():
            if a in placed and b in placed:
                for m in v:
                    edges.append(GraphEdge(index[(a, m.sa)], index[(b, m.sb)], m.z, w, robust=True))
        return edges

    def _check(
        self, newly: set[str], acc: dict[tuple[str, str], list[Match]]
    ) -> dict[str, tuple[frozenset[Match], str]]:
        """Newly placed trajectories whose optimized map does not verify against the maps
        of the trajectories they were matched to (both at their fleet-frame poses)."""
        bad: dict[str, tuple[frozenset[Match], str]] = {}
        cfg = self.merge_config
        for tid in sorted(newly - {self.reference}):
            keys = [k for k in acc if tid in k]
            partners = sorted({x for k in keys for x in k if x != tid and x in self._placed})
            if not partners:
                continue
            pa = self._render_fleet(partners)
            pb = self._render_fleet([tid])
            v = verify(pa, pb, to_pixels(pa, pb, Rigid2()), cfg)
            if not v.passes(cfg):
                used = frozenset(m for k, ms in self._accepted.items() if tid in k for m in ms)
                why = "; ".join(v.reasons(cfg))
                bad[tid] = (used, f"the optimized map does not verify ({why})")
        return bad

    def _render_fleet(self, tids: list[str]) -> PreparedMap:
        subs, poses = [], []
        for tid in tids:
            t = self._tracks[tid]
            for s in sorted(t.submaps):
                if (tid, s) in self._poses:
                    subs.append(t.submaps[s])
                    poses.append(self._poses[(tid, s)])
        res = subs[0].grid.resolution
        return prepare(render(subs, poses, res), res, self.merge_config)

    def _fleet_box(self, tid: str, sids: list[int] | None) -> tuple[float, ...] | None:
        """Bounding box (x0, y0, x1, y1) in the fleet frame of the trajectory's submaps
        (or of ``sids``), each at its solved pose or, unsolved, through the rigid fit."""
        t = self._tracks[tid]
        fit = self._where(tid)
        pts = []
        for s in sids if sids is not None else sorted(t.submaps):
            sub = t.submaps[s]
            p = self._poses.get((tid, s))
            if p is None:
                if fit is None:
                    continue
                p = fit @ sub.pose
            pts.append(_corners(sub.grid, p))
        if not pts:
            return None
        allp = np.concatenate(pts)
        return (*allp.min(axis=0), *allp.max(axis=0))

    # -- outputs -----------------------------------------------------------------------
    def placements(self) -> dict[str, LivePlacement]:
        out: dict[str, LivePlacement] = {}
        usable = self._usable()
        for tid, t in self._tracks.items():
            ncand = sum(len(v) for k, v in self._matches.items() if tid in k)
            ncons = sum(len(v) for k, v in usable.items() if tid in k)
            if tid not in self._published or tid not in self._placed:
                refused = self._refused.get(tid)
                declined = [c[3] for k, c in self._confirmed.items() if tid in k and c[3]]
                why = (
                    refused[1]
                    if refused is not None
                    else f"placed in the graph, not given out yet: tied to the reference only"
                    f" through a chain of accepted sets of fewer than"
                    f" {self.config.strong_places} places"
                    if tid in self._placed
                    else "; ".join(declined)
                    if declined
                    else f"{ncand} verified matches, no {self.config.min_inliers} of them"
                    " consistent and of distinct submaps"
                    if ncand
                    else "no submap matched a placed map yet"
                )
                out[tid] = LivePlacement(tid, False, candidates=ncand, reason=why)
                continue
            poses = {s: self._poses[(tid, s)] for s in sorted(t.submaps) if (tid, s) in self._poses}
            out[tid] = LivePlacement(tid, True, self._fit(tid), poses, ncons, ncand)
        return out

    def accepted(self) -> dict[tuple[str, str], list[Match]]:
        return {k: list(v) for k, v in self._usable().items()}

    # -- persistence -------------------------------------------------------------------
    def state(self) -> FleetGraphState:
        """Everything but the submaps' grids (the caller keeps those)."""
        return FleetGraphState(
            reference=self.reference,
            trajectories={
                tid: {s: sub.pose for s, sub in t.submaps.items()}
                for tid, t in self._tracks.items()
            },
            matched=frozenset(self._matched),
            matches=tuple(m for v in self._matches.values() for m in v),
            accepted=tuple(m for v in self._accepted.values() for m in v),
            poses=dict(self._poses),
            placed=frozenset(self._placed),
            queue=tuple(self._queue),
            hints=dict(self._hints),
        )

    def load_state(self, state: FleetGraphState, grids: dict[tuple[str, int], GridMap]) -> None:
        """Restore :meth:`state` with the submaps' grids (ValueError naming a submap
        without its grid)."""
        tracks: dict[str, _Track] = {}
        for tid, subs in state.trajectories.items():
            track = _Track(tid)
            for sid, pose in subs.items():
                g = grids.get((tid, sid))
                if g is None:
                    raise ValueError(f"graph state: trajectories.{tid}: no grid for submap {sid}")
                track.submaps[sid] = Submap(g, pose)
            track.version = 1
            tracks[tid] = track
        if state.reference is not None:
            self.reference = state.reference
        self._tracks.update(tracks)
        for m in state.matches:
            self._matches.setdefault((m.a, m.b), []).append(m)
        for m in state.accepted:
            self._accepted.setdefault((m.a, m.b), []).append(m)
        self._matched = set(state.matched)
        self._poses = dict(state.poses)
        self._placed = set(state.placed)
        self._queue = deque(q for q in state.queue if q[1] != WHOLE)
        self._hints = dict(state.hints)
        self._needs_solve = True


class _Lru(Generic[K, V]):
    """A mapping of at most ``size`` entries; a :meth:`get` hit becomes the newest, a
    :meth:`put` beyond the size drops the least recently used."""

    def __init__(self, size: int, items: OrderedDict[K, V] | None = None) -> None:
        self.size = size
        self._d: OrderedDict[K, V] = items if items is not None else OrderedDict()

    def __len__(self) -> int:
        return len(self._d)

    def get(self, key: K) -> V | None:
        v = self._d.get(key)
        if v is not None:
            self._d.move_to_end(key)
        return v

    def put(self, key: K, value: V) -> None:
        self._d[key] = value
        self._d.move_to_end(key)
        while len(self._d) > self.size:
            self._d.popitem(last=False)

    def clear(self) -> None:
        self._d.clear()

    def renamed(self, rn: Callable[[K], K]) -> _Lru[K, V]:
        return _Lru(self.size, OrderedDict((rn(k), v) for k, v in self._d.items()))


def _corners(g: GridMap, pose: Rigid2) -> F64:
    h, w = g.shape
    px = np.array([[-0.5, -0.5, 1], [w - 0.5, -0.5, 1], [-0.5, h - 0.5, 1], [w - 0.5, h - 0.5, 1]])
    return np.asarray((pose.matrix() @ g.pixel_to_map() @ px.T).T[:, :2], dtype=np.float64)


def _grew(before: int, now: int) -> bool:
    """Has a map of ``before`` submaps grown enough to be searched again at ``now``?"""
    return now >= before * GROWTH or now >= before + GROWTH_SUBMAPS


def _overlap(a: tuple[float, ...], b: tuple[float, ...], margin: float) -> bool:
    return not (
        a[2] + margin < b[0] or b[2] + margin < a[0] or a[3] + margin < b[1] or b[3] + margin < a[1]
    )
