"""Exploration benchmark (Explore-Bench-style) on the virtual clock: 1, 2 and 4 robots in
several real maps, several seeds, coordinated by the merge server's coordinator versus each
robot exploring its own frontiers (the baseline, in the same run).

Each robot is a :class:`~robot_agent.sim.virtual_robot.VirtualRobot`: simulated lidar ->
the real SLAM -> the agent's explorer -> the simulated base; nothing on the robot's side
reads the truth. The server side is :class:`~merge_server.exploring.ExploreCoordinator`
on a global map fused from the robots' own maps. **Placement is given** (each robot's map
frame is put at its true start pose, as ``[merging] initial_poses`` does): the benchmark
measures exploration, not map merging, so "time until placed" is 0 here by construction.
Robots do not collide with each other (each has its own simulation of the same world).

Ground truth (fixed before any run): coverage = the true world's free cells the robots'
lidars saw (ray-cast on the true world from their true poses, the lidar's 12 m range),
over the *observable* free space (free cells visible from anywhere the robot's centre can
reach, the start's connected open space). T90/T99: simulated seconds to 90/99 % of it.
Overlap (the issue's definition): sum of each robot's covered cells over their union, minus
one (two robots: the area both saw over the area either saw), within the observable free
space, measured **when the team reaches 90 %** (``ovl90``, the reported value: what the work
was split like while the robots explored; the limit or no T90: at the end) and at the end of
the run (``ovlE``: after T90 every robot keeps driving to the last small frontiers across
what the other saw, which the end value counts too). Overlap floor: what the robots' first
second of scans already share (sum minus union of those views, over the observable space);
the overlap at any later time cannot be lower, whatever the method. Contacts: the
simulated bases' wall contacts. Coordinated share: the share of robot control time spent
on a goal the server gave. Map accuracy: the share of the fused map's known cells whose
class (free / wall) matches the true world. Diagnostics of the coordination: idle share (the
robot-seconds a robot was exploring but moved less than 5 cm in the second), goals given
(server orders of mode "goal" with a new seq: re-assignment churn), goal switches (times a
robot's current goal changed, from any source).

    .venv/bin/python -m benchmarks.explore --worlds turtlebot3_world aws_small_house \
        --robots 1 2 4 --seeds 1 2 --limit 400 --out /tmp/explore_bench

Writes ``results.json``, ``coverage.csv`` (coverage over time per run) and one PNG of
coverage curves per world into ``--out``; prints a table of medians and the ratios.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import statistics
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from benchmarks.common import SHARED
from fleetmap.devtools.progress import Progress
from merge_server.exploring import ExploreCoordinator, RobotPlace
from merge_server.merging.se2 import Rigid2
from protocol.grid import FREE_MAX, OCCUPIED_MIN, OccupancyGrid
from robot_agent.errors import WorldError
from robot_agent.nav.coverage import CoverageMap
from robot_agent.nav.planner import GridPlanner
from robot_agent.sim.raycast import RayCaster
from robot_agent.sim.simulation import Simulation, random_start_poses
from robot_agent.sim.virtual_robot import VirtualRobot
from robot_agent.sim.world import World

SENSOR_RANGE = 12.0  # m, the simulated A1's range
STEP = 1.0  # s of simulated time between measurements
BEAMS = 120


@dataclass
class Run:
    world: str
    robots: int
    seed: int
    mode: str  # coordinated | alone
    t90: float | None = None
    t99: float | None = None
    final_coverage: float = 0.0
    finished: bool = False
    end_time: float = 0.0
    path_length: float = 0.0
    overlap: float = 0.0  # at the end of the run
    overlap90: float = 0.0  # when the team reached 90 % (the end if never)
    overlap_floor: float = 0.0  # what the first second of scans already shares
    goal_gap: float | None = None  # m: median distance between simultaneous server goals
    contacts: int = 0
    coordinated_share: float = 0.0
    map_accuracy: float = 0.0
    idle_share: float = 0.0  # robot-seconds exploring but moving < 5 cm in a second
    goals_given: int = 0  # server orders of mode "goal" with a new seq, summed over robots
    goal_switches: int = 0  # times a robot's current goal changed (any source)
    first_given_up: float | None = None  # s: the server first gave up a stalled kept goal
    server_done: float | None = None  # s: the server's status first said explore_done
    stuck: list[str] = field(default_factory=list)  # robots still exploring at the end
    # the overlap at 90 % split by what the robot that saw a cell again was doing then
    # (see OVERLAP_CAUSES); the parts sum to overlap90
    overlap_by: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0
    curve: list[tuple[float, float]] = field(default_factory=list)


def find_world(name: str) -> Path:
    d = SHARED / "maps" / name
    yamls = sorted(d.glob("*.yaml"))
    if not yamls:
        raise SystemExit(f"no map_server YAML in {d}")
    return yamls[0]


def observable(world: World, start: tuple[float, float], radius: float) -> np.ndarray:
    """Free cells visible (within the lidar's range) from the open space a robot's centre
    can reach from ``start``: the coverage denominator."""
    planner = GridPlanner(world, radius, margin=0.05)
    r, c = planner.snap(*start, "start")
    reach = planner.labels == planner.labels[r, c]
    gx, gy = planner.centres()
    k = max(1, round(0.5 / planner.cell))
    sub = np.zeros_like(reach)
    sub[::k, ::k] = True
    pts = reach & sub
    cov = CoverageMap(world, world_caster(world), SENSOR_RANGE, BEAMS)
    cov.observe(gx[pts], gy[pts])
    return np.asarray(cov.seen & world.free)


_CASTERS: dict[int, RayCaster] = {}


def world_caster(world: World) -> RayCaster:
    key = id(world)
    if key not in _CASTERS:
        _CASTERS[key] = RayCaster(world)
    return _CASTERS[key]


class Fused:
    """The robots' own maps on one lattice over the world's bounds, each through its
    robot's (given) start pose: occupied where any says occupied, else free where any
    says free."""

    def __init__(self, world: World) -> None:
        x0, y0, x1, y1 = world.bounds()
        self.res = world.resolution
        self.origin = (x0, y0)
        self.cols = math.ceil((x1 - x0) / self.res)
        self.rows = math.ceil((y1 - y0) / self.res)
        cx = x0 + (np.arange(self.cols) + 0.5) * self.res
        cy = y0 + (np.arange(self.rows) + 0.5) * self.res
        self.gx, self.gy = np.meshgrid(cx, cy)

    def grid(
        self, bots: list[VirtualRobot], starts: list[tuple[float, float, float]]
    ) -> OccupancyGrid:
        occ = np.zeros((self.rows, self.cols), dtype=bool)
        free = np.zeros_like(occ)
        for bot, (sx, sy, sth) in zip(bots, starts, strict=True):
            data, res, (ox, oy) = bot.slam.occupancy()
            c, s = math.cos(sth), math.sin(sth)
            dx, dy = self.gx - sx, self.gy - sy
            mx, my = c * dx + s * dy, -s * dx + c * dy  # world -> robot map frame
            col = np.floor((mx - ox) / res).astype(np.int64)
            row = np.floor((my - oy) / res).astype(np.int64)
            ok = (row >= 0) & (row < data.shape[0]) & (col >= 0) & (col < data.shape[1])
            v = np.full(occ.shape, -1, dtype=np.int16)
            v[ok] = data[row[ok], col[ok]]
            occ |= v >= OCCUPIED_MIN
            free |= (v >= 0) & (v <= FREE_MAX)
        out = np.full(occ.shape, -1, dtype=np.int8)
        out[free] = 0
        out[occ] = 100
        return OccupancyGrid(out, self.res, *self.origin)


# What a robot was doing when it saw again a cell another robot had seen: "start" (the
# first coordination round not yet made: the robots' first views), "server" (driving to
# the server's goal), "fallback" (the server gave a goal the robot could not plan to on
# its own map: an own frontier on the way there), "own" (its own frontier, no server goal:
# not placed, told "own", or after exploration was done), "none" (no goal: stopped,
# waiting for a plan, done); "+in" marks a goal lying in space the other robots had
# already seen (the trip was to their part, not through it).
OVERLAP_CAUSES = ("start", "server", "fallback", "own", "none")


def cause_of(bot: VirtualRobot, t: float, coordinated: bool) -> str:
    ex = bot.explorer
    if coordinated and t <= 2.0 * STEP:
        return "start"
    if ex.goal is None or not ex.active:
        return "none"
    if ex.source == "server":
        return "server"
    if ex.source == "own" and ex.assigned is not None:
        return "fallback"
    return "own"


def overlap_of(covs: list[CoverageMap], denom: np.ndarray) -> float:
    """Sum of each robot's covered cells over their union, minus one."""
    seen = [np.count_nonzero(c.seen & denom) for c in covs]
    union = np.zeros_like(denom)
    for cov in covs:
        union |= cov.seen
    return float(sum(seen)) / max(int(np.count_nonzero(union & denom)), 1) - 1.0


def attribute(
    bots: list[VirtualRobot],
    starts: list[tuple[float, float, float]],
    covs: list[CoverageMap],
    olds: list[np.ndarray],
    denom: np.ndarray,
    t: float,
    coordinated: bool,
    out: dict[str, int],
    world: World,
) -> None:
    """Count the cells each robot saw this step that another robot had seen before (or
    saw in the same step, counted once for the higher index), by cause (OVERLAP_CAUSES)."""
    for i, (bot, cov) in enumerate(zip(bots, covs, strict=True)):
        new = cov.seen & ~olds[i] & denom
        others = np.zeros_like(new)
        for j, c in enumerate(covs):
            if j != i:
                others |= olds[j] | (c.seen if j < i else False)
        k = int(np.count_nonzero(new & others))
        if not k:
            continue
        cause = cause_of(bot, t, coordinated)
        g = bot.explorer.goal
        if g is not None and cause != "start":
            ((gx, gy),) = Rigid2(*starts[i]).apply(np.array([g]))
            rr, cc, inside = world.cell_index(np.array([gx]), np.array([gy]))
            if bool(inside[0]):
                r0, c0 = int(rr[0]), int(cc[0])
                if others[max(0, r0 - 2) : r0 + 3, max(0, c0 - 2) : c0 + 3].any():
                    cause += "+in"
        out[cause] = out.get(cause, 0) + k


def run_one(
    world: World,
    n: int,
    seed: int,
    mode: str,
    limit: float,
    denom: np.ndarray,
    starts: list[tuple[float, float, float]],
    bar: Progress,
    trace: list[Any] | None = None,
    server: dict[str, Any] | None = None,
) -> Run:
    server = server or {}
    t_wall = time.perf_counter()
    sims = [Simulation(world, p, seed * 100 + i, control="external") for i, p in enumerate(starts)]
    bots = [VirtualRobot(s) for s in sims]
    ids = [f"r{i + 1}" for i in range(n)]
    for b in bots:
        b.explorer.start(0.0)
    coord = ExploreCoordinator(**server) if mode == "coordinated" else None
    if coord is not None:
        coord.order("start", ids)
    fused = Fused(world)
    covs = [CoverageMap(world, sims[i].caster, SENSOR_RANGE, BEAMS) for i in range(n)]
    n_denom = max(int(denom.sum()), 1)
    run = Run(world.name, n, seed, mode)
    server_time = 0.0
    idle = 0.0
    seqs: dict[str, int] = {}
    last_goal: list[tuple[float, float] | None] = [None] * n
    fleet_goals: dict[str, tuple[float, float]] = {}
    gaps: list[float] = []
    overlap_by: dict[str, int] = {}
    t = 0.0
    while t < limit:
        before = [s.base.distance for s in sims]
        for b in bots:
            b.step(STEP)
        t += STEP
        for i, (b, s) in enumerate(zip(bots, sims, strict=True)):
            if b.explorer.active and s.base.distance - before[i] < 0.05:
                idle += STEP
            g = b.explorer.goal
            if g != last_goal[i] and g is not None:
                run.goal_switches += 1
            last_goal[i] = g
        olds = [c.seen.copy() for c in covs]
        for cov, s in zip(covs, sims, strict=True):
            x, y, _ = s.pose
            cov.observe(x, y)
        if n > 1 and run.t90 is None:
            attribute(bots, starts, covs, olds, denom, t, coord is not None, overlap_by, world)
        union = np.zeros_like(denom)
        for cov in covs:
            union |= cov.seen
        frac = float(np.count_nonzero(union & denom)) / n_denom
        run.curve.append((t, frac))
        if t == STEP:
            floor = sum(int(np.count_nonzero(c.seen & denom)) for c in covs)
            run.overlap_floor = (floor - int(np.count_nonzero(union & denom))) / n_denom
        if run.t90 is None and frac >= 0.9:
            run.t90 = t
            run.overlap90 = overlap_of(covs, denom)
            union90 = max(int(np.count_nonzero(union & denom)), 1)
            run.overlap_by = {k: v / union90 for k, v in sorted(overlap_by.items())}
        if run.t99 is None and frac >= 0.99:
            run.t99 = t
        for b in bots:
            if b.explorer.source == "server":
                server_time += STEP
        if coord is not None and coord.due(t):
            places = {}
            for rid, b, st in zip(ids, bots, starts, strict=True):
                tf = Rigid2(*st)
                p = b.pose()
                pos = None
                if p is not None:
                    ((px, py),) = tf.apply(np.array([[p[0], p[1]]]))
                    pos = (float(px), float(py))
                places[rid] = RobotPlace(tf, pos)
            orders = coord.update(t, t, fused.grid(bots, starts), places)
            if coord.given_up and run.first_given_up is None:
                run.first_given_up = t
            if coord.done and run.server_done is None:
                run.server_done = t
            for g in orders:
                if g.mode == "goal" and seqs.get(g.robot_id) != g.seq:
                    run.goals_given += 1
                seqs[g.robot_id] = g.seq
                bots[ids.index(g.robot_id)].runner.goal(g)
                if g.mode == "goal":
                    fleet_goals[g.robot_id] = coord.goals[g.robot_id]
                else:
                    fleet_goals.pop(g.robot_id, None)
            for log in trace if trace is not None else []:
                log.writerow(
                    [world.name, n, seed, t]
                    + [
                        f"{v:.2f}"
                        for rid in ids
                        for v in (
                            *(places[rid].position or (math.nan, math.nan)),
                            *fleet_goals.get(rid, (math.nan, math.nan)),
                        )
                    ]
                    + [f"{frac:.3f}", f"{overlap_of(covs, denom):.3f}"]
                )
            gs = list(fleet_goals.values())
            gaps += [math.dist(a, b) for a, b in itertools.combinations(gs, 2)]
        bar.info = f"{world.name} n={n} {mode} seed={seed} t={t:.0f}s cov={frac:.2f}"
        bar.update(0)
        states = {b.explorer.state for b in bots}
        if not states & {"exploring", "going_home"}:
            run.finished = True
            break
    run.end_time = t
    run.stuck = [rid for rid, b in zip(ids, bots, strict=True) if b.explorer.active]
    run.final_coverage = run.curve[-1][1] if run.curve else 0.0
    run.path_length = float(sum(s.base.distance for s in sims))
    run.contacts = int(sum(s.base.contacts for s in sims))
    run.overlap = overlap_of(covs, denom)
    if run.t90 is None:
        run.overlap90 = run.overlap
    run.goal_gap = statistics.median(gaps) if gaps else None
    run.coordinated_share = server_time / max(t * n, 1e-9)
    run.idle_share = idle / max(t * n, 1e-9)
    g = fused.grid(bots, starts)
    known = g.data >= 0
    if known.any():
        rr, cc, inside = world.cell_index(fused.gx, fused.gy)
        wall = np.where(inside, world.walls[rr, cc], False)
        wfree = np.where(inside, world.free[rr, cc], False)
        truth_known = known & (wall | wfree)
        agree = ((g.data == 100) & wall) | ((g.data == 0) & wfree)
        run.map_accuracy = float(np.count_nonzero(agree & truth_known)) / max(
            int(np.count_nonzero(truth_known)), 1
        )
    run.wall_s = time.perf_counter() - t_wall
    bar.update(1)
    return run


def plot(runs: list[Run], world: str, path: Path, limit: float) -> None:
    h, w, m = 360, 640, 40
    img = np.full((h, w, 3), 255, dtype=np.uint8)
    cv2.rectangle(img, (m, m // 2), (w - m // 2, h - m), (0, 0, 0), 1)
    colors = {
        (1, "coordinated"): (0, 0, 0),
        (1, "alone"): (0, 0, 0),
        (2, "coordinated"): (200, 80, 0),
        (2, "alone"): (255, 180, 120),
        (4, "coordinated"): (0, 0, 200),
        (4, "alone"): (120, 160, 255),
    }
    for r in runs:
        if r.world != world or not r.curve:
            continue
        pts = np.array(
            [(m + (t / limit) * (w - 1.5 * m), (h - m) - f * (h - 1.5 * m)) for t, f in r.curve],
            dtype=np.int32,
        )
        cv2.polylines(img, [pts], False, colors[(r.robots, r.mode)], 1, cv2.LINE_AA)
    cv2.putText(
        img,
        f"{world}: coverage vs simulated time (0..{limit:.0f} s)",
        (m, 14),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    legend = "1 robot black; 2 blue (dark: coordinated, light: alone); 4 red (dark/light)"
    cv2.putText(img, legend, (m, h - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def gap_median(rs: list[Run]) -> float:
    gaps = [r.goal_gap for r in rs if r.goal_gap is not None]
    return statistics.median(gaps) if gaps else math.nan


def med(xs: list[float | None], limit: float) -> float:
    """Median with a run that never got there counted at the limit (censored)."""
    return statistics.median([limit if x is None else x for x in xs])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--worlds", nargs="+", default=["turtlebot3_world", "aws_small_house", "aws_bookstore"]
    )
    p.add_argument("--robots", nargs="+", type=int, default=[1, 2, 4])
    p.add_argument("--modes", nargs="+", default=["coordinated", "alone"])
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    p.add_argument("--limit", type=float, default=400.0, help="simulated seconds per run")
    p.add_argument("--separation", type=float, default=3.0, help="min start distance (m)")
    p.add_argument("--out", type=Path, default=Path("explore_bench"))
    p.add_argument(
        "--server-range", type=float, help="the coordinator's sensor_range (m; default its own)"
    )
    p.add_argument(
        "--server-cost-weight", type=float, help="the coordinator's cost_weight (default its own)"
    )
    p.add_argument(
        "--server-foreign-cost",
        type=float,
        help="the coordinator's foreign_cost (0: no territories; default its own)",
    )
    p.add_argument(
        "--server-min-gain",
        type=float,
        help="the coordinator's min_gain (m^2 a frontier must reveal; default its own)",
    )
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = []
    for name in args.worlds:
        for n in args.robots:
            for seed in args.seeds:
                for mode in args.modes if n > 1 else ("alone",):
                    jobs.append((name, n, seed, mode))
    runs: list[Run] = []
    worlds: dict[str, World] = {}
    # every coordination round: each robot's fleet-frame position and server goal, the
    # team's coverage and overlap then (robots r1.. in order; NaN: no server goal)
    trace_file = open(args.out / "assignments.csv", "w", newline="")  # noqa: SIM115
    trace = csv.writer(trace_file)
    trace.writerow(["world", "robots", "seed", "t_s", "r<i>: x y goal_x goal_y", "cov", "ovl"])
    with trace_file, Progress(len(jobs), "explore") as bar:
        for name, n, seed, mode in jobs:
            if name not in worlds:
                worlds[name] = World.from_map(find_world(name))
                worlds[name] = World(
                    worlds[name].grid, worlds[name].walls, worlds[name].free, name=name
                )
            world = worlds[name]
            rng = np.random.default_rng(seed)
            try:
                starts = random_start_poses(world, n, rng, min_separation=args.separation)
            except WorldError:  # a small world: as far apart as it allows, said in the output
                starts = random_start_poses(world, n, rng, min_separation=args.separation / 2)
                print(f"{name}: {n} robots only {args.separation / 2:.1f} m apart", flush=True)
            denom = observable(world, starts[0][:2], 0.15)
            log = [trace] if mode == "coordinated" else None
            server: dict[str, Any] = {}
            if args.server_range is not None:
                server["sensor_range"] = args.server_range
            if args.server_cost_weight is not None:
                server["cost_weight"] = args.server_cost_weight
            if args.server_foreign_cost is not None:
                server["foreign_cost"] = args.server_foreign_cost
            if args.server_min_gain is not None:
                server["min_gain"] = args.server_min_gain
            runs.append(run_one(world, n, seed, mode, args.limit, denom, starts, bar, log, server))
            with open(args.out / "results.json", "w") as f:  # after every run: partial is kept
                json.dump([{k: v for k, v in asdict(r).items() if k != "curve"} for r in runs], f)
    with open(args.out / "results.json", "w") as f:
        json.dump([{k: v for k, v in asdict(r).items() if k != "curve"} for r in runs], f, indent=1)
    with open(args.out / "coverage.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["world", "robots", "seed", "mode", "t_s", "coverage"])
        for r in runs:
            for t, c in r.curve:
                wr.writerow([r.world, r.robots, r.seed, r.mode, t, f"{c:.4f}"])
    for name in args.worlds:
        plot(runs, name, args.out / f"coverage_{name}.png", args.limit)
    print(
        f"{'world':<18} {'n':>2} {'mode':<12} {'T90':>6} {'T99':>6} {'cov':>5} {'fin':>4} "
        f"{'path':>6} {'ovl90':>5} {'ovlE':>5} {'floor':>5} {'gap':>5} {'cont':>4} "
        f"{'coord':>5} {'acc':>5} {'idle':>5} {'given':>5} {'switch':>6}"
    )
    for name in args.worlds:
        for n in args.robots:
            for mode in ("coordinated", "alone"):
                rs = [r for r in runs if r.world == name and r.robots == n and r.mode == mode]
                if not rs:
                    continue
                print(
                    f"{name:<18} {n:>2} {mode:<12} {med([r.t90 for r in rs], args.limit):>6.0f} "
                    f"{med([r.t99 for r in rs], args.limit):>6.0f} "
                    f"{statistics.median(r.final_coverage for r in rs):>5.2f} "
                    f"{sum(r.finished for r in rs):>2}/{len(rs)} "
                    f"{statistics.median(r.path_length for r in rs):>6.1f} "
                    f"{statistics.median(r.overlap90 for r in rs):>5.2f} "
                    f"{statistics.median(r.overlap for r in rs):>5.2f} "
                    f"{statistics.median(r.overlap_floor for r in rs):>5.2f} "
                    f"{gap_median(rs):>5.1f} "
                    f"{sum(r.contacts for r in rs):>4} "
                    f"{statistics.median(r.coordinated_share for r in rs):>5.2f} "
                    f"{statistics.median(r.map_accuracy for r in rs):>5.2f} "
                    f"{statistics.median(r.idle_share for r in rs):>5.2f} "
                    f"{statistics.median(r.goals_given for r in rs):>5.0f} "
                    f"{statistics.median(r.goal_switches for r in rs):>6.0f}"
                )
    print("T90 ratios (median over seeds, censored at the limit): n robots / 1 robot")
    for name in args.worlds:
        one = [r.t90 for r in runs if r.world == name and r.robots == 1]
        if not one:
            continue
        base = med(one, args.limit)
        for n in args.robots:
            if n == 1:
                continue
            for mode in ("coordinated", "alone"):
                rs = [r.t90 for r in runs if r.world == name and r.robots == n and r.mode == mode]
                if rs:
                    print(f"  {name:<18} {n} {mode:<12} {med(rs, args.limit) / base:.2f}")
    print("overlap at 90 % by cause (the robot seeing a cell again was ...), per run:")
    for r in runs:
        if r.robots > 1:
            parts = " ".join(f"{k}={v:.2f}" for k, v in r.overlap_by.items() if v >= 0.005)
            t90 = "-" if r.t90 is None else f"{r.t90:.0f}"
            print(
                f"  {r.world:<18} {r.robots} {r.mode:<12} seed {r.seed:>2} T90 {t90:>4}"
                f" ovl90 {r.overlap90:.2f}: {parts}"
            )
    print("end of each run: finished (every robot stopped), server done at, still exploring")
    for r in runs:
        done = "-" if r.server_done is None else f"{r.server_done:.0f} s"
        print(
            f"  {r.world:<18} {r.robots} {r.mode:<12} seed {r.seed:>2} end {r.end_time:.0f} s"
            f" finished {r.finished} server done {done} exploring {','.join(r.stuck) or '-'}"
        )
    print(f"written: {args.out}/results.json, coverage.csv, assignments.csv, coverage_<world>.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
