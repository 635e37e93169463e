"""A path follower for a holonomic base: pure pursuit on the position, heading to the path.

Every control period it finds the robot's progress along the path (the closest point, never
going backwards), aims at the point ``lookahead`` metres further on, and commands a
world-frame velocity towards it. The speed is capped by ``max_speed``, by what still allows
a stop at the final waypoint with ``max_accel``, and by how far the heading is off (so the
robot turns into sharp corners instead of crabbing through them at full speed). The heading
is steered towards the direction of travel at up to ``max_turn_rate``. Linear and angular
accelerations are limited, and the world velocity is turned into a body :class:`Twist`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import wrap, wrap_array
from robot_agent.drive.kinematics import Twist

__all__ = ["FollowerLimits", "PathFollower"]

Pose = tuple[float, float, float]


@dataclass(frozen=True)
class FollowerLimits:
    max_speed: float = 0.5  # m/s
    max_turn_rate: float = 1.5  # rad/s
    max_accel: float = 0.5  # m/s^2
    max_angular_accel: float = 3.0  # rad/s^2
    lookahead: float = 0.5  # m
    goal_tolerance: float = 0.1  # m
    heading_gain: float = 2.5  # 1/s, turn rate per radian of heading error

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            if not getattr(self, name) > 0:
                raise ValueError(f"FollowerLimits.{name} must be > 0, got {getattr(self, name)}")


_SHARP = 0.25  # rad: path corners sharper than this are driven through, not cut


def _checked(path: NDArray[np.float64]) -> NDArray[np.float64]:
    p = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0 or not np.all(np.isfinite(p)):
        raise ValueError("a path needs at least one finite (x, y) point")
    return p


class PathFollower:
    """Follows one path at a time; :meth:`command` once per control period."""

    def __init__(self, limits: FollowerLimits | None = None) -> None:
        self.limits = limits or FollowerLimits()
        self._path: NDArray[np.float64] = np.zeros((0, 2))
        self._cum = np.zeros(0)
        self._turn = np.zeros(0)
        self._progress = 0.0
        self._v = np.zeros(2)  # last commanded world-frame velocity
        self._wz = 0.0
        self.done = True

    def set_path(self, path: NDArray[np.float64]) -> None:
        self._load(_checked(path))
        self._progress = 0.0
        self.done = False

    def extend(self, more: NDArray[np.float64]) -> None:
        """Append waypoints to the path being followed (no stop at the old end, which is
        now an ordinary corner); ``more`` may start at the old end point."""
        p = _checked(more)
        if len(self._path) == 0 or self.done:
            self.set_path(p)
            return
        if np.allclose(p[0], self._path[-1]):
            p = p[1:]
        self._load(np.concatenate([self._path, p]))

    def _load(self, p: NDArray[np.float64]) -> None:
        self._path = p
        seg = np.hypot(*np.diff(p, axis=0).T) if len(p) > 1 else np.zeros(0)
        self._cum = np.concatenate(([0.0], np.cumsum(seg)))
        # how sharply the path turns at each inner vertex (0 = straight on, pi = reverse)
        turn = np.zeros(len(p))
        if len(p) > 2:
            d = np.diff(p, axis=0)
            a = np.arctan2(d[:, 1], d[:, 0])
            turn[1:-1] = np.abs(wrap_array(np.diff(a)))
        self._turn = turn

    @property
    def path(self) -> NDArray[np.float64]:
        return self._path.copy()

    @property
    def remaining(self) -> float:
        """Path length still ahead of the robot's progress point (m)."""
        return float(self._cum[-1] - self._progress) if len(self._cum) else 0.0

    def _point_at(self, s: float) -> NDArray[np.float64]:
        cum, p = self._cum, self._path
        s = min(max(s, 0.0), float(cum[-1]))
        i = int(np.searchsorted(cum, s, side="right")) - 1
        if i >= len(p) - 1:
            return np.array(p[-1], dtype=np.float64)
        seg = float(cum[i + 1] - cum[i])
        f = (s - float(cum[i])) / seg if seg > 0 else 0.0
        return np.asarray(p[i] + f * (p[i + 1] - p[i]), dtype=np.float64)

    def _project(self, xy: NDArray[np.float64]) -> float:
        """Arc length of the point of the path closest to ``xy``, searched from the current
        progress up to a little beyond the lookahead (so loops in a path are not skipped)."""
        p, cum = self._path, self._cum
        if len(p) == 1:
            return 0.0
        best_s, best_d = self._progress, math.inf
        horizon = self._progress + 2.0 * self.limits.lookahead + 0.5
        i0 = max(int(np.searchsorted(cum, self._progress, side="right")) - 1, 0)
        for i in range(i0, len(p) - 1):
            if cum[i] > horizon:
                break
            a, b = p[i], p[i + 1]
            ab = b - a
            seg = float(cum[i + 1] - cum[i])
            if seg <= 0:
                continue
            # never behind the progress already made: clamp the projection, do not skip
            lo = max(0.0, (self._progress - float(cum[i])) / seg)
            f = min(max(float((xy - a) @ ab) / (seg * seg), lo), 1.0)
            d = float(np.hypot(*(a + f * ab - xy)))
            if d < best_d:
                best_s, best_d = float(cum[i]) + f * seg, d
        return best_s

    def command(self, pose: Pose, dt: float) -> Twist:
        """Body twist for the next ``dt`` seconds from the robot's current ``pose``."""
        lim = self.limits
        x, y, th = pose
        xy = np.array([x, y])
        if self.done or len(self._path) == 0:
            return self._limited(np.zeros(2), 0.0, th, dt)
        self._progress = self._project(xy)
        goal = self._path[-1]
        to_goal = float(np.hypot(*(goal - xy)))
        if to_goal <= lim.goal_tolerance and self.remaining <= lim.goal_tolerance + 1e-9:
            self.done = True
            return self._limited(np.zeros(2), 0.0, th, dt)
        # a shorter lookahead when slow keeps the robot close to the path; and it never
        # reaches past a sharp corner, so the robot drives to the corner, then turns (pure
        # pursuit would cut inside it, i.e. into the obstacle the path goes around)
        lookahead = min(lim.lookahead, 0.15 + 0.7 * float(np.hypot(*self._v)))
        s_target = self._progress + lookahead
        sharp = np.nonzero((self._cum > self._progress + 0.03) & (self._turn > _SHARP))[0]
        if sharp.size:
            s_target = min(s_target, float(self._cum[sharp[0]]))
        target = self._point_at(s_target)
        d = target - xy
        dist = float(np.hypot(*d))
        if dist < 1e-9:
            d, dist = goal - xy, to_goal
        direction = d / max(dist, 1e-9)
        heading = math.atan2(direction[1], direction[0])
        err = wrap(heading - th)
        stop_speed = math.sqrt(2.0 * lim.max_accel * max(self.remaining, to_goal))
        speed = min(lim.max_speed, stop_speed, self._corner_speed())
        speed *= max(0.15, math.cos(err)) ** 2
        if self.remaining < lim.lookahead:
            speed = min(speed, to_goal / max(dt, 1e-3))
        # proportional, but never faster than what still stops at the heading in time
        rate = min(
            lim.max_turn_rate,
            lim.heading_gain * abs(err),
            math.sqrt(2.0 * lim.max_angular_accel * abs(err)),
        )
        wz = math.copysign(rate, err)
        return self._limited(direction * speed, wz, th, dt)

    def _corner_speed(self) -> float:
        """Fastest speed from which every corner ahead can still be slowed into: at a
        vertex turning by phi the robot may pass at ``max_speed * (1 - phi / pi) ** 1.5``."""
        lim = self.limits
        ahead = np.nonzero((self._cum > self._progress) & (self._turn > 0.05))[0]
        best = lim.max_speed
        for i in ahead[:4]:
            d = float(self._cum[i]) - self._progress
            v_c = max(0.08, lim.max_speed * (1.0 - float(self._turn[i]) / math.pi) ** 1.5)
            best = min(best, math.sqrt(v_c * v_c + 2.0 * lim.max_accel * d))
        return best

    def _limited(self, v: NDArray[np.float64], wz: float, th: float, dt: float) -> Twist:
        lim = self.limits
        dv = v - self._v
        n = float(np.hypot(*dv))
        cap = lim.max_accel * dt
        if n > cap:
            dv *= cap / n
        self._v = self._v + dv
        dw = max(-lim.max_angular_accel * dt, min(lim.max_angular_accel * dt, wz - self._wz))
        self._wz = max(-lim.max_turn_rate, min(lim.max_turn_rate, self._wz + dw))
        c, s = math.cos(th), math.sin(th)
        vx, vy = float(self._v[0]), float(self._v[1])
        return Twist(c * vx + s * vy, -s * vx + c * vy, self._wz)

    def reset_motion(self) -> None:
        """Forget the last command (after the robot was stopped by something else)."""
        self._v = np.zeros(2)
        self._wz = 0.0
