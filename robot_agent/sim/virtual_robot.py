"""A robot on simulated hardware on the virtual clock: the simulated lidar feeds the real
SLAM, the SLAM's pose and map feed the explorer, the explorer's twists drive the simulated
base. Nothing on the robot's side reads the truth (the simulation's world and poses);
tests and the exploration benchmark measure it against the truth from outside.

This is the agent's explorer wiring without zenoh and threads, so a run is reproducible and
as fast as the machine allows (four agents in real time would starve a small machine).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robot_agent.drive.kinematics import Twist
from robot_agent.nav.explorer import Explorer, ExploreSpec
from robot_agent.nav.ownmap import OwnMap
from robot_agent.sim.simulation import Simulation
from robot_agent.slam.config import SlamConfig
from robot_agent.slam.hector import HectorSlam
from robot_agent.slam.result import SlamResult
from robot_agent.slam.scan import Scan
from robot_agent.status import pose_at

__all__ = ["DEGENERATE_SPEED", "VirtualRobot", "scan_points"]

DEGENERATE_SPEED = 0.1  # m/s while the SLAM reports a degenerate scan


def scan_points(angles: NDArray[np.float64], ranges: NDArray[np.float64]) -> NDArray[np.float64]:
    """Base-frame (x, y) of a turn's valid returns (the lidar sits on the base's centre)."""
    ok = np.isfinite(ranges) & (ranges > 0)
    r, a = ranges[ok], angles[ok]
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


@dataclass
class _Latest:
    result: SlamResult
    points: NDArray[np.float64]
    t_scan: float


def cap_speed(twist: Twist, cap: float) -> Twist:
    speed = float(np.hypot(twist.vx, twist.vy))
    if speed <= cap:
        return twist
    return Twist(twist.vx * cap / speed, twist.vy * cap / speed, twist.wz)


class VirtualRobot:
    def __init__(
        self,
        sim: Simulation,
        *,
        slam: SlamConfig | None = None,
        spec: ExploreSpec | None = None,
        plan_period: float = 1.0,
        control_period: float = 0.05,
    ) -> None:
        if sim.control != "external":
            raise ValueError("a VirtualRobot drives the base itself: use control='external'")
        self.sim = sim
        self.slam = HectorSlam(slam or SlamConfig())
        self.explorer = Explorer(spec)
        self.plan_period = plan_period
        self.control_period = control_period
        self.latest: _Latest | None = None
        self.last_twist = Twist()
        self._last_plan = -np.inf

    @property
    def time(self) -> float:
        return self.sim.time

    def own_map(self) -> OwnMap:
        data, res, origin = self.slam.occupancy()
        return OwnMap(data, res, origin)

    def pose(self) -> tuple[float, float, float] | None:
        """The SLAM pose carried to now (map frame), or None before the first scan."""
        if self.latest is None:
            return None
        r = self.latest.result
        return pose_at((r.stamp, r.pose), r.twist, self.sim.time)

    def step(self, duration: float) -> None:
        """Run the robot for ``duration`` seconds of simulated time."""
        end = self.sim.time + duration
        while self.sim.time < end - 1e-9:
            self.sim.step(min(self.control_period, end - self.sim.time))
            for rev in self.sim.revolutions():
                res = self.slam.update(Scan(rev.angles, rev.ranges, rev.times, rev.t_last))
                self.latest = _Latest(res, scan_points(rev.angles, rev.ranges), rev.t_last)
            self._control()

    def _control(self) -> None:
        now = self.sim.time
        pose = self.pose()
        if pose is None or self.latest is None:
            self.sim.base.set_twist(Twist())
            return
        if now - self._last_plan >= self.plan_period:
            self._last_plan = now
            self.explorer.plan(self.own_map(), pose, now)
        res = self.latest.result
        age = now - self.latest.t_scan
        twist = self.explorer.command(
            pose,
            now - res.stamp,
            self.latest.points,
            age,
            now,
            self.control_period,
            slam_ok=res.matched and not res.recovered,
        )
        if res.degenerate:
            twist = cap_speed(twist, DEGENERATE_SPEED)
        self.last_twist = twist
        self.sim.base.set_twist(twist)
