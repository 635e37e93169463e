"""Speed limits from the latest scan alone, whatever the map says.

The robot is a disc of ``robot_radius``. Of the scan's points (base frame), those in the
corridor the base sweeps along its direction of travel (``robot_radius + side_margin`` to
either side, ahead of it) bound how far it may go: the translation speed is what still
stops ``stop_distance`` short of the nearest one at ``max_decel``, and at most
``max_speed * gap / slow_distance`` inside ``slow_distance``; nothing ahead in range means
the sensor's range is the limit (so the robot never outruns what its lidar can see).
Turning on the spot is always allowed: a round base sweeps nothing new when it turns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robot_agent.drive.kinematics import Twist

__all__ = ["SafetySpec", "gap_ahead", "limit_twist"]


@dataclass(frozen=True)
class SafetySpec:
    robot_radius: float = 0.15  # m
    side_margin: float = 0.05  # m beyond the radius on each side of the swept corridor
    stop_distance: float = 0.12  # m of free gap kept in the direction of travel
    slow_distance: float = 0.6  # m: inside this gap the speed ramps down linearly
    max_decel: float = 0.5  # m/s^2 the base can brake with
    sensor_range: float = 6.0  # m: a direction with no return counts as clear this far

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            if not getattr(self, name) > 0:
                raise ValueError(f"SafetySpec.{name} must be > 0, got {getattr(self, name)}")
        if self.slow_distance <= self.stop_distance:
            raise ValueError("SafetySpec.slow_distance must exceed stop_distance")


def gap_ahead(
    points: NDArray[np.float64], direction: tuple[float, float], spec: SafetySpec
) -> float:
    """Free distance (m) between the base's rim and the nearest scan point in the
    corridor swept along the unit ``direction`` (base frame); ``sensor_range`` if none."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    ux, uy = direction
    along = p[:, 0] * ux + p[:, 1] * uy
    side = np.abs(-p[:, 0] * uy + p[:, 1] * ux)
    half = spec.robot_radius + spec.side_margin
    hit = (along > -spec.robot_radius) & (side < half)
    if not hit.any():
        return spec.sensor_range
    # the rim of the disc along the corridor line at lateral offset s sits at sqrt(r^2 - s^2)
    s = np.minimum(side[hit], spec.robot_radius)
    rim = np.sqrt(np.maximum(spec.robot_radius**2 - s * s, 0.0))
    return float(max(np.min(along[hit] - rim), 0.0))


def limit_twist(twist: Twist, points: NDArray[np.float64], spec: SafetySpec) -> Twist:
    """``twist`` with its translation slowed (never turned) so the base stops in time."""
    speed = math.hypot(twist.vx, twist.vy)
    if speed < 1e-9:
        return twist
    direction = (twist.vx / speed, twist.vy / speed)
    gap = gap_ahead(points, direction, spec) - spec.stop_distance
    if gap <= 0:
        return Twist(0.0, 0.0, twist.wz)
    allowed = min(
        math.sqrt(2.0 * spec.max_decel * gap),
        speed * min(1.0, (gap + spec.stop_distance) / spec.slow_distance),
    )
    if allowed >= speed:
        return twist
    f = allowed / speed
    return Twist(twist.vx * f, twist.vy * f, twist.wz)
