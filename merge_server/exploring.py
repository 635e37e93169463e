"""The merge server's side of exploration: which robots explore, and where each goes next.

Every ``period_s`` :meth:`ExploreCoordinator.update` takes the global map and the placed
robots' fleet-frame positions, finds the global frontiers with their information gain
(:mod:`merge_server.exploration.frontiers`), assigns them (Burgard's coordinated rule,
:mod:`merge_server.exploration.assignment`: two robots never get the same frontier) and
returns one :class:`~protocol.messages.ExploreGoal` per exploring robot, in that robot's own
map frame (the fleet-frame goal through the inverse of its transform). A robot that is not
placed yet explores its own frontiers ("own"). When no placed robot can reach any frontier
``done_rounds`` rounds in a row, exploration is done and the status says so: the robots are
told to stop (no frontier left) or to finish their own frontiers (only unreachable ones).

A goal is kept from round to round (at its first coordinates, so the robot sees the same
order) while a frontier is still within ``keep_radius`` of it and the robot is not yet
within ``arrive_radius``: only robots without a live goal are (re)assigned. A kept goal
whose path cost (over the global map) has not fallen by ``stall_distance`` in ``stall_s``
is given up: the robot is not getting there (its own map has no way there, or it blacklisted
the goal and stands still, ignoring an order it has seen), and the server would otherwise
hold that goal, and the robot with it, for as long as the frontier lives. The robot gets
another goal at once and never again a frontier within ``keep_radius`` of the one it gave
up (another robot still may).

With ``foreign_cost`` > 0, each robot's path costs count the space it has not seen itself
(its :class:`~merge_server.exploration.territory.Territory`, ray-cast from its positions
round by round) ``1 + foreign_cost`` per metre: a robot sent through another robot's part
sees that part again (the overlap) and cannot plan there on its own map (it heads for an
own frontier instead, often in the other's part too). So a frontier at the edge of one
robot's part goes to that robot, and a robot crosses another's part only for a frontier
worth it. 3 was the better of 1 and 3 on the tuning seeds; on fresh seeds (README,
Targets) it changed neither T90 nor the overlap on balance (0 turns it off).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from merge_server.exploration.assignment import assign, path_costs
from merge_server.exploration.frontiers import MIN_GAIN, find_frontiers
from merge_server.exploration.territory import Territory
from merge_server.merging.se2 import Rigid2
from protocol.grid import FREE_MAX, OCCUPIED_MIN, OccupancyGrid
from protocol.messages import ExploreGoal

__all__ = ["ACTIONS", "ExploreCoordinator", "RobotPlace"]

ACTIONS = ("start", "stop", "home")


@dataclass(frozen=True)
class RobotPlace:
    transform: Rigid2 | None  # robot map frame -> fleet frame; None: not placed
    position: tuple[float, float] | None  # fleet frame


class ExploreCoordinator:
    def __init__(
        self,
        period_s: float = 2.0,
        *,
        sensor_range: float = 8.0,
        cost_weight: float = 1.0,
        discount_radius: float = 3.0,
        done_rounds: int = 3,
        keep_radius: float = 1.0,
        arrive_radius: float = 0.6,
        stall_s: float = 30.0,
        stall_distance: float = 0.5,
        foreign_cost: float = 3.0,
        min_gain: float = MIN_GAIN,
    ) -> None:
        self.period_s = period_s
        self.sensor_range = sensor_range
        self.cost_weight = cost_weight
        self.discount_radius = discount_radius
        self.done_rounds = done_rounds
        self.keep_radius = keep_radius
        self.arrive_radius = arrive_radius
        self.stall_s = stall_s
        self.stall_distance = stall_distance
        self.foreign_cost = foreign_cost
        self.min_gain = min_gain  # m^2: a frontier that reveals less is not worth a trip
        self.territory = Territory(sensor_range=sensor_range)
        self.given_up = 0  # kept goals dropped because their robot got no closer
        self.reassigned = 0  # goals given that were not a kept one (churn)
        self.exploring: set[str] = set()
        self.homing: set[str] = set()
        self.done = False
        self.last_reason = ""
        self.frontiers = 0
        self.rounds = 0
        self.goals: dict[str, tuple[float, float]] = {}  # fleet frame, the last given
        self._orders: dict[str, ExploreGoal] = {}
        self._seq = 0
        self._empty_rounds = 0
        self._last = -math.inf
        # robot -> (the lowest path cost to its goal so far, since when)
        self._progress: dict[str, tuple[float, float]] = {}
        self._banned: dict[str, list[tuple[float, float]]] = {}  # robot -> given-up goals

    def order(self, action: str, robots: Iterable[str]) -> str:
        if action not in ACTIONS:
            raise ValueError(f"unknown explore action {action!r}; use one of {ACTIONS}")
        ids = set(robots)
        if action == "start":
            self.exploring |= ids
            self.homing -= ids
            self.done = False
            self._empty_rounds = 0
            self._last = -math.inf  # plan at the next tick
            for rid in ids:
                self._banned.pop(rid, None)
        elif action == "stop":
            self.exploring -= ids
            self.homing -= ids
        else:
            self.exploring -= ids
            self.homing |= ids
        for rid in ids:
            self.goals.pop(rid, None)
        return f"explore {action}: {', '.join(sorted(ids)) or 'no robots'}"

    def due(self, now: float) -> bool:
        return now - self._last >= self.period_s

    def update(
        self,
        now: float,
        stamp: float,
        grid: OccupancyGrid | None,
        robots: Mapping[str, RobotPlace],
    ) -> list[ExploreGoal]:
        """The orders of this round, one per robot exploring, homing or just stopped."""
        self._last = now
        self.rounds += 1
        orders: dict[str, tuple[str, float, float]] = {}
        for rid in self.homing:
            orders[rid] = ("home", 0.0, 0.0)
        placed = {
            rid: r
            for rid, r in robots.items()
            if rid in self.exploring and r.transform is not None and r.position is not None
        }
        for rid in self.exploring - set(placed):
            orders[rid] = ("own", 0.0, 0.0)
        if placed and grid is not None:
            orders.update(self._assign(now, grid, placed))
        return self._changed(orders, stamp)

    def _assign(
        self, now: float, grid: OccupancyGrid, placed: Mapping[str, RobotPlace]
    ) -> dict[str, tuple[str, float, float]]:
        if grid.origin_yaw != 0.0:
            raise ValueError("the global map must be axis-aligned (origin yaw 0)")
        origin = (grid.origin_x, grid.origin_y)
        fs = find_frontiers(
            grid.data, grid.resolution, origin, sensor_range=self.sensor_range, free_max=FREE_MAX
        )
        fs = [f for f in fs if f.gain >= self.min_gain]
        self.frontiers = len(fs)
        free = (grid.data >= 0) & (grid.data <= FREE_MAX)
        occupied = grid.data >= OCCUPIED_MIN
        points = [(f.x, f.y) for f in fs]
        costs: dict[str, NDArray[np.float64]] = {}
        for rid, r in placed.items():
            assert r.position is not None
            own = None
            if self.foreign_cost > 0.0:
                self.territory.observe(rid, occupied, grid.resolution, origin, r.position)
                own = self.territory.mask(rid, free.shape, origin, grid.resolution)
            costs[rid] = np.array(
                path_costs(
                    free,
                    grid.resolution,
                    origin,
                    r.position,
                    points,
                    blocked=occupied,
                    own=own,
                    foreign_cost=self.foreign_cost,
                ),
                dtype=np.float64,
            )
        committed = self._live_goals(points, placed)
        for rid, i in sorted(committed.items()):
            if self._stalled(rid, float(costs[rid][i]), now):
                del committed[rid]
                self._banned.setdefault(rid, []).append(self.goals[rid])
                self.given_up += 1
        if points:
            xy = np.asarray(points, dtype=np.float64)
            for rid, gone in self._banned.items():
                if rid in costs:
                    for gx, gy in gone:
                        near = np.hypot(xy[:, 0] - gx, xy[:, 1] - gy) <= self.keep_radius
                        costs[rid][near] = math.inf
        given = assign(
            fs,
            {rid: c.tolist() for rid, c in costs.items()},
            cost_weight=self.cost_weight,
            discount_radius=self.discount_radius,
            committed=committed,
        )
        out: dict[str, tuple[str, float, float]] = {}
        if not given:
            self.last_reason = (
                f"{len(fs)} frontiers, none reachable from "
                + ", ".join(
                    f"{rid} at ({r.position[0]:.1f}, {r.position[1]:.1f})"
                    for rid, r in placed.items()
                    if r.position is not None
                )
                + f" on a {grid.data.shape[1]}x{grid.data.shape[0]} map at"
                f" ({grid.origin_x:.1f}, {grid.origin_y:.1f})"
            )
            self._empty_rounds += 1
            if self._empty_rounds >= self.done_rounds:
                self.done = True
                # nothing left at all: stop; only unreachable ones (seen through a window,
                # or a gap the global map does not connect yet): each robot finishes its
                # own frontiers and stops itself when its own map has none left
                mode = "own" if fs else "stop"
                for rid in placed:
                    out[rid] = (mode, 0.0, 0.0)
                self.exploring -= set(placed)
            return out
        self._empty_rounds = 0
        for a in given:
            tf = placed[a.robot_id].transform
            assert tf is not None
            goal = a.goal
            kept = committed.get(a.robot_id)
            if kept is not None and points[kept] == a.goal:
                goal = self.goals[a.robot_id]  # the same order as before
            else:
                self.reassigned += 1
                self._progress[a.robot_id] = (a.cost, now)
            ((gx, gy),) = tf.inverse().apply(np.array([goal]))
            out[a.robot_id] = ("goal", float(gx), float(gy))
            self.goals[a.robot_id] = goal
        for rid in set(placed) - {a.robot_id for a in given}:
            self.goals.pop(rid, None)
            out[rid] = ("own", 0.0, 0.0)  # more robots than frontiers: explore alone
        return out

    def _stalled(self, rid: str, cost: float, now: float) -> bool:
        """Whether ``rid``'s kept goal, now ``cost`` away, is to be given up."""
        best, since = self._progress.get(rid, (math.inf, now))
        if cost < best - self.stall_distance:
            self._progress[rid] = (cost, now)
            return False
        if now - since >= self.stall_s:
            self._progress.pop(rid, None)
            return True
        return False

    def _live_goals(
        self, points: list[tuple[float, float]], placed: Mapping[str, RobotPlace]
    ) -> dict[str, int]:
        """Robot -> the frontier its last goal still stands for (the nearest within
        ``keep_radius``), unless the robot is already there."""
        if not points:
            return {}
        xy = np.asarray(points, dtype=np.float64)
        out: dict[str, int] = {}
        for rid, g in self.goals.items():
            pos = placed[rid].position if rid in placed else None
            if pos is None or math.hypot(pos[0] - g[0], pos[1] - g[1]) <= self.arrive_radius:
                continue
            d = np.hypot(xy[:, 0] - g[0], xy[:, 1] - g[1])
            i = int(np.argmin(d))
            if d[i] <= self.keep_radius:
                out[rid] = i
        return out

    def _changed(
        self, orders: Mapping[str, tuple[str, float, float]], stamp: float
    ) -> list[ExploreGoal]:
        """Every current order (sent each round, so a robot that missed one catches up); a
        new ``seq`` only when the order changed (the robot ignores what it has seen)."""
        for rid, (mode, x, y) in orders.items():
            old = self._orders.get(rid)
            if old is not None and old.mode == mode and math.hypot(old.x - x, old.y - y) < 0.3:
                continue
            self._seq += 1
            self._orders[rid] = ExploreGoal(rid, stamp, self._seq, mode, x, y)
        return [self._orders[rid] for rid in sorted(orders)]

    def counters(self) -> dict[str, int]:
        return {
            "explore_robots": len(self.exploring),
            "explore_frontiers": self.frontiers,
            "explore_done": int(self.done),
            "explore_rounds": self.rounds,
            "explore_reassigned": self.reassigned,
            "explore_given_up": self.given_up,
        }
