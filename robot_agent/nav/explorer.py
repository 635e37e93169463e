"""Frontier exploration on the robot's own map and SLAM pose (its map frame), for an omni base.

Two halves, called at different rates by whoever runs it (the agent's explorer thread):

* :meth:`Explorer.plan` (about once a second, with a fresh :class:`OwnMap`): rebuilds the
  inflated planning grid, checks that the path still runs through open cells (a new
  obstacle: plan again to the same goal), drops a goal whose frontier is gone, and picks
  the next goal: the one given (a server's assignment, or home), else the best own
  frontier, ``cells / (path length + distance_offset)``. No reachable frontier left:
  state ``done``.
* :meth:`Explorer.command` (every control period): the holonomic path follower's twist,
  limited by :func:`~robot_agent.nav.safety.limit_twist` from the latest scan. A stale pose
  or scan, or a SLAM in degenerate/recovery state, gives a zero twist; so does a pose jump
  (a loop closure moved the map under the robot: it waits for a plan from the new pose).

Progress watchdog (explore_lite's rule): a goal the robot got no ``progress_distance``
closer to within ``progress_timeout`` seconds is blacklisted (with everything within
``blacklist_radius``) and another one is chosen.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from robot_agent.drive.kinematics import Twist
from robot_agent.errors import PlanningError
from robot_agent.nav.follower import FollowerLimits, PathFollower
from robot_agent.nav.frontier import Frontier, find_frontiers
from robot_agent.nav.ownmap import OwnMap
from robot_agent.nav.planner import GridPlanner
from robot_agent.nav.safety import SafetySpec, limit_twist

__all__ = ["ExploreSpec", "Explorer", "ExplorerStatus"]

Pose = tuple[float, float, float]
State = Literal["idle", "exploring", "going_home", "done", "home", "stopped"]
GoalSource = Literal["own", "server", "home"]


@dataclass(frozen=True)
class ExploreSpec:
    robot_radius: float = 0.15
    margin: float = 0.1  # m kept from walls by the planner, beyond the radius
    cell: float = 0.1  # m, planning grid
    min_frontier_cells: int = 6
    distance_offset: float = 1.0  # m added to path lengths when ranking frontiers
    candidates: int = 6  # frontiers routed per choice
    frontier_gone_radius: float = 0.5  # m: a goal with no frontier cell this close is done
    progress_timeout: float = 30.0  # s
    progress_distance: float = 0.25  # m
    blacklist_radius: float = 0.5  # m
    pose_timeout: float = 0.6  # s: an older pose (or scan) stops the robot
    pose_jump: float = 0.3  # m between two control periods: re-plan before driving on
    limits: FollowerLimits = field(default_factory=lambda: FollowerLimits(max_speed=0.35))
    safety: SafetySpec = field(default_factory=SafetySpec)


@dataclass(frozen=True)
class ExplorerStatus:
    state: State
    goal: tuple[float, float] | None
    source: GoalSource | None
    frontiers: int
    blacklisted: int
    replans: int
    reason: str


class Explorer:
    def __init__(self, spec: ExploreSpec | None = None) -> None:
        self.spec = spec or ExploreSpec()
        self.follower = PathFollower(self.spec.limits)
        self.state: State = "idle"
        self.reason = ""
        self.goal: tuple[float, float] | None = None
        self.source: GoalSource | None = None
        self.assigned: tuple[float, float] | None = None  # the server's goal, map frame
        self.blacklist: list[tuple[float, float]] = []
        self.frontiers: list[Frontier] = []
        self.replans = 0
        self._planner: GridPlanner | None = None
        self._need_plan = True
        self._last_pose: Pose | None = None
        self._best = math.inf
        self._since = 0.0

    # -- what the operator and the server ask ------------------------------------------

    def start(self, now: float) -> None:
        self.state, self.reason = "exploring", ""
        self._drop_goal(now)

    def stop(self, reason: str = "stopped") -> None:
        self.state, self.reason = "stopped", reason
        self.goal, self.source = None, None
        self.follower.done = True

    def go_home(self, now: float) -> None:
        """Drive back to the map origin (where the robot started)."""
        self.state, self.reason = "going_home", ""
        self.assigned = None
        self._drop_goal(now)

    def assign(self, goal: tuple[float, float] | None, now: float) -> None:
        """The server's goal for this robot (map frame), or None to explore alone."""
        if goal == self.assigned:
            return
        self.assigned = goal
        if self.state == "done" and goal is not None:
            self.state = "exploring"
        if self.state != "exploring":
            return
        if goal is None:
            if self.source == "server":
                self._drop_goal(now)  # the server's goal is void: choose an own frontier
            return  # an own goal already: keep driving to it
        if self.goal is None or self.follower.done or self._blacklisted(goal):
            self._drop_goal(now)
            return
        # a new goal while driving: keep following the old path until the next plan (the
        # caller plans promptly, see needs_plan) rather than stopping for it
        self.goal, self.source = goal, "server"
        self._need_plan = True
        self._best, self._since = math.inf, now

    @property
    def needs_plan(self) -> bool:
        """Active with no goal or a goal without a current path: plan as soon as possible."""
        return self.active and (self.goal is None or self._need_plan)

    @property
    def active(self) -> bool:
        return self.state in ("exploring", "going_home")

    def status(self) -> ExplorerStatus:
        return ExplorerStatus(
            self.state,
            self.goal,
            self.source,
            len(self.frontiers),
            len(self.blacklist),
            self.replans,
            self.reason,
        )

    # -- planning ---------------------------------------------------------------------

    def plan(self, own: OwnMap, pose: Pose, now: float) -> None:
        """Update the plan with a fresh map (see the module docstring)."""
        sp = self.spec
        self.frontiers = find_frontiers(own, sp.min_frontier_cells)
        if not self.active:
            return
        planner = GridPlanner(own, sp.robot_radius, margin=sp.margin, cell=sp.cell)
        self._planner = planner
        xy = (pose[0], pose[1])
        if self.goal is not None and self.source == "own" and not self._frontier_near(self.goal):
            self._drop_goal(now)
        if self.goal is not None and not self._need_plan and not self._path_open(planner, pose):
            self._need_plan = True  # something new stands on the path
        if self.goal is not None and self._need_plan:
            try:
                self._follow(planner.plan(xy, self.goal), now, keep_watchdog=True)
            except PlanningError as e:
                if self.source == "server":
                    # the global map may connect what this robot's map does not (yet):
                    # not blacklisted, an own frontier meanwhile
                    self.reason = f"server goal unreachable here: {e}"
                    self._drop_goal(now)
                else:
                    self._give_up(f"goal unreachable: {e}", now)
        if self.goal is None:
            self._choose(planner, own, xy, now)

    def _choose(
        self, planner: GridPlanner, own: OwnMap, xy: tuple[float, float], now: float
    ) -> None:
        if self.state == "going_home":
            candidates: list[tuple[tuple[float, float], GoalSource]] = [((0.0, 0.0), "home")]
        else:
            candidates = []
            toward = self.assigned
            if toward is not None and not self._blacklisted(toward):
                candidates.append((toward, "server"))
            # the server's goal may lie where only another robot's map (the global map)
            # has free space: then the own frontier on the way there, not the best own one
            # anywhere (that one is often where the other robot explores already)
            candidates += [(g, "own") for g in self._ranked_frontiers(planner, xy, toward)]
        for goal, source in candidates:
            try:
                path = planner.plan(xy, goal)
            except PlanningError:
                continue
            self.goal, self.source = goal, source
            self._follow(path, now, keep_watchdog=False)
            return
        try:
            planner.snap(*xy, "robot")
        except PlanningError:
            # no known free space around the robot (no map yet, or a pose off the map):
            # nothing can be decided from here; wait for a better map
            self.reason = "waiting for a map around the robot"
            self.follower.done = True
            return
        if self.state == "going_home":
            self.state, self.reason = "stopped", "home is unreachable"
        else:
            self.state, self.reason = "done", "no reachable frontier left"
        self.follower.done = True

    def _ranked_frontiers(
        self,
        planner: GridPlanner,
        xy: tuple[float, float],
        toward: tuple[float, float] | None = None,
    ) -> list[tuple[float, float]]:
        """Own frontiers, best first: ``cells / (path + offset)``; with ``toward`` (a goal
        the robot cannot plan to on its own map), the shortest path there through each."""
        sp = self.spec

        def beyond(f: Frontier) -> float:
            return 0.0 if toward is None else math.hypot(f.x - toward[0], f.y - toward[1])

        def score(f: Frontier, length: float) -> float:
            if toward is None:
                return f.cells / (length + sp.distance_offset)
            return -(length + beyond(f))

        fs = [f for f in self.frontiers if not self._blacklisted((f.x, f.y))]
        fs.sort(key=lambda f: -score(f, math.hypot(f.x - xy[0], f.y - xy[1])))
        scored: list[tuple[float, tuple[float, float]]] = []
        for f in fs:
            if len(scored) >= sp.candidates:
                break
            # unreachable from here is not blacklisted: the map may connect it later
            rough = planner.estimate(xy, (f.x, f.y))
            if rough is None:
                continue
            scored.append((score(f, planner.path_length(rough)), (f.x, f.y)))
        scored.sort(reverse=True)
        return [g for _, g in scored]

    def _frontier_near(self, goal: tuple[float, float]) -> bool:
        r = self.spec.frontier_gone_radius
        return any(math.hypot(f.x - goal[0], f.y - goal[1]) <= r for f in self.frontiers) or (
            self._frontier_cells_near(goal, r)
        )

    def _frontier_cells_near(self, goal: tuple[float, float], r: float) -> bool:
        planner = self._planner
        if planner is None:
            return False
        own = planner.world
        if not isinstance(own, OwnMap):
            return False
        front = own.frontier()
        row, col, inside = own.cell_index(goal[0], goal[1])
        if not bool(inside):
            return False
        k = max(1, math.ceil(r / own.resolution))
        r0, c0 = max(0, int(row) - k), max(0, int(col) - k)
        return bool(front[r0 : int(row) + k + 1, c0 : int(col) + k + 1].any())

    def _path_open(self, planner: GridPlanner, pose: Pose) -> bool:
        path = self.follower.path
        if self.follower.done or len(path) < 2:
            return True
        # from the robot to the end: the segments still ahead (the first from the robot)
        d = np.hypot(path[:, 0] - pose[0], path[:, 1] - pose[1])
        i = int(np.argmin(d))
        ahead = [np.array(pose[:2]), *path[i + 1 :]]
        return all(
            planner.segment_open(np.asarray(a), np.asarray(b)) for a, b in itertools.pairwise(ahead)
        )

    def _blacklisted(self, goal: tuple[float, float]) -> bool:
        r = self.spec.blacklist_radius
        return any(math.hypot(b[0] - goal[0], b[1] - goal[1]) <= r for b in self.blacklist)

    def _follow(self, path: NDArray[np.float64], now: float, *, keep_watchdog: bool) -> None:
        self.follower.set_path(path)
        self._need_plan = False
        self.replans += 1
        if not keep_watchdog:
            self._best, self._since = math.inf, now

    def _drop_goal(self, now: float) -> None:
        self.goal, self.source = None, None
        self.follower.done = True
        self._need_plan = True
        self._best, self._since = math.inf, now

    def _give_up(self, why: str, now: float) -> None:
        if self.goal is not None and self.source != "home":
            self.blacklist.append(self.goal)
        self.reason = why
        self._drop_goal(now)

    # -- control ------------------------------------------------------------------------

    def command(
        self,
        pose: Pose,
        pose_age: float,
        points: NDArray[np.float64],
        scan_age: float,
        now: float,
        dt: float,
        *,
        slam_ok: bool = True,
    ) -> Twist:
        """Body twist for the next ``dt`` seconds; ``points``: the latest scan's returns in
        the base frame (m), ``*_age``: seconds since they were measured."""
        sp = self.spec
        last, self._last_pose = self._last_pose, pose
        if not self.active or self.goal is None or self.follower.done:
            if self.active and self.goal is not None and self.follower.done:
                self._arrived(now)
            return Twist()
        if pose_age > sp.pose_timeout or scan_age > sp.pose_timeout or not slam_ok:
            return Twist()
        if last is not None and math.hypot(pose[0] - last[0], pose[1] - last[1]) > sp.pose_jump:
            self._need_plan = True  # a loop closure moved the map: plan from the new pose
            self.follower.set_path(np.array([pose[:2]]))
            self.follower.done = True
            return Twist()
        if not self._watch(pose, now):
            return Twist()
        return limit_twist(self.follower.command(pose, dt), points, sp.safety)

    def _arrived(self, now: float) -> None:
        if self._need_plan:
            return  # waiting for a plan (after a pose jump or a new obstacle), not there
        if self.source == "home":
            self.state, self.reason = "home", "at the start pose"
            self.goal, self.source = None, None
            return
        if self.goal is not None:
            # been there: a frontier still left here cannot be seen from where the robot can go
            self.blacklist.append(self.goal)
        self._drop_goal(now)

    def _watch(self, pose: Pose, now: float) -> bool:
        """False when the goal was just given up."""
        goal = self.goal
        assert goal is not None
        left = self.follower.remaining if not self.follower.done else 0.0
        left = max(left, math.hypot(goal[0] - pose[0], goal[1] - pose[1]))
        if left < self._best - self.spec.progress_distance:
            self._best, self._since = left, now
        elif now - self._since > self.spec.progress_timeout:
            self._give_up(f"no progress for {self.spec.progress_timeout:.0f} s", now)
            return False
        return True
