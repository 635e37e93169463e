"""merge-server: subscribes to every robot, merges their maps, publishes one global map.

The loop (one thread) handles presence, map updates, snapshot fetches, poses, queries and
publishing; the merge engine runs on its own thread (:mod:`merge_server.merger`); global map
updates go out from a publisher thread (congestion control BLOCK must never stall the loop);
state is saved atomically from a saver thread.
"""

from __future__ import annotations

import logging
import math
import secrets
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from merge_server import __version__
from merge_server.config import ServerConfig
from merge_server.convert import from_occupancy, to_occupancy
from merge_server.exploring import ExploreCoordinator, RobotPlace
from merge_server.fleet import FleetState
from merge_server.merger import (
    GRAPH_METHOD,
    MergeJob,
    MergeResult,
    MergeWorker,
    SubmapPlacement,
)
from merge_server.merging.engine import RETIRED_SEP, EngineState, MergeEngine, Placement
from merge_server.merging.gridmap import GridMap
from merge_server.merging.live_graph import FleetGraphState
from merge_server.merging.se2 import Rigid2
from merge_server.render import render_paths
from merge_server.state import FleetSnapshot, RobotMap, load_fleet_state, save_fleet_state
from merge_server.submaps import SubmapStreams
from merge_server.transport import ServerTransport
from protocol import se2
from protocol.daemon import Mailbox, Pacer
from protocol.gridcodec import MapStreamEncoder, encode_snapshot
from protocol.keys import Keys
from protocol.mapfile import write_map, write_png
from protocol.messages import (
    FleetSubmaps,
    MapDelta,
    MapSnapshot,
    Pose,
    RobotEntry,
    ServerStatus,
    Submap,
    SubmapGraph,
    SubmapPose,
    Transform,
)
from protocol.systemd import Notifier

__all__ = ["MergeServer"]

log = logging.getLogger(__name__)


@dataclass
class _Track:
    """A robot's recent trajectory in the fleet frame (decimated), for the map picture."""

    points: list[tuple[float, float]] = field(default_factory=list)

    def add(self, x: float, y: float, min_step: float = 0.1) -> None:
        if not self.points or math.dist(self.points[-1], (x, y)) >= min_step:
            self.points.append((x, y))
            if len(self.points) > 20000:
                del self.points[::2]


def to_fleet(tf: Rigid2, pose: Pose) -> Pose:
    """A robot's pose in its own map frame -> the fleet frame (covariance rotated)."""
    x, y, th = se2.compose(tf.pose, (pose.x, pose.y, pose.theta))
    c, s = math.cos(tf.theta), math.sin(tf.theta)
    cov = np.asarray(pose.covariance, dtype=np.float64).reshape(3, 3)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    cov_f = rot @ cov @ rot.T
    return Pose(
        robot_id=pose.robot_id,
        stamp=pose.stamp,
        x=x,
        y=y,
        theta=th,
        covariance=tuple(float(v) for v in cov_f.ravel()),
        frame="fleet",
        seq=pose.seq,
    )


class MergeServer:
    def __init__(
        self,
        cfg: ServerConfig,
        transport: ServerTransport,
        notifier: Notifier | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        stop: threading.Event | None = None,
    ) -> None:
        self.cfg = cfg
        self.transport = transport
        self.notifier = notifier or Notifier({})
        self.clock = clock
        self.wall = wall
        self.keys = Keys(cfg.server.prefix)
        m = cfg.merging
        self.fleet = FleetState(snapshot_retry_s=m.snapshot_retry_s)
        engine = MergeEngine(m.engine, reference=cfg.server.reference or None)
        for rid, (x, y, th) in m.initial_poses.items():
            engine.set_initial_pose(rid, Rigid2(x, y, th))
        self.worker = MergeWorker(engine)
        self.placements: dict[str, Placement] = {}
        self.submaps = SubmapStreams(retry_s=m.snapshot_retry_s)
        self.submap_placements: dict[str, SubmapPlacement] = {}
        self._graph_state: tuple[FleetGraphState, dict[tuple[str, int], GridMap]] | None = None
        self._retired: dict[str, RobotMap] = {}  # robot@map_id -> the map it left behind
        self._resumed: set[str] = set()  # robots from the saved state, not back yet
        self.global_enc = MapStreamEncoder(
            "global",
            secrets.token_hex(8),
            compression=cfg.publish.compression,
            level=cfg.publish.level,
        )
        self._global_snapshot: tuple[int, bytes] | None = None
        self._publish: Mailbox[MapDelta | MapSnapshot] = Mailbox()
        self._save: Mailbox[FleetSnapshot] = Mailbox()
        self._engine_state: EngineState | None = None
        self.tracks: dict[str, _Track] = {}
        self.latency_ms: deque[float] = deque(maxlen=200)
        self.timings: dict[str, float] = {}
        self.counters: dict[str, int] = {}
        self._t0 = clock()
        self._last_merge = -math.inf
        self._estimating_since: float | None = None  # the job in the worker estimates
        self._next_estimate = -math.inf  # no estimating job before this (estimate_share)
        self._last_save = clock()
        self._last_status = -math.inf
        self._last_transforms = -math.inf
        self._graph_counters: dict[str, int] = {}
        self._first_submap: dict[str, tuple[str, float]] = {}  # robot -> (map id, when)
        self._graph_pending = 0
        self._all_placed_at: float | None = None
        e = cfg.explore
        self.explore = ExploreCoordinator(
            e.period_s,
            sensor_range=e.sensor_range,
            cost_weight=e.cost_weight,
            discount_radius=e.discount_radius,
            foreign_cost=e.foreign_cost,
            min_gain=e.min_gain,
        )
        self.stop_event = stop or threading.Event()
        self._threads: list[threading.Thread] = []

    # --- life -----------------------------------------------------------------------------

    @property
    def state_path(self) -> Path:
        return Path(self.cfg.server.state_dir) / "merge-server.state"

    def restore(self) -> str:
        """Load the saved fleet state (if any) so the same global map is served at once."""
        restored, message = load_fleet_state(self.state_path)
        if restored is None:
            self.counters.update(restored_robot_maps=0, restored_placements=0)
            return f"{message}: starting empty, no robot map or placement restored"
        engine = self.worker.engine
        try:
            engine.load_state(restored.engine)
        except ValueError as e:
            self.counters.update(restored_robot_maps=0, restored_placements=0)
            return f"{message}; merge state ignored, no placement restored: {e}"
        for node, m in restored.retired.items():
            try:
                engine.add_retired(node, from_occupancy(m.grid))
            except ValueError as e:
                log.warning("retired map %s not restored: %s", node, e)
                continue
            self._retired[node] = m
        for rid, m in restored.robots.items():
            rec = self.fleet.robot(rid)
            snap = encode_snapshot(m.grid, source=rid, map_id=m.map_id, seq=m.seq, stamp=0.0)
            self.fleet.on_snapshot(rid, snap, self.clock())
            rec.needs_snapshot = True  # refresh when it comes back
            if rec.grid is not None:
                engine.update(rid, from_occupancy(rec.grid), map_id=m.map_id)
                self.fleet.mark_merged(rec)
        # a placement is for the map it was made for (files from before map ids: the
        # restored map's); the retired maps' are the engine's
        self.placements = {
            rid: p
            if p.map_id or rid not in restored.robots
            else replace(p, map_id=restored.robots[rid].map_id)
            for rid, p in restored.placements.items()
            if RETIRED_SEP not in rid
        }
        n_placed = sum(1 for rid in self.placements if self._transform_for(rid) is not None)
        self.counters.update(restored_robot_maps=len(restored.robots), restored_placements=n_placed)
        message = (
            f"{message}: restored {len(restored.robots)} robot maps, {n_placed} placements"
            f" and {len(self._retired)} retired maps"
        )
        self._resumed = set(restored.robots)
        if restored.graph is not None:
            try:
                self.worker.load_graph(restored.graph, restored.graph_grids)
            except ValueError as e:
                log.warning("fleet graph not restored (its robots start over): %s", e)
            else:
                g = self.worker.graph
                for rid, mid in self.worker.graph_map_ids().items():
                    if g.has(rid):
                        subs = {s: g.submap(rid, s) for s in g.submap_ids(rid)}
                        self.submaps.restore(rid, mid, subs)
                # the submaps' fleet poses at once (the served global map stays the saved
                # one until the robots' maps change)
                r = self.worker.run_once(MergeJob({}, {}, graph_budget=0))
                self.submap_placements = r.submaps
                self._graph_state = (r.graph_state, dict(r.graph_grids))
                n = len(g.trajectories)
                message += f", {n} fleet-graph trajectories"
        if restored.global_grid is not None:
            self.global_enc = MapStreamEncoder(
                "global",
                restored.global_map_id,
                compression=self.cfg.publish.compression,
                level=self.cfg.publish.level,
                seq=restored.global_seq,
                last=restored.global_grid,
            )
            self._publish.put(self.global_enc.snapshot(self.wall()))
        return message

    def start_threads(self) -> None:
        self.worker.start()
        for name, target in (
            ("global-map-publisher", self._publisher),
            ("state-saver", self._saver),
        ):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def shutdown(self) -> None:
        """Save state and write the global map; called once the loop ended."""
        self.stop_event.set()
        self.worker.stop()
        try:
            self._save_now()
        except OSError as e:
            log.error("could not save state on shutdown: %s", e)
        else:
            log.info("state saved: %s", self.state_path)
        try:
            self.write_global_map()
        except OSError as e:
            log.error("could not write the global map on shutdown: %s", e)
        for t in self._threads:
            t.join(2.0)

    def run(self) -> None:
        pacer = Pacer(1.0 / self.cfg.server.loop_hz, clock=self.clock)
        while pacer.wait(self.stop_event):
            self.tick()
            self.notifier.keepalive(self.clock())
        self.counters["loop_lagged"] = pacer.lagged

    # --- one loop iteration ---------------------------------------------------------------

    def tick(self) -> None:
        now, wall = self.clock(), self.wall()
        t = self.transport
        for p in t.presence():
            if p.alive:
                was = self.fleet.robots.get(p.robot_id)
                came = was is None or not was.alive  # (on_alive marks the record alive)
                self.fleet.on_alive(p.robot_id, now)
                if came:
                    self.submaps.on_alive(p.robot_id)  # what it finished meanwhile
                if p.robot_id in self._resumed:
                    self._resumed.discard(p.robot_id)
                    pl = self.placements.get(p.robot_id)
                    log.info(
                        "robot %s is back (its map from the saved state, %s)",
                        p.robot_id,
                        "placed" if pl is not None and pl.placed else "not placed yet",
                    )
                elif was is None or not was.alive:
                    log.info("robot %s is up", p.robot_id)
                if was is None and self.cfg.explore.autostart:
                    self.explore.order("start", [p.robot_id])
            else:
                self.fleet.on_gone(p.robot_id, now)
                log.info("robot %s went away (kept, marked stale)", p.robot_id)
        map_ids = {rid: rec.receiver.map_id for rid, rec in self.fleet.robots.items()}
        for u in t.map_updates():
            if isinstance(u.msg, MapDelta):
                self.fleet.on_delta(u.robot_id, u.msg, now)
            else:
                self.fleet.on_snapshot(u.robot_id, u.msg, now)
        for rid in self.fleet.snapshot_requests(now):
            t.fetch_snapshot(rid)
        for rid, snap in t.snapshots():
            if snap is not None:
                self.fleet.on_snapshot(rid, snap, now)
        new_maps = [
            (rid, old, rec.receiver.map_id)
            for rid, rec in self.fleet.robots.items()
            if (old := map_ids.get(rid)) is not None and rec.receiver.map_id != old
        ]
        for rid, old, new in new_maps:
            log.info(
                "robot %s started a new map %s (was %s): unplaced until placed on its own"
                " evidence; its old map stays where it was",
                rid,
                new,
                old,
            )
        if new_maps:
            self.counters["new_maps"] = self.counters.get("new_maps", 0) + len(new_maps)
            self._publish_transforms(wall)  # viewers hear at once that it is unplaced
        self._submap_news(now)
        for rid, pose in t.poses().items():
            rec = self.fleet.robot(rid)
            rec.pose = pose
            rec.last_seen = now
            tf = self._pose_transform(rid, pose)
            if tf is not None and not rec.needs_snapshot:  # the pose's map is the known one
                fp = to_fleet(tf, pose)
                t.publish_pose(fp)
                self.tracks.setdefault(rid, _Track()).add(fp.x, fp.y)
        result = self.worker.result()
        if result is not None:
            self._on_result(result, now, wall)
        self._schedule_merge(now)
        for q in t.pending_map_queries():
            t.answer_map_query(q, self._global_snapshot_bytes(wall))
        for verb, q, body in t.pending_commands():
            if verb == "explore":
                ok, fields = self._explore_command(body)
                t.answer_command(q, ok, **fields)
                continue
            try:
                files = self.write_global_map()
            except OSError as e:
                t.answer_command(q, False, message=str(e))
            else:
                t.answer_command(
                    q,
                    bool(files),
                    files=[str(f) for f in files],
                    message="" if files else "no global map yet",
                )
        if self.explore.due(now) and (self.explore.exploring or self.explore.homing):
            self._explore_round(now, wall)
        if now - self._last_transforms >= 1.0 / self.cfg.publish.transform_hz:
            self._last_transforms = now
            self._publish_transforms(wall)
            self._publish_submaps(wall)
        if now - self._last_status >= 1.0 / self.cfg.publish.status_hz:
            self._last_status = now
            t.publish_status(self.status(now, wall))
        if now - self._last_save >= self.cfg.server.save_interval_s:
            self._last_save = now
            self._save.put(self._state_snapshot())

    def _submap_news(self, now: float) -> None:
        """Submaps and graph summaries from the streams and from the queryables."""
        t = self.transport
        for rid, msg in t.submap_updates():
            self.fleet.robot(rid).last_seen = now
            self._on_submap_message(rid, msg)
        for f in t.submap_fetches():
            for msg in f.replies:
                self._on_submap_message(f.robot_id, msg)
            self.submaps.fetched(f.robot_id, f.complete)
        alive = {rid for rid, rec in self.fleet.robots.items() if rec.alive}
        for rid, since in self.submaps.fetch_requests(now, alive):
            t.fetch_submaps(rid, since)

    def _on_submap_message(self, rid: str, msg: Submap | SubmapGraph) -> None:
        first = self._first_submap.get(rid)
        if first is None or first[0] != msg.map_id:
            self._first_submap[rid] = (msg.map_id, self.clock())
        if isinstance(msg, Submap):
            self.submaps.on_submap(rid, msg)
        else:
            self.submaps.on_graph(rid, msg)

    def _pose_transform(self, rid: str, pose: Pose) -> Rigid2 | None:
        """Map frame -> fleet frame at the robot's pose: the correction of the submap
        nearest it when the graph placed the robot, else its rigid transform."""
        tf = self._transform_for(rid)
        sp = self.submap_placements.get(rid)
        rec = self.fleet.robots.get(rid)
        if tf is None or sp is None or sp.method != GRAPH_METHOD or rec is None:
            return tf
        if sp.map_id != rec.receiver.map_id:
            return tf
        return sp.correction(pose.x, pose.y) or tf

    def _explore_command(self, body: dict[str, object]) -> tuple[bool, dict[str, object]]:
        """``{"action": start|stop|home, "robots": "all" | [ids]}`` -> (ok, reply fields)."""
        action, robots = body.get("action", "start"), body.get("robots", "all")
        if robots == "all":
            ids = sorted(self.fleet.robots)
        elif isinstance(robots, list) and all(isinstance(r, str) for r in robots):
            ids = [str(r) for r in robots]
        else:
            return False, {"message": "robots must be 'all' or a list of robot ids"}
        try:
            message = self.explore.order(str(action), ids)
        except ValueError as e:
            return False, {"message": str(e)}
        log.info("%s", message)
        return True, {"message": message, "robots": ids}

    def _explore_round(self, now: float, wall: float) -> None:
        places = {}
        for rid, rec in self.fleet.robots.items():
            pl = self.placements.get(rid)
            tf = pl.transform if pl is not None and pl.placed else None
            pos = None
            if tf is not None and rec.pose is not None:
                ((x, y),) = tf.apply(np.array([[rec.pose.x, rec.pose.y]]))
                pos = (float(x), float(y))
            places[rid] = RobotPlace(tf, pos)
        was_done = self.explore.done
        try:
            goals = self.explore.update(now, wall, self.global_enc.last, places)
        except ValueError as e:
            self.counters["explore_errors"] = self.counters.get("explore_errors", 0) + 1
            log.warning("exploration round failed: %s", e)
            return
        for g in goals:
            self.transport.publish_goal(g)
        if self.explore.done and not was_done:
            log.info("exploration done: no reachable frontier left (%s)", self.explore.last_reason)

    def _schedule_merge(self, now: float) -> None:
        """Every ``interval_s`` the robots whose maps gained ``min_new_cells`` go to the
        worker. Of those that want an estimate (not placed, or grown a lot since their
        last one) at most ``max_estimates`` get it; all others are fused at their kept
        transform: fusing costs milliseconds, estimating one robot a pair estimate
        against every other robot (up to a second), and the global map's latency is what
        the user sees."""
        m = self.cfg.merging
        if self.worker.busy or now - self._last_merge < m.interval_s:
            return
        placed = {rid for rid, p in self.placements.items() if p.placed}
        changed = {
            rid: rec
            for rid, rec in self.fleet.robots.items()
            if self.fleet.changed_enough(
                rec, m.min_new_cells, now, m.reverify_interval_s if rid in placed else None
            )
        }
        news = self.submaps.has_news() or self._graph_pending > 0
        if not changed and not news:
            return
        grids = {rid: rec.grid for rid, rec in changed.items() if rec.grid is not None}
        stamps = {rid: rec.last_map_stamp for rid, rec in changed.items()}
        map_ids = {
            rid: rec.receiver.map_id
            for rid, rec in changed.items()
            if rec.receiver.map_id is not None
        }
        # estimates get at most estimate_share of the worker's time: fuse-only merges keep
        # the global map current in between
        graph_only = self._graph_only(now)
        estimate = self.fleet.choose_estimates(
            {rid: rec for rid, rec in changed.items() if rid not in graph_only},
            placed,
            now,
            m,
            throttled=now < self._next_estimate,
        )
        self._estimating_since = now if estimate else None
        reverify = frozenset(
            rid
            for rid, rec in changed.items()
            if rid in placed
            and rid not in estimate
            and self.fleet.due_for_reverify(rec, now, m.reverify_interval_s)
        )
        for rid, rec in changed.items():
            self.fleet.mark_merged(rec, rid in estimate, now)
        self._last_merge = now
        key = "merges_estimated" if estimate else "merges_fused"
        self.counters[key] = self.counters.get(key, 0) + 1
        graph = {rid: gi for rid in list(self.submaps.streams) if (gi := self.submaps.take(rid))}
        self.worker.submit(
            MergeJob(
                grids,
                stamps,
                estimate,
                map_ids,
                reverify,
                graph=graph,
                graph_only=frozenset(graph_only),
                graph_budget=self.cfg.merging.graph_budget,
            )
        )

    def _graph_only(self, now: float) -> set[str]:
        """Robots the whole-map engine leaves to the fleet graph: those publishing submaps
        of their current map that the graph placed, or whose first submap came less than
        ``graph_grace_s`` ago (after that, a robot the graph cannot place falls back to
        whole-map placement)."""
        out = set()
        grace = self.cfg.merging.graph_grace_s
        for rid, s in self.submaps.streams.items():
            rec = self.fleet.robots.get(rid)
            if rec is None or s.map_id is None or s.map_id != rec.receiver.map_id:
                continue
            first = self._first_submap.get(rid)
            sp = self.submap_placements.get(rid)
            graph_placed = sp is not None and sp.method == GRAPH_METHOD and sp.map_id == s.map_id
            young = first is not None and first[0] == s.map_id and now - first[1] < grace
            if graph_placed or young:
                out.add(rid)
        return out

    def _on_result(self, r: MergeResult, now: float, wall: float) -> None:
        if self._estimating_since is not None:
            took = now - self._estimating_since
            share = self.cfg.merging.estimate_share
            self._next_estimate = now + took * (1.0 - share) / share
            self._estimating_since = None
        before = {k: (p.placed, p.transform) for k, p in self.placements.items()}
        self.placements = r.placements
        self._engine_state = r.engine_state
        self._graph_state = (r.graph_state, dict(r.graph_grids))
        self._graph_counters = dict(r.graph_counters)
        self._graph_pending = r.graph_counters.get("graph_pending", 0)
        submaps_changed = r.submaps != self.submap_placements
        self.submap_placements = r.submaps
        if submaps_changed:
            self._publish_submaps(wall)
        self.timings.update(r.timings)
        self.counters["conflict_cells"] = r.conflicts
        if {k: (p.placed, p.transform) for k, p in r.placements.items()} != before:
            self._publish_transforms(wall)
            for rid, p in r.placements.items():
                if p.placed and not (before.get(rid) or (False, None))[0]:
                    log.info("robot %s placed (%s, score %.2f)", rid, p.method, p.score)
        if set(r.retired) != set(self._retired):
            self._retired = {
                node: RobotMap(node.split(RETIRED_SEP)[1], 0, to_occupancy(g))
                for node, g in r.retired.items()
            }
        placed = [rid for rid in r.placements if self._transform_for(rid) is not None]
        if placed and len(placed) == len(self.fleet.robots) and self._all_placed_at is None:
            self._all_placed_at = now - self._t0
        if r.grid is not None:
            msg = self.global_enc.update(r.grid, wall)
            if msg is not None:
                self._publish.put(msg)
                for stamp in r.stamps.values():
                    if stamp > 0:
                        self.latency_ms.append(1000.0 * max(0.0, wall - stamp))

    def _transform_for(self, rid: str) -> Rigid2 | None:
        """The robot's placement, if it is placed and for the map the server has of it now
        (a placement never applies to a newer map, not even until the engine hears of it)."""
        p = self.placements.get(rid)
        rec = self.fleet.robots.get(rid)
        if p is None or p.transform is None or not p.placed or rec is None:
            return None
        if p.map_id and p.map_id != rec.receiver.map_id:
            return None
        return p.transform

    def _publish_transforms(self, wall: float) -> None:
        ref = self.worker.engine.reference
        for rid in self.fleet.robots:
            p = self.placements.get(rid)
            if p is None or ref is None:
                tf = Transform(robot_id=rid, reference_id=ref or rid, placed=False, stamp=wall)
            elif p.transform is None or self._transform_for(rid) is None:
                method = p.method if not p.placed else ""  # placed, but for an older map
                tf = Transform(
                    robot_id=rid, reference_id=ref, placed=False, stamp=wall, method=method
                )
            else:
                tf = Transform(
                    robot_id=rid,
                    reference_id=ref,
                    placed=True,
                    stamp=wall,
                    x=p.transform.x,
                    y=p.transform.y,
                    theta=p.transform.theta,
                    score=p.score,
                    method=p.method,
                )
            self.transport.publish_transform(tf)

    def _publish_submaps(self, wall: float) -> None:
        """Every robot that publishes submaps: each submap's fleet-frame pose, or unplaced."""
        ref = self.worker.engine.reference
        for rid, sp in self.submap_placements.items():
            placed = bool(sp.fleet) and self._transform_for(rid) is not None
            self.transport.publish_fleet_submaps(
                FleetSubmaps(
                    robot_id=rid,
                    reference_id=ref or rid,
                    map_id=sp.map_id,
                    placed=placed,
                    stamp=wall,
                    method=sp.method if placed else "",
                    submaps=tuple(SubmapPose(k, q.pose) for k, q in sorted(sp.fleet.items()))
                    if placed
                    else (),
                )
            )

    def _global_snapshot_bytes(self, wall: float) -> bytes | None:
        if self.global_enc.last is None:
            return None
        seq = self.global_enc.seq
        if self._global_snapshot is None or self._global_snapshot[0] != seq:
            self._global_snapshot = (seq, self.global_enc.snapshot(wall).encode())
        return self._global_snapshot[1]

    # --- status, threads, files ------------------------------------------------------------

    def status(self, now: float, wall: float) -> ServerStatus:
        entries = []
        for rid, rec in sorted(self.fleet.robots.items()):
            p = self.placements.get(rid)
            entries.append(
                RobotEntry(
                    robot_id=rid,
                    alive=rec.alive,
                    placed=self._transform_for(rid) is not None,
                    map_seq=max(rec.receiver.seq, 0),
                    score=p.score if p else 0.0,
                    last_seen_s=max(0.0, now - rec.last_seen),
                    method=p.method if p else "",
                )
            )
        timings = dict(self.timings)
        if self.latency_ms:
            lat = sorted(self.latency_ms)
            timings["latency_ms_median"] = statistics.median(lat)
            timings["latency_ms_p95"] = lat[min(len(lat) - 1, int(0.95 * len(lat)))]
        if self._all_placed_at is not None:
            timings["all_placed_s"] = self._all_placed_at
        counters = {
            **self.transport.snapshot_counters(),
            **self.counters,
            **self.submaps.counters,
            **self._graph_counters,
            "merges": self.worker.merges,
            "merge_errors": self.worker.errors,
            "publish_dropped": self._publish.dropped,
            **self.explore.counters(),
        }
        for rec in self.fleet.robots.values():
            for k, v in rec.counters.items():
                counters[k] = counters.get(k, 0) + v
        return ServerStatus(
            stamp=wall,
            uptime_s=now - self._t0,
            version=__version__,
            reference_id=self.worker.engine.reference,
            robots=tuple(entries),
            global_seq=self.global_enc.seq,
            counters=counters,
            timings=timings,
        )

    def _publisher(self) -> None:
        while not self.stop_event.is_set():
            msg = self._publish.get(timeout=0.5)
            if msg is not None:
                self.transport.publish_global_map(msg)

    def _state_snapshot(self) -> FleetSnapshot:
        robots = {}
        for rid, rec in self.fleet.robots.items():
            if rec.grid is not None and rec.receiver.map_id is not None:
                robots[rid] = RobotMap(rec.receiver.map_id, rec.receiver.seq, rec.grid)
        return FleetSnapshot(
            robots=robots,
            engine=(
                self._engine_state if self._engine_state is not None else self.worker.engine.state()
            ),
            placements=dict(self.placements),
            retired=dict(self._retired),
            global_map_id=self.global_enc.map_id,
            global_seq=self.global_enc.seq,
            global_grid=self.global_enc.last,
            graph=self._graph_state[0] if self._graph_state else None,
            graph_grids=self._graph_state[1] if self._graph_state else {},
        )

    def _save_now(self) -> None:
        snap = self._state_snapshot()
        save_fleet_state(self.state_path, snap)

    def _saver(self) -> None:
        while not self.stop_event.is_set():
            snap = self._save.get(timeout=0.5)
            if snap is None:
                continue
            try:
                save_fleet_state(self.state_path, snap)
            except OSError as e:
                log.error("could not save state to %s: %s", self.state_path, e)

    def write_global_map(self) -> list[Path]:
        """global_map.yaml/.pgm/.png plus global_map_paths.png (trajectories)."""
        grid = self.global_enc.last
        if grid is None:
            return []
        out = self.cfg.server.output_path
        written = write_map(out / "global_map.yaml", grid)
        paths = {
            rid: np.asarray(t.points, dtype=np.float64).reshape(-1, 2)
            for rid, t in self.tracks.items()
        }
        write_png(out / "global_map_paths.png", render_paths(grid, paths))
        written.append(out / "global_map_paths.png")
        log.info("wrote the global map to %s", out)
        return written
