"""Hector-style SLAM, one scan at a time (Kohlbrecher et al. 2011, plus what RPLIDAR
robots need). Per scan:

1. check the gap since the last scan's stamp (:mod:`robot_agent.slam.stamps`: a gap that
   is <= 0, shorter than the scan took, or far from the median gap is counted and
   replaced by the median), then predict the pose and velocity over it (constant
   velocity from the last two matched poses, or the odometry increment);
2. turn the valid beams into base-frame points, de-skewed with that velocity;
3. try a fan of headings around the prediction on the coarsest level (a changing turn
   rate is what the prediction gets wrong), then Gauss-Newton match against the
   multi-resolution map, coarse to fine;
4. de-skew again with the motion from the last pose to the matched one (the mean
   velocity of the interval the scan was measured in) and refine on the finest level;
5. if the scan then disagrees with the map (or, after a long gap or a big predicted
   motion, does not agree excellently), run the correlative recovery search and keep
   its best refined candidate only when that agrees clearly better and lies within the
   motion possible since the last scan (with odometry, also when the match lies outside
   the odometry's covariance: a candidate within it may then replace a match that agrees
   about as well, so a turn the wheels measured is not thrown away); after a long gap or
   a big predicted step, also branch and bound over that window with Gauss-Newton
   without the prior from its optimum, kept when more of the scan agrees there (the
   search over the gap: a log that kept one scan per metre stalls in corridors without);
6. covariance sigma^2 H^-1 and degeneracy from the Hessian;
7. insert the scan into every level if the robot moved or turned enough since the last
   insertion (turning only until it has turned ``update_sweep`` in place: a lidar that
   sees all around has then seen everything from there, and each further insertion of the
   same view writes the match's error into the map, so that a robot spinning in place for
   minutes turns its own map frame).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import Pose, compose, exp, relative, transform_points, wrap
from robot_agent.slam.branch_bound import MatchGrid, Window, search
from robot_agent.slam.config import SlamConfig
from robot_agent.slam.grid import LogOddsGrid
from robot_agent.slam.heading import heading_search
from robot_agent.slam.maps import MultiResolutionMap
from robot_agent.slam.matcher import LevelMatch, Steps, fit_cost, match_level, match_levels
from robot_agent.slam.motion import MotionModel, Prediction
from robot_agent.slam.quality import (
    Agreement,
    agreement,
    covariance,
    degeneracy,
    surface_degeneracy,
)
from robot_agent.slam.recovery import correlative_search
from robot_agent.slam.result import SlamResult
from robot_agent.slam.scan import Points, Scan, scan_points
from robot_agent.slam.stamps import Interval, StampGuard
from robot_agent.slam.state import SlamState

__all__ = ["HectorSlam", "SlamResult"]

F64 = NDArray[np.float64]
Twist = tuple[float, float, float]
_ODOMETRY_CHI2 = 16.27  # chi^2 of 3 dof at 0.999: a match this far from the odometry
# (in its Mahalanobis distance) has thrown away motion the wheels measured
_SKEW_TOLERANCE = 0.25  # re-de-skew when beams would move by more than this many cells
_REACH_SLACK_CELLS = 2.0  # the motion possible in a gap, plus the matcher's noise: cells
_REACH_SLACK_ANGLE = 0.05  # ... and radians


@dataclass(frozen=True)
class _Match:
    level: LevelMatch
    xy: F64  # the points, de-skewed with ``twist``
    twist: Twist | None  # the velocity the scan was de-skewed with
    iterations: int
    blind: tuple[float, float] | None  # the degenerate axis the scan was not trusted along


class HectorSlam:
    def __init__(
        self, config: SlamConfig | None = None, *, clock: Callable[[], float] = time.perf_counter
    ) -> None:
        self.config = c = config if config is not None else SlamConfig()
        self._clock = clock
        self._map = MultiResolutionMap(c, (c.initial_pose[0], c.initial_pose[1]))
        self._motion = MotionModel(c)
        self._stamps = StampGuard(c.stamp_tolerance, c.stamp_spread)
        self._time = 0.0  # the motion model's clock: the sum of the believed gaps
        self._pose: Pose = self._motion.pose
        self._cov: F64 = np.zeros((3, 3))
        self._last_insert: Pose | None = None
        self._swept = 0.0  # rad turned by insertions since the last one made for moving
        self._surface: tuple[float, tuple[float, float]] | None = None  # of the current scan
        self._steps = [
            Steps(
                c.max_iterations_fine if i == 0 else c.max_iterations_coarse,
                (c.converge_cells if i == 0 else c.converge_cells_coarse) * c.resolution * 2**i,
                (c.converge_angle if i == 0 else c.converge_angle_coarse) * 2**i,
                c.max_step_cells * c.resolution * 2**i,
                c.max_step_angle,
            )
            for i in range(c.levels)
        ]
        self.scans = 0
        self.map_updates = 0
        self.recoveries = 0
        self.wide_recoveries = 0  # of them, by the wide search when lost
        self.gap_recoveries = 0  # of them, by the search over a long gap

    # -- public state --------------------------------------------------------------------
    @property
    def pose(self) -> Pose:
        return self._pose

    @property
    def covariance(self) -> F64:
        return self._cov.copy()

    @property
    def map(self) -> MultiResolutionMap:
        return self._map

    def stamp_faults(self) -> dict[str, int]:
        """How many gaps between scan stamps were not believed, by fault."""
        return dict(self._stamps.faults)

    def occupancy(self) -> tuple[NDArray[np.int8], float, tuple[float, float]]:
        """The finest level as int8 (-1 unknown, else occupancy probability 0..100), its
        resolution and the world position of cell (0, 0)'s lower-left corner (row 0 is the
        bottom row)."""
        return self._map.occupancy()

    # -- the per-scan step --------------------------------------------------------------
    def update(self, scan: Scan, odometry: Pose | None = None) -> SlamResult:
        """Match one scan and, if the robot moved enough, add it to the map. Internally a
        scan is matched at the middle of its beams' times (where a wrong velocity guess
        bends the de-skewed scan instead of shifting it, so velocities estimated from
        matched poses do not feed back into them); the pose reported is at the stamp.
        The stamp is only believed as far as :class:`StampGuard` does: the motion model
        runs on the believed gaps."""
        c = self.config
        t_start = self._clock()
        timings: dict[str, float] = {}
        raw = scan_points(scan, c.min_range, c.max_range, c.sensor_pose)
        lead = raw.centre
        pts = raw.recentred()
        interval = self._stamps.check(scan.stamp, raw.span)
        if interval is not None:
            self._time += interval.dt
        pred = self._motion.predict(self._time - lead, odometry)
        if interval is not None and interval.fault == "off_median" and interval.gap > interval.dt:
            # a pause may be real: predicted over one period, but whatever motion the
            # match finds is spread over the time claimed (velocity, de-skew)
            self._time += interval.gap - interval.dt
        t_ref = self._time - lead
        twist = pred.twist if c.deskew and pts.dt is not None else None
        xy = pts.deskewed(twist)
        if self._last_insert is None or len(pts) < c.min_points:
            return self._finish(
                scan.stamp, interval, lead, pred, xy, None, None, False, timings, t_start, odometry
            )
        t0 = self._clock()
        self._surface = surface_degeneracy(xy)
        match = self._match(xy, twist, pred.pose, pred, search=True)
        match = self._deskew_again(pts, match, pred, t_ref)
        quality = self._agreement(match.xy, match.level.pose)
        timings["match"] = self._clock() - t0
        recovered = False
        poor = quality.poor(c.recovery_threshold, self._min_known(pts))
        excellent = quality.fraction >= c.recovery_excellent
        against = self._against_odometry(match.level.pose, pred)
        impossible = not self._reachable(match.level.pose, self._reach(interval))
        held: _Match | None = None
        if c.recovery and (
            impossible or poor or against or (not excellent and self._big_motion(pred, interval))
        ):
            t0 = self._clock()
            found = self._recover(pts, pred, match, quality, t_ref, interval, against, impossible)
            timings["recovery"] = self._clock() - t0
            if found is not None:
                match, quality = found
                recovered = True
            elif impossible:  # nothing the robot could have reached fits: hold the prediction
                held = match
        if c.gap_search and self._big_motion(pred, interval):
            t0 = self._clock()
            gap = self._search_gap(pts, pred, match, t_ref)
            timings["gap_search"] = self._clock() - t0
            if gap is not None and self._reachable(gap[0].level.pose, self._reach(interval)):
                match, quality = gap
                recovered = True
                held = None
                self.gap_recoveries += 1
        lost = self._big_motion(pred, interval) and quality.poor(
            c.recovery_threshold, self._min_known(pts)
        )
        if c.lost_search and lost:  # beyond the recovery window: search wide
            t0 = self._clock()
            found = self._search_wide(pts, pred, quality, t_ref)
            timings["lost_search"] = self._clock() - t0
            if found is not None:
                match, quality = found
                recovered = True
                held = None
                self.wide_recoveries += 1
        if held is not None:  # not matched, not inserted: the map keeps no impossible scan
            return self._finish(
                scan.stamp,
                interval,
                lead,
                pred,
                held.xy,
                None,
                None,
                False,
                timings,
                t_start,
                odometry,
                insert=False,
            )
        return self._finish(
            scan.stamp,
            interval,
            lead,
            pred,
            match.xy,
            match,
            quality,
            recovered,
            timings,
            t_start,
            odometry,
        )

    # -- steps ----------------------------------------------------------------------------
    def _match(
        self,
        xy: F64,
        twist: Twist | None,
        start: Pose,
        pred: Prediction,
        *,
        search: bool,
        coarsest: int | None = None,
    ) -> _Match:
        """Rigid coarse-to-fine match of the de-skewed points ``xy`` from ``start`` (with
        ``search``, first turned to the best heading on the coarsest level). When the scan
        already fits the finest level well at the start (the usual case at 5-10 Hz with a
        constant-velocity prediction) the coarse levels are skipped: they only widen the
        basin, and their optimum is a few centimetres off the fine one."""
        c = self.config
        levels = self._map.levels
        prior = pred.prior
        blind = self._blind_axis(xy, start) if prior is not None else None
        fits = c.coarse_skip < 1.0 and agreement(levels[0], xy, start).fraction >= c.coarse_skip
        if search and c.heading_search > 0.0 and not fits:  # a fitting prediction is right
            start = heading_search(levels[-1], xy, start, c.heading_search)
            fits = c.coarse_skip < 1.0 and agreement(levels[0], xy, start).fraction >= c.coarse_skip
        fine_only = fits
        top = 0 if fine_only else coarsest
        m, n = match_levels(
            levels, xy, start, self._steps, prior, top, 0, blind, c.match_occupied_only
        )
        return _Match(m, xy, twist, n, blind)

    def _deskew_again(self, pts: Points, match: _Match, pred: Prediction, stamp: float) -> _Match:
        """De-skew with the motion from the last pose to the matched one and refine on the
        finest level, while that moves the beams by more than a fraction of a cell."""
        c = self.config
        if not c.deskew or pts.dt is None:
            return match
        reach = float(np.sqrt((pts.xy * pts.xy).sum(axis=0)).max())
        tol = _SKEW_TOLERANCE * c.resolution
        for _ in range(c.deskew_iterations):
            twist = self._motion.interval_twist(stamp, match.level.pose)
            if twist is None:
                break
            old = match.twist or (0.0, 0.0, 0.0)
            shift = pts.span * (
                math.hypot(twist[0] - old[0], twist[1] - old[1]) + abs(twist[2] - old[2]) * reach
            )
            if shift < tol:
                break
            xy = pts.deskewed(twist)
            m = match_level(
                self._map.levels[0],
                xy,
                match.level.pose,
                self._steps[0],
                pred.prior,
                blind=match.blind,
                occupied_only=c.match_occupied_only,
            )
            match = _Match(m, xy, twist, match.iterations + m.iterations, match.blind)
        return match

    def _blind_axis(self, xy: F64, pose: Pose) -> tuple[float, float] | None:
        """The world direction the scan's surfaces cannot fix (a corridor's axis), if the
        scan is degenerate: there the prior (constant velocity, odometry) holds the pose
        instead of the map's cell pattern, which would otherwise pull it along."""
        ratio, axis = self._surface if self._surface is not None else surface_degeneracy(xy)
        if ratio >= self.config.degenerate_ratio:
            return None
        cth, sth = math.cos(pose[2]), math.sin(pose[2])
        return (cth * axis[0] - sth * axis[1], sth * axis[0] + cth * axis[1])

    def _agreement(self, xy: F64, pose: Pose) -> Agreement:
        return agreement(self._map.levels[min(1, len(self._map.levels) - 1)], xy, pose)

    def _min_known(self, pts: Points) -> int:
        return max(self.config.min_points, len(pts) // 4)

    def _big_motion(self, pred: Prediction, interval: Interval | None) -> bool:
        """The prediction is far from the last pose, or the last scan is old (by the
        believed gap or the claimed one): the robot may be beyond the matcher's basin,
        where a wrong velocity guess leaves it in a wrong local optimum (along a
        corridor)."""
        c = self.config
        if (
            pred.source != "odometry"
            and interval is not None
            and interval.possible > c.recovery_gap
        ):
            return True  # (odometry measured the motion over the gap, however long it was)
        d = relative(self._motion.pose, pred.pose)
        return math.hypot(d[0], d[1]) > c.recovery_motion_xy or abs(d[2]) > c.recovery_motion_theta

    def _recover(
        self,
        pts: Points,
        pred: Prediction,
        current: _Match,
        agree: Agreement,
        stamp: float,
        interval: Interval | None,
        against: bool = False,
        impossible: bool = False,
    ) -> tuple[_Match, Agreement] | None:
        """Correlative search around the prediction (stretched to cover the last pose when
        the velocity extrapolated far); each candidate is refined by Gauss-Newton with the
        prior. The one with the lowest objective (fit plus prior distance) among those
        within the motion possible since the last scan (and, with odometry, within the
        odometry's covariance) replaces the current match only if
        the scan agrees with the map clearly better there (by ``recovery_margin`` of its
        points): a gap never moves a well-matched pose along a corridor. A current match
        the robot could not have reached (``impossible``) is no baseline: the best candidate
        within reach replaces it, however well it agrees."""
        c = self.config
        last = self._motion.pose
        d = relative(last, pred.pose)
        centre = compose(last, (d[0] / 2, d[1] / 2, d[2] / 2))
        reach = self._reach(interval)
        wxy = min(c.recovery_window_xy + math.hypot(d[0], d[1]) / 2, reach[0])
        wth = min(c.recovery_window_theta + abs(d[2]) / 2, reach[1])
        level = min(1, len(self._map.levels) - 1)
        twist = pred.twist if c.deskew and pts.dt is not None else None
        xy0 = pts.deskewed(twist)
        cands = correlative_search(
            self._map.levels[level], xy0, centre, wxy, wth, c.recovery_candidates
        )
        sigma2 = current.level.sigma2
        best: _Match | None = None
        best_cost = math.inf if impossible else self._objective(current, pred, sigma2)
        for cand in cands:
            m = self._match(xy0, twist, cand.pose, pred, search=False, coarsest=level)
            m = self._deskew_again(pts, m, pred, stamp)
            if not self._reachable(m.level.pose, reach):
                continue  # farther than the robot could have moved
            if self._against_odometry(m.level.pose, pred):
                continue  # the wheels say the robot did not move there
            cost = self._objective(m, pred, sigma2)
            if cost < best_cost:
                best, best_cost = m, cost
        if best is None:
            return None
        q = self._agreement(best.xy, best.level.pose)
        if impossible:
            return best, q
        moved = relative(current.level.pose, best.level.pose)
        if math.hypot(moved[0], moved[1]) < 2 * c.resolution and abs(moved[2]) < 0.01:
            return None  # the same optimum
        need = agree.fraction + (-c.recovery_margin if against else c.recovery_margin)
        if q.fraction < need:
            return None
        return best, q

    def _search_gap(
        self, pts: Points, pred: Prediction, current: _Match, stamp: float
    ) -> tuple[_Match, Agreement] | None:
        """The robot may have moved beyond the matcher's basin since the last scan (a long
        gap, a big predicted step): branch and bound over the recovery window (from the
        last pose to twice the predicted step, plus ``recovery_window_xy`` / ``_theta``)
        on the finest level pooled to twice its cells, the scan thinned to
        ``lost_points``; then Gauss-Newton from the optimum WITHOUT the prior (after a
        long gap the prediction says little: a prior holds the pose where the velocity of
        the last step put it, and along a corridor the scan cannot pull it away). The
        result replaces the match from the prediction only if more of the scan agrees with
        the finest level there: where the window has many near-equal optima (a corridor)
        the sharper one wins, and a well-matched pose never moves to one that is merely as
        good. (On aces, of the 40 scans where the two disagreed, this picked the one
        nearer the truth 35 times; the fit cost 34, the search's own score 31.)"""
        c = self.config
        lv = self._map.levels[0]
        last = self._motion.pose
        d = relative(last, pred.pose)
        centre = compose(last, (d[0] / 2, d[1] / 2, d[2] / 2))
        window = Window(
            c.recovery_window_xy + math.hypot(d[0], d[1]) / 2,
            c.recovery_window_theta + abs(d[2]) / 2,
        )
        twist = pred.twist if c.deskew and pts.dt is not None else None
        xy = pts.deskewed(twist)
        sub = xy[:, np.linspace(0, xy.shape[1] - 1, min(c.lost_points, xy.shape[1])).astype(int)]
        grid = self._search_grid(lv, centre, window.xy, sub)
        cand = search(grid, sub, centre, window, 0.0)
        if cand is None:
            return None
        free = Prediction(cand.pose, pred.twist, None, "gap")
        m = self._match(
            xy, twist, cand.pose, free, search=False, coarsest=min(1, len(self._map.levels) - 1)
        )
        m = self._deskew_again(pts, m, free, stamp)
        moved = relative(current.level.pose, m.level.pose)
        if math.hypot(moved[0], moved[1]) < 2 * c.resolution and abs(moved[2]) < 0.01:
            return None  # the same optimum
        if (
            agreement(lv, m.xy, m.level.pose).fraction
            <= agreement(lv, current.xy, current.level.pose).fraction
        ):
            return None
        return m, self._agreement(m.xy, m.level.pose)

    @staticmethod
    def _search_grid(lv: LogOddsGrid, centre: Pose, wxy: float, pts: F64) -> MatchGrid:
        """The finest level pooled 2 x 2 for branch and bound, cut to the cells the
        points can reach from the window (the whole map costs its area on every scan)."""
        reach = wxy + float(np.hypot(pts[0], pts[1]).max(initial=0.0)) + 2 * lv.resolution
        res = lv.resolution
        h, w = lv.data.shape
        c0 = max(0, math.floor((centre[0] - reach - lv.origin[0]) / res) // 2 * 2)
        r0 = max(0, math.floor((centre[1] - reach - lv.origin[1]) / res) // 2 * 2)
        c1 = min(w, math.ceil((centre[0] + reach - lv.origin[0]) / res) + 1)
        r1 = min(h, math.ceil((centre[1] + reach - lv.origin[1]) / res) + 1)
        c0, r0 = min(c0, (w - 1) // 2 * 2), min(r0, (h - 1) // 2 * 2)  # off the map: a corner
        c1, r1 = max(c1, c0 + 1), max(r1, r0 + 1)
        org = (lv.origin[0] + c0 * res, lv.origin[1] + r0 * res)
        margin = math.ceil(wxy / (2 * res)) + 1
        data = np.asarray(lv.data[r0:r1, c0:c1], dtype=np.float32)
        return MatchGrid.from_log_odds(data, res, org, 5, 2, margin)

    def _search_wide(
        self, pts: Points, pred: Prediction, agree: Agreement, stamp: float
    ) -> tuple[_Match, Agreement] | None:
        """Lost: branch and bound over +-``lost_window_xy`` and +-``lost_window_theta``
        around the prediction on the finest level pooled to twice its cells (as loop
        closure searches submaps), the scan thinned to ``lost_points`` (the budget: the
        search is exact within the window, its cost grows with points x window), then
        Gauss-Newton from the optimum WITHOUT the prior (the prediction is what was lost).
        It replaces the match only if clearly more of the scan agrees there
        (``recovery_margin``) and it no longer agrees poorly; the motion-reach and the
        odometry gates of the recovery search do not apply (large motion is the case)."""
        c = self.config
        lv = self._map.levels[0]
        twist = pred.twist if c.deskew and pts.dt is not None else None
        xy = pts.deskewed(twist)
        sub = xy[:, np.linspace(0, xy.shape[1] - 1, min(c.lost_points, xy.shape[1])).astype(int)]
        margin = math.ceil(c.lost_window_xy / (2 * lv.resolution)) + 1
        grid = MatchGrid.from_log_odds(
            np.asarray(lv.data, dtype=np.float32), lv.resolution, lv.origin, 5, 2, margin
        )
        cand = search(
            grid, sub, pred.pose, Window(c.lost_window_xy, c.lost_window_theta), c.lost_min_score
        )
        if cand is None:
            return None
        free = Prediction(cand.pose, pred.twist, None, "lost")
        m = self._match(
            xy, twist, cand.pose, free, search=False, coarsest=min(1, len(self._map.levels) - 1)
        )
        m = self._deskew_again(pts, m, free, stamp)
        q = self._agreement(m.xy, m.level.pose)
        if q.fraction < agree.fraction + c.recovery_margin or q.poor(
            c.recovery_threshold, self._min_known(pts)
        ):
            return None
        return m, q

    def _against_odometry(self, pose: Pose, pred: Prediction) -> bool:
        """Whether ``pose`` lies outside the odometry prediction's covariance."""
        if pred.source != "odometry" or pred.prior is None:
            return False
        mu = pred.prior.mean
        e = np.array([pose[0] - mu[0], pose[1] - mu[1], wrap(pose[2] - mu[2])])
        return float(e @ pred.prior.information @ e) > _ODOMETRY_CHI2

    def _reach(self, interval: Interval | None) -> tuple[float, float]:
        """How far (m, rad) the robot may have moved since the last scan: its speed limits
        over the longest time the gap may have lasted, plus the matcher's noise. A stamp
        that stalls, runs back or is random says nothing about the time: nothing is then
        out of reach (the recovery's search window still bounds where it looks)."""
        c = self.config
        t = interval.possible if interval is not None else math.inf
        if not math.isfinite(t):
            return (math.inf, math.inf)
        return (
            c.max_speed * t + _REACH_SLACK_CELLS * c.resolution,
            c.max_turn_rate * t + _REACH_SLACK_ANGLE,
        )

    def _reachable(self, pose: Pose, reach: tuple[float, float]) -> bool:
        """Whether the robot could have moved from the last scan's pose to ``pose``."""
        step = relative(self._motion.pose, pose)
        return math.hypot(step[0], step[1]) <= reach[0] and abs(step[2]) <= reach[1]

    def _objective(self, m: _Match, pred: Prediction, sigma2: float) -> float:
        """What Gauss-Newton minimises, comparable between candidates: the scan's squared
        residuals over their variance plus the prior's Mahalanobis distance."""
        cost = fit_cost(self._map.levels[0], m.xy, m.level.pose, sigma2) / sigma2
        if pred.prior is not None:
            p, mu = m.level.pose, pred.prior.mean
            e = np.array([p[0] - mu[0], p[1] - mu[1], wrap(p[2] - mu[2])])
            cost += float(e @ pred.prior.information @ e)
        return cost

    def _finish(
        self,
        stamp: float,
        interval: Interval | None,
        lead: float,
        pred: Prediction,
        xy: F64,
        match: _Match | None,
        quality: Agreement | None,
        recovered: bool,
        timings: dict[str, float],
        t_start: float,
        odometry: Pose | None,
        *,
        insert: bool = True,
    ) -> SlamResult:
        c = self.config
        if match is not None:
            m = match.level
            pose = m.pose
            self._cov = covariance(
                m.hessian[:3, :3], m.sigma2, None if recovered else pred.prior, match.blind
            )
            deg = degeneracy(m.hessian[:3, :3], c.degenerate_ratio, self._surface, pose[2])
        else:
            pose = pred.pose
            if pred.prior is not None:
                self._cov = np.asarray(np.linalg.inv(pred.prior.information), dtype=np.float64)
            deg = None
        t_ref = self._time - lead
        mean = self._motion.interval_twist(t_ref, pose)
        twist = mean or pred.twist
        steady = interval is None or interval.fault is None
        ahead = twist if mean is None or not steady else self._motion.ahead_twist(t_ref, mean, lead)
        self._motion.correct(t_ref, pose, odometry)
        self._pose = compose(pose, exp(ahead, lead))
        self.scans += 1
        self.recoveries += int(recovered)
        updated = False
        why = self._insertion(pose)
        if insert and xy.shape[1] >= 3 and why is not None:
            t0 = self._clock()
            wx, wy = transform_points(pose, xy[0], xy[1])
            sensor = compose(pose, c.sensor_pose)
            if self._map.integrate((sensor[0], sensor[1]), wx, wy):
                last = self._last_insert
                turned = abs(relative(last, pose)[2]) if last is not None else 0.0
                self._swept = 0.0 if why == "moved" else self._swept + turned
                self._last_insert = pose
                self.map_updates += 1
                updated = True
            timings["map_update"] = self._clock() - t0
        timings["total"] = self._clock() - t_start
        return SlamResult(
            stamp=stamp,
            pose=self._pose,
            covariance=self._cov.copy(),
            twist=twist,
            degenerate=bool(deg.degenerate) if deg else False,
            degenerate_axis=deg.axis if deg else (1.0, 0.0),
            information_ratio=deg.ratio if deg else 0.0,
            match_score=quality.fraction if quality else 0.0,
            recovered=recovered,
            map_updated=updated,
            matched=match is not None,
            points=int(xy.shape[1]),
            iterations=match.iterations if match else 0,
            prediction=pred.source,
            timings=timings,
            stamp_fault=None if interval is None else interval.fault,
        )

    def _insertion(self, pose: Pose) -> str | None:
        """Why a scan at ``pose`` goes into the map: "moved" (``update_distance`` since the
        last insertion, or the first scan), "turned" (``update_angle`` since the last
        insertion, while the insertions made for turning since the last move add up to less
        than ``update_sweep``), or None. (The sweep is not kept in the state: after a
        resume the robot may insert one more turn around its spot.)"""
        last = self._last_insert
        if last is None:
            return "moved"
        c = self.config
        d = relative(last, pose)
        if math.hypot(d[0], d[1]) >= c.update_distance:
            return "moved"
        if abs(d[2]) >= c.update_angle and self._swept < c.update_sweep:
            return "turned"
        return None

    # -- persistence ------------------------------------------------------------------------
    def state(self) -> SlamState:
        """Everything needed to continue later, as a record."""
        return SlamState(
            config=self.config,
            origin=self.map.finest.origin,
            levels=[level.data.copy() for level in self.map.levels],
            pose=self.pose,
            covariance=self.covariance,
            last_insert=self._last_insert,
            motion=self._motion.state_dict(),
            stamps={**self._stamps.state_dict(), "time": self._time},
            scans=self.scans,
            map_updates=self.map_updates,
            recoveries=self.recoveries,
        )

    def state_dict(self) -> dict[str, Any]:
        """:meth:`state` as plain Python values and numpy arrays (stored with msgpack)."""
        return self.state().to_dict()

    @classmethod
    def from_state(cls, state: SlamState) -> HectorSlam:
        slam = cls(state.config)
        try:
            slam._motion.load_state_dict(dict(state.motion))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"SLAM state: bad motion state: {e}") from e
        if state.stamps is not None:
            try:
                slam._stamps.load_state_dict(state.stamps)
                slam._time = float(state.stamps.get("time", 0.0))
            except (TypeError, ValueError) as e:
                raise ValueError(f"SLAM state: bad stamps state: {e}") from e
        elif slam._motion.stamp is not None:
            slam._time = slam._motion.stamp
        for level, a in zip(slam.map.levels, state.levels, strict=True):
            level.data = a
            level.origin = state.origin
        slam._pose = state.pose
        slam._cov = state.covariance
        slam._last_insert = state.last_insert
        slam.scans, slam.map_updates = state.scans, state.map_updates
        slam.recoveries = state.recoveries
        return slam

    def resume_at(self, pose: Pose) -> None:
        """Continue the map from ``pose`` after a restart (where the robot stood when its
        last pose was kept): the old process's velocity and odometry reading are dropped,
        and the time since its last scan makes the next scan search around ``pose``."""
        self._pose = pose
        m = self._motion
        m.pose, m.twist, m.odometry, m.last_dt = pose, (0.0, 0.0, 0.0), None, None

    @classmethod
    def from_state_dict(cls, state: Mapping[str, Any]) -> HectorSlam:
        """Rebuild from :meth:`state_dict`; ValueError names what is missing or wrong."""
        return cls.from_state(SlamState.from_dict(state))
