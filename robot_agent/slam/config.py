"""Every tunable of the SLAM in one frozen dataclass (the ``[slam]`` table of a TOML file).

Units: metres, radians, seconds. Probabilities are converted to log-odds here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

__all__ = ["MotionModelName", "SlamConfig"]

MotionModelName = Literal["constant_velocity", "constant_step", "constant_position"]
_MOTION_MODELS = ("constant_velocity", "constant_step", "constant_position")

_POSITIVE = (
    "resolution",
    "initial_size",
    "grow_step",
    "max_size",
    "max_range",
    "max_speed",
    "max_turn_rate",
    "max_extrapolation",
    "prior_sigma_xy",
    "prior_sigma_theta",
    "odom_sigma_xy",
    "odom_sigma_theta",
    "converge_cells",
    "converge_angle",
    "converge_cells_coarse",
    "converge_angle_coarse",
    "max_step_angle",
    "max_step_cells",
    "recovery_window_xy",
    "recovery_window_theta",
    "recovery_motion_xy",
    "recovery_motion_theta",
    "recovery_gap",
    "update_sweep",
    "lost_window_xy",
    "lost_window_theta",
)
_NON_NEGATIVE = (
    "min_range",
    "free_margin",
    "grazing_cells",
    "outline_gap",
    "tail_cells",
    "odom_sigma_xy_per_m",
    "odom_sigma_theta_per_rad",
    "update_distance",
    "update_angle",
    "heading_search",
)


def _log_odds(p: float) -> float:
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class SlamConfig:
    # -- map -------------------------------------------------------------------------------
    resolution: float = 0.05  # finest cell size (m)
    levels: int = 3  # level i has cells of resolution * 2**i
    initial_size: float = 24.0  # side of the square map at start, centred on the start pose
    grow_step: float = 8.0  # the map grows by at least this much on the side that needs it
    max_size: float = 400.0  # no side grows beyond this; beams ending outside are dropped
    hit_probability: float = 0.9  # update of a beam's end cell (hector's node default)
    miss_probability: float = 0.4  # update of the cells a beam crosses
    log_odds_min: float = -2.0  # clamps, both sides (hector clamps only the top)
    log_odds_max: float = 3.5
    free_margin: float = 0.0  # beams mark cells free up to this short of their end (m)
    grazing_cells: float = 2.0  # ... and this many cells / sin(incidence) short of it, so
    # that a beam running along a wall does not erase it
    outline_gap: float = 1.0  # end points on one straight surface closer than this are
    # joined as hit (0: off), so walls seen at shallow angles are lines, not dots
    tail_cells: float = 0.0  # and this many cells behind a beam's end, not hit or crossed
    # by the scan, lose occupancy down to unknown (0: off): range noise puts end points
    # behind the wall, and nothing else ever lowers those cells, so the wall grows
    # backwards with the noise. With match_occupied_only (3.0 and true) the simulated A1's
    # map no longer shrinks (README, Targets: 10-min sim); off by default because FR079's
    # graph SLAM and the ring corridor got worse with them
    # -- scan ------------------------------------------------------------------------------
    min_range: float = 0.15
    max_range: float = 12.0  # beams at or beyond this are dropped (no-return, max-range)
    sensor_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the lidar in the base frame
    min_points: int = 20  # fewer valid beams: the scan is not matched (pose = prediction)
    deskew: bool = True  # move each beam to the stamp by the base's motion meanwhile
    deskew_iterations: int = 2  # re-de-skews with the matched motion (0: prediction only)
    # -- Gauss-Newton matching ---------------------------------------------------------------
    max_iterations_fine: int = 12
    max_iterations_coarse: int = 8
    converge_cells: float = 0.05  # stop when a step is below this many cells ...
    converge_angle: float = 1e-3  # ... and this many radians
    converge_cells_coarse: float = 0.25  # coarse levels only seed the next one: looser
    converge_angle_coarse: float = 4e-3  # (radians times 2**level)
    max_step_angle: float = 0.2  # per iteration (as hector)
    max_step_cells: float = 2.0  # per iteration, in cells of the level being matched
    heading_search: float = 0.25  # before matching, try headings within this of the
    # prediction on the coarsest level (rad; 0: off): a changing turn rate is what a
    # constant-velocity prediction gets wrong
    coarse_skip: float = 0.85  # match on the finest level only when this share of the scan
    # already agrees with it at the prediction (1: always coarse to fine, as hector)
    match_occupied_only: bool = False  # Gauss-Newton reads free cells as unknown: a
    # wall's profile is then the same on its seen side (free) and its unseen one, and noisy
    # points around it pull as hard from either side (with free < unknown the far walls,
    # whose points scatter most, pull the pose toward them: the map shrinks); the heading
    # fan, the recovery and the agreement still see free space. See tail_cells
    # -- motion ----------------------------------------------------------------------------
    motion_model: MotionModelName = "constant_velocity"  # constant_step: repeat the last
    # scan-to-scan motion (logs whose scans are spaced by distance, not time)
    max_speed: float = 2.0  # velocity estimates are clamped to these (m/s, rad/s)
    max_turn_rate: float = 6.0
    max_extrapolation: float = 2.0  # never extrapolate a velocity over more than this (s)
    stamp_tolerance: float = 1.3  # a gap between scan stamps outside [1/this, this] times
    # the median gap (or <= 0, or shorter than the scan took) is not believed: the motion
    # model uses the median instead (see robot_agent.slam.stamps)
    stamp_spread: float = 0.2  # ... and every gap, when the recent ones deviate from
    # their median by more than this share of it (median absolute deviation): no rate
    prior_sigma_xy: float = 0.2  # prior on the predicted pose without odometry
    prior_sigma_theta: float = 0.3
    # odometry prior and odometry edges: sigma = base + per-unit * motion. Set on exp1's
    # wheel odometry against its scan-matched trajectory so that 1 % of the per-scan
    # errors lie beyond 3 sigma (0.02 + 0.1/m and 0.01 + 0.1/rad put 3 % and 19 % there:
    # an overconfident prior pulled good matches and vetoed them, see the README)
    odom_sigma_xy: float = 0.02
    odom_sigma_xy_per_m: float = 0.3
    odom_sigma_theta: float = 0.02
    odom_sigma_theta_per_rad: float = 1.0
    # -- recovery search (coarse correlative) -------------------------------------------------
    recovery: bool = True
    recovery_threshold: float = 0.6  # run it when fewer of the points agree with the map,
    recovery_motion_xy: float = 0.5  # or the prediction moved more than this since the
    recovery_motion_theta: float = 0.35  # last scan (beyond the matcher's basin),
    recovery_gap: float = 0.5  # or the last scan is older than this (s) ...
    recovery_excellent: float = 0.85  # ... unless this share of the points agrees at the
    # prediction: a gap (USB hiccup, a busy Pi) never moves a well-matched pose
    recovery_margin: float = 0.05  # a candidate replaces the match only if this much more
    # of the scan agrees with the map there (clearly better, not merely fitting as well)
    recovery_window_xy: float = 1.0  # search +- this around the prediction ...
    recovery_window_theta: float = 0.8
    recovery_candidates: int = 6  # best coarse poses refined by Gauss-Newton
    # -- search over the gap (branch and bound on the map, when the robot may have moved
    # beyond the matcher's basin since the last scan: a long gap or a big predicted step) -
    gap_search: bool = True  # search the recovery window (last pose to twice the predicted
    # step, plus recovery_window_xy / _theta) with the scan thinned to lost_points; the
    # Gauss-Newton match from its optimum (no prior) replaces the match from the prediction
    # when more of the scan agrees with the finest level (a log that kept one scan per
    # metre, aces: 0.5-1 m and 20-35 degrees between scans)
    # -- wide search when lost (branch and bound on the map, after the recovery failed) ---
    lost_search: bool = True  # when the scan still agrees poorly after the recovery search
    # (and the robot may have moved beyond its window: big motion or a long gap) ...
    lost_window_xy: float = 4.0  # ... search +- this around the prediction ...
    lost_window_theta: float = math.pi  # ... and every heading,
    lost_points: int = 120  # with the scan thinned to this many points (the budget)
    lost_min_score: float = 0.5  # mean occupancy under them at the optimum
    # -- degeneracy ------------------------------------------------------------------------
    degenerate_ratio: float = 0.05  # weakest / strongest translational information
    # -- map update ------------------------------------------------------------------------
    update_distance: float = 0.2  # insert a scan after moving this far ...
    update_angle: float = 0.1  # ... or turning this much since the last insertion,
    update_sweep: float = 2 * math.pi  # ... until it has turned this far in place: then a
    # 360-degree lidar has seen all around from there, and more insertions of the same view
    # only feed each match's noise back into the map, whose frame then turns (a robot
    # spinning in place drifted 1.9 degrees in 5 minutes); moving update_distance resets it
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # -- graph SLAM (the robot agent runs it; the local matcher above is its front end) -----
    loop_closure: bool = True  # loop-closure search and pose-graph optimization on the
    # agent's own thread; false: the submaps stay where local matching put them
    submap_scans: int = 40  # scans per submap (the agent's GraphConfig.submap_scans)
    solve_interval_s: float = 3.0  # the agent solves its pose graph at most this often

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        for name in _POSITIVE:
            v = getattr(self, name)
            if isinstance(v, bool) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        for name in _NON_NEGATIVE:
            v = getattr(self, name)
            if isinstance(v, bool) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v!r}")
        if not 1 <= self.levels <= 6:
            raise ValueError(f"levels must be 1..6, got {self.levels}")
        if self.min_range >= self.max_range:
            raise ValueError(f"min_range {self.min_range} must be < max_range {self.max_range}")
        if self.initial_size > self.max_size:
            raise ValueError(f"initial_size {self.initial_size} must be <= max_size")
        if self.initial_size < 4 * self.resolution * 2 ** (self.levels - 1):
            raise ValueError("initial_size is too small for the resolution and levels")
        if not (0.5 < self.hit_probability < 1.0):
            raise ValueError(f"hit_probability must be in (0.5, 1), got {self.hit_probability}")
        if not (0.0 < self.miss_probability < 0.5):
            raise ValueError(f"miss_probability must be in (0, 0.5), got {self.miss_probability}")
        if not self.log_odds_min < 0.0 < self.log_odds_max:
            raise ValueError("log_odds_min must be < 0 < log_odds_max")
        if self.max_iterations_fine < 1 or self.max_iterations_coarse < 0:
            raise ValueError("max_iterations_fine must be >= 1, max_iterations_coarse >= 0")
        if self.deskew_iterations < 0:
            raise ValueError(f"deskew_iterations must be >= 0, got {self.deskew_iterations}")
        if isinstance(self.solve_interval_s, bool) or not (
            math.isfinite(self.solve_interval_s) and self.solve_interval_s >= 0
        ):
            raise ValueError(f"solve_interval_s must be >= 0, got {self.solve_interval_s!r}")
        if isinstance(self.submap_scans, bool) or self.submap_scans < 1:
            raise ValueError(f"submap_scans must be >= 1, got {self.submap_scans!r}")
        if self.min_points < 3:
            raise ValueError(f"min_points must be >= 3, got {self.min_points}")
        if not 0.0 <= self.coarse_skip <= 1.0:
            raise ValueError("coarse_skip must be in [0, 1]")
        if not 0.0 <= self.recovery_threshold <= 1.0:
            raise ValueError("recovery_threshold must be in [0, 1]")
        if not 0.0 <= self.recovery_excellent <= 1.0:
            raise ValueError("recovery_excellent must be in [0, 1]")
        if not 0.0 <= self.recovery_margin < 1.0:
            raise ValueError("recovery_margin must be in [0, 1)")
        if not (math.isfinite(self.stamp_spread) and self.stamp_spread > 0.0):
            raise ValueError(f"stamp_spread must be > 0, got {self.stamp_spread!r}")
        if not (math.isfinite(self.stamp_tolerance) and self.stamp_tolerance > 1.0):
            raise ValueError(f"stamp_tolerance must be > 1, got {self.stamp_tolerance!r}")
        if self.recovery_candidates < 1:
            raise ValueError("recovery_candidates must be >= 1")
        if self.lost_points < 3:
            raise ValueError(f"lost_points must be >= 3, got {self.lost_points}")
        if not 0.0 < self.lost_min_score < 1.0:
            raise ValueError(f"lost_min_score must be in (0, 1), got {self.lost_min_score}")
        if not 0.0 < self.degenerate_ratio < 1.0:
            raise ValueError("degenerate_ratio must be in (0, 1)")
        if self.motion_model not in _MOTION_MODELS:
            raise ValueError(f"motion_model must be one of {_MOTION_MODELS}")
        for name in ("sensor_pose", "initial_pose"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(float(c)) for c in v):
                raise ValueError(f"{name} must be three finite numbers (x, y, yaw)")

    @property
    def log_odds_hit(self) -> float:
        return _log_odds(self.hit_probability)

    @property
    def log_odds_miss(self) -> float:
        return _log_odds(self.miss_probability)
