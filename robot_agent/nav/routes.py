"""Automatic routes through any world: where to go next, and how to get there.

:class:`CoverageExplorer` picks the next goal the way a frontier explorer would, but with
the world known. Unseen means not yet passed by a beam of the robot's
:class:`~robot_agent.nav.coverage.CoverageMap`. Candidate spots are open cells (free, with
clearance, reachable) with much unseen free space around them; they are judged by what the
sensor would really see from there (ray-cast: walls and clutter hide things), and the best
few are planned with A* and valued by what the whole route would uncover per metre
(``gain / (length + distance_offset)``: a long route through new ground beats a short hop).
When nothing worth a trip is left the robot patrols: random far goals. The next route is
appended before the robot reaches its goal, so it does not stop there.

:class:`~robot_agent.sim.autopilot.Autopilot` drives these routes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from robot_agent.errors import PlanningError
from robot_agent.nav.coverage import CoverageMap
from robot_agent.nav.follower import FollowerLimits
from robot_agent.nav.planner import GridPlanner

__all__ = ["CoverageExplorer", "RouteSpec"]

log = logging.getLogger(__name__)

Pose = tuple[float, float, float]


@dataclass(frozen=True)
class RouteSpec:
    """How automatic routes are made (speeds and turn rates are in ``limits``)."""

    limits: FollowerLimits = field(default_factory=FollowerLimits)
    sensor_range: float = 4.0  # m: what counts as "seen" for coverage
    observe_period: float = 0.5  # s between coverage updates
    gain_radius: float = 2.0  # m: unseen space counted around a candidate goal
    min_gain: float = 1.0  # m^2 of unseen free space that makes a goal worth a trip
    min_goal_distance: float = 1.0  # m
    distance_offset: float = 12.0  # m: route value = gain / (path length + this)
    margin: float = 0.1  # m of clearance beyond the robot's radius
    planning_cell: float = 0.1  # m
    candidates: int = 8  # goals planned with A* per choice
    chain_distance: float = 1.0  # m before a goal at which the next route is appended
    stuck_time: float = 4.0  # s without progress before a replan
    stuck_distance: float = 0.15  # m that count as progress


def _along(path: NDArray[np.float64], spacing: float) -> tuple[NDArray[np.float64], ...]:
    """Points every ``spacing`` metres along a polyline (ends included)."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    cum = np.concatenate(([0.0], np.cumsum(seg)))
    s = np.append(np.arange(0.0, cum[-1], spacing), cum[-1])
    return np.interp(s, cum, path[:, 0]), np.interp(s, cum, path[:, 1])


class CoverageExplorer:
    """Chooses goals that uncover the most unseen free space per metre of travel."""

    def __init__(
        self,
        planner: GridPlanner,
        coverage: CoverageMap,
        rng: np.random.Generator,
        spec: RouteSpec,
    ) -> None:
        self.planner = planner
        self.coverage = coverage
        self.rng = rng
        self.spec = spec
        self._gx, self._gy = planner.centres()
        # the world cell under each planning cell's centre (works for rotated maps too)
        self._wrow, self._wcol, self._inside = planner.world.cell_index(self._gx, self._gy)
        self._cell_area = planner.cell * planner.cell
        self.patrolling = False

    def _unseen(self) -> NDArray[np.float32]:
        """1 where the world cell under a planning cell's centre is unseen free space."""
        unseen = self.coverage.unseen_free()[self._wrow, self._wcol] & self._inside
        return unseen.astype(np.float32)

    def _gain(self, unseen: NDArray[np.float32]) -> NDArray[np.float32]:
        """Unseen free area (m^2) within ``gain_radius`` of every planning cell."""
        r = max(1, round(self.spec.gain_radius / self.planner.cell))
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        summed = cv2.filter2D(unseen, -1, disc.astype(np.float32), borderType=cv2.BORDER_CONSTANT)
        return np.asarray(summed * np.float32(self._cell_area), dtype=np.float32)

    def next_path(self, pose: Pose) -> NDArray[np.float64] | None:
        """Waypoints to the next goal, or None when the robot cannot plan from here."""
        p, sp = self.planner, self.spec
        x, y = pose[0], pose[1]
        try:
            start = p.snap(x, y, "robot")
        except PlanningError as e:
            log.debug("no plan from here: %s", e)
            return None
        reach = (p.labels == p.labels[start]) & p.open
        dist = np.hypot(self._gx - x, self._gy - y)
        ok = reach & (dist >= sp.min_goal_distance)
        unseen = self._unseen()
        gain = self._gain(unseen)
        worth = ok & (gain >= sp.min_gain)
        self.patrolling = not worth.any()
        if self.patrolling:
            return self._patrol(pose, ok)
        score = np.where(worth, gain / (dist + sp.distance_offset), -1.0)
        score *= 1.0 + 0.05 * self.rng.random(score.shape)  # break ties, vary routes
        # the best-looking spots, at least a metre apart ...
        spots: list[tuple[int, int]] = []
        taken = np.zeros(score.shape, dtype=bool)
        k = max(1, round(1.0 / p.cell))
        for flat in np.argsort(score, axis=None)[::-1][: 400 * sp.candidates]:
            r, c = divmod(int(flat), p.cols)
            if score[r, c] <= 0 or taken[r, c]:
                continue
            taken[max(0, r - k) : r + k + 1, max(0, c - k) : c + k + 1] = True
            spots.append((r, c))
            if len(spots) >= 6 * sp.candidates:
                break
        # ... judged by what the sensor would really see from there (walls, clutter) ...
        cov = self.coverage
        seen_from = [
            cov.visible_unseen(float(self._gx[r, c]), float(self._gy[r, c])) for r, c in spots
        ]
        ranked = sorted(
            range(len(spots)),
            key=lambda i: -seen_from[i] / (float(dist[spots[i]]) + sp.distance_offset),
        )
        # ... and the few best routed (quick estimates), valued by what the whole route would
        # uncover per metre; the winner is then planned properly
        options: list[tuple[float, int]] = []
        for i in ranked:
            if seen_from[i] < sp.min_gain or len(options) >= sp.candidates:
                break
            r, c = spots[i]
            rough = p.estimate((x, y), (float(self._gx[r, c]), float(self._gy[r, c])))
            if rough is None:
                continue
            xs, ys = _along(rough, 1.0)
            value = cov.visible_unseen(xs, ys, beams=60) / (
                p.path_length(rough) + sp.distance_offset
            )
            options.append((value, i))
        for _, i in sorted(options, reverse=True):
            r, c = spots[i]
            try:
                return p.plan((x, y), (float(self._gx[r, c]), float(self._gy[r, c])))
            except PlanningError:
                continue
        self.patrolling = True
        return self._patrol(pose, ok)

    def _patrol(self, pose: Pose, ok: NDArray[np.bool_]) -> NDArray[np.float64] | None:
        rows, cols = np.nonzero(ok)
        if rows.size == 0:
            return None
        for _ in range(8):
            i = int(self.rng.integers(rows.size))
            goal = (float(self._gx[rows[i], cols[i]]), float(self._gy[rows[i], cols[i]]))
            try:
                return self.planner.plan((pose[0], pose[1]), goal)
            except PlanningError:
                continue
        return None
