"""The errors robot_agent raises on purpose, under one base, so that ``__main__`` catches
exactly these (plus the protocol's errors and OSError) and nothing it cannot explain.

Each wing keeps its small error module next to its code: the lidar's in
:mod:`robot_agent.hw.rplidar.errors`, the motors' in :mod:`robot_agent.hw.motors.errors`,
the scan logs' in :mod:`robot_agent.scanlog.errors`; the world's and the route planner's
live here. Every message names what was wrong and where (file, port, key, pose).
"""

from __future__ import annotations

__all__ = ["AgentError", "PlanningError", "Unreachable", "WorldError"]


class AgentError(Exception):
    """Base of every error the robot agent raises on purpose."""


class WorldError(AgentError, ValueError):
    """A map that cannot be simulated (no free space, bad thresholds, ...), or a pose that
    does not fit the world; the message names the map or the pose."""


class PlanningError(AgentError):
    """No path could be planned; the message says why and names the points."""


class Unreachable(PlanningError):
    """The goal is not connected to the start through open space."""
