"""The drive controller: a body twist command in, one signed duty per wheel out, safely.

Each :meth:`DriveController.step` (at ``control_rate_hz``) does, in order:

1. **Safety first.** A latched e-stop or fault, or a command older than ``command_timeout``
   (the watchdog), sets every wheel to zero at once, without a ramp: a robot whose operator
   or link is gone must not coast on.
2. **Inverse kinematics** of the last accepted twist -> wheel rates (rad/s).
3. **Uniform saturation**: if a wheel would exceed ``max_wheel_rate``, all wheels are
   scaled by the same factor (the direction of motion is kept).
4. **Acceleration limit** shared by all wheels (``max_wheel_accel``): wheel ratios stay
   constant during ramps.
5. **Duty** = rate / ``max_wheel_rate``, with the per-motor deadband.

Odometry integrates the wheel rates that were actually commanded. Commands with NaN/inf or
beyond ``max_linear_speed`` / ``max_angular_speed`` are rejected and counted; they do not
feed the watchdog. The e-stop latches until :meth:`rearm`, and after a re-arm the robot
waits for a fresh command. A :meth:`hold` (the agent's safe mode) stops the base too, but
is not latched: :meth:`release` ends it. Clock injected; the caller paces the steps (never
sleeps here).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robot_agent.drive.config import DriveConfig
from robot_agent.drive.duty import duties_from_rates
from robot_agent.drive.kinematics import Twist
from robot_agent.drive.limits import limit_acceleration, scale_to_limit
from robot_agent.drive.odometry import Odometry
from robot_agent.drive.watchdog import CommandWatchdog

__all__ = ["COUNTERS", "DriveController", "DriveStatus"]

COUNTERS = (
    "cmd_accepted",  # commands that became the target
    "cmd_rejected_nonfinite",  # NaN or inf in a command
    "cmd_rejected_range",  # faster than max_linear_speed / max_angular_speed
    "cmd_rejected_old",  # already older than command_timeout when it arrived
    "cmd_ignored_latched",  # commands while the e-stop or a fault was latched
    "cmd_ignored_held",  # commands while the agent held the base (e.g. lidar lost)
    "watchdog_stops",  # the base was moving when its commands went stale
    "estops",  # e-stop engaged
    "faults",  # fault latched (motor driver errors)
    "rearms",  # latches cleared
    "saturated_steps",  # steps where a wheel hit max_wheel_rate and all were scaled
    "accel_limited_steps",  # steps where the acceleration limit held the wheels back
)


@dataclass(frozen=True)
class DriveStatus:
    """A snapshot for status reporting; ``state`` is one of protocol MOTOR_STATES."""

    state: str
    reason: str
    target: Twist
    wheel_rates: tuple[float, ...]
    duties: tuple[float, ...]
    odometry: tuple[float, float, float]
    command_age: float | None
    counters: dict[str, int]


class DriveController:
    """Not thread-safe: one owner steps it (see ``robot_agent.drivetrain.DriveTrain``)."""

    def __init__(self, cfg: DriveConfig, clock: Callable[[], float] = time.monotonic) -> None:
        cfg.validate()
        self.cfg = cfg
        self.geometry = cfg.geometry()
        self.clock = clock
        self.odometry = Odometry(self.geometry)
        self.counters = dict.fromkeys(COUNTERS, 0)
        self._watchdog = CommandWatchdog(cfg.command_timeout)
        self._max_dt = 2.0 * cfg.control_period  # a stalled loop must not allow a big jump
        n = self.geometry.n_wheels
        self._zero = np.zeros(n, dtype=np.float64)
        self._target = Twist()
        self._rates = self._zero.copy()
        self._duties = self._zero.copy()
        self._last_step: float | None = None
        self._estop: str | None = None
        self._fault: str | None = None
        self._hold: str | None = None
        self._stale = False

    # -- inputs ----------------------------------------------------------------------------

    def command(self, twist: Twist, age: float = 0.0) -> bool:
        """Offer a new body twist; returns True if it was accepted as the target.

        ``age``: how old the command already was on arrival, if the caller can tell (the
        sender's stamp against a synchronised clock); one older than the timeout is
        rejected, and a younger one leaves less time before the watchdog trips."""
        if self._estop is not None or self._fault is not None:
            self.counters["cmd_ignored_latched"] += 1
            return False
        if self._hold is not None:
            self.counters["cmd_ignored_held"] += 1
            return False
        age = age if math.isfinite(age) and age > 0.0 else 0.0
        if age > self.cfg.command_timeout:
            self.counters["cmd_rejected_old"] += 1
            return False
        values = (twist.vx, twist.vy, twist.wz)
        if not all(math.isfinite(v) for v in values):
            self.counters["cmd_rejected_nonfinite"] += 1
            return False
        lin, ang = self.cfg.max_linear_speed, self.cfg.max_angular_speed
        if abs(twist.vx) > lin or abs(twist.vy) > lin or abs(twist.wz) > ang:
            self.counters["cmd_rejected_range"] += 1
            return False
        self._target = twist
        self._watchdog.feed(self.clock() - age)
        self._stale = False
        self.counters["cmd_accepted"] += 1
        return True

    def estop(self, reason: str = "e-stop") -> bool:
        """Latch the e-stop: wheels go to zero at the next step and stay there until
        :meth:`rearm`. Returns False if it was already latched (the first reason is kept)."""
        if self._estop is not None:
            return False
        self._estop = reason or "e-stop"
        self.counters["estops"] += 1
        self._halt()
        return True

    def fault(self, reason: str) -> bool:
        """Latch a fault (e.g. the motor driver failed); cleared by :meth:`rearm`."""
        if self._fault is not None:
            return False
        self._fault = reason or "fault"
        self.counters["faults"] += 1
        self._halt()
        return True

    def hold(self, reason: str) -> None:
        """Stop and ignore commands while the agent cannot drive safely (the lidar is gone,
        SLAM is lost). Not latched: :meth:`release` ends it, and the base moves again on
        the next fresh command. Calling it again only updates the reason."""
        if self._hold is None:
            self._halt()
        self._hold = reason or "held"

    def release(self) -> bool:
        """End a :meth:`hold`; returns True if the base was held."""
        if self._hold is None:
            return False
        self._hold = None
        self._halt()
        return True

    def rearm(self) -> bool:
        """Clear the e-stop and fault latches. The last command is forgotten: the base only
        moves again on a command received after the re-arm. Returns True if a latch was set."""
        if self._estop is None and self._fault is None:
            return False
        self._estop = None
        self._fault = None
        self.counters["rearms"] += 1
        self._halt()
        return True

    # -- the control step ------------------------------------------------------------------

    def step(self) -> NDArray[np.float64]:
        """One control period: returns the signed duty of every wheel, in [-1, 1]."""
        now = self.clock()
        dt = 0.0 if self._last_step is None else min(max(now - self._last_step, 0.0), self._max_dt)
        self._last_step = now
        self.odometry.update(self._rates, dt)  # the rates held during the last interval
        if self._estop is not None or self._fault is not None or self._hold is not None:
            self._rates = self._zero.copy()
        elif not self._watchdog.fresh(now):
            if self._moving() and self._watchdog.age(now) is not None:
                self.counters["watchdog_stops"] += 1
                self._stale = True
            self._target = Twist()
            self._watchdog.clear()
            self._rates = self._zero.copy()
        else:
            wanted, s = scale_to_limit(self.geometry.inverse(self._target), self.cfg.max_wheel_rate)
            if s > 1.0:
                self.counters["saturated_steps"] += 1
            self._rates, k = limit_acceleration(wanted, self._rates, self.cfg.max_wheel_accel, dt)
            if k > 1.0:
                self.counters["accel_limited_steps"] += 1
        self._duties = duties_from_rates(self._rates, self.cfg.max_wheel_rate, self.cfg.deadband)
        return self._duties.copy()

    # -- reporting -------------------------------------------------------------------------

    @property
    def state(self) -> str:
        if self._estop is not None:
            return "estop"
        if self._fault is not None:
            return "fault"
        if self._stale:
            return "stale"
        return "driving" if self._moving() else "idle"

    @property
    def reason(self) -> str:
        if self._estop is not None:
            return f"e-stop: {self._estop}"
        if self._fault is not None:
            return f"fault: {self._fault}"
        if self._hold is not None:
            return f"held: {self._hold}"
        if self._stale:
            return f"no velocity command for more than {self.cfg.command_timeout:g} s"
        return ""

    def status(self) -> DriveStatus:
        return DriveStatus(
            state=self.state,
            reason=self.reason,
            target=self._target,
            wheel_rates=tuple(self._rates.tolist()),
            duties=tuple(self._duties.tolist()),
            odometry=self.odometry.pose,
            command_age=self._watchdog.age(self.clock()),
            counters=dict(self.counters),
        )

    # -- internals -------------------------------------------------------------------------

    def _moving(self) -> bool:
        t = self._target
        return bool(np.any(self._rates != 0.0)) or (t.vx, t.vy, t.wz) != (0.0, 0.0, 0.0)

    def _halt(self) -> None:
        self._target = Twist()
        self._watchdog.clear()
        self._stale = False
        self._rates = self._zero.copy()
        self._duties = self._zero.copy()
