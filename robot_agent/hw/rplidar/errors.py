"""The RPLIDAR driver's errors; each message says what went wrong and where (port, field)."""

from __future__ import annotations

from robot_agent.errors import AgentError

__all__ = [
    "LidarConfigError",
    "LidarDisconnected",
    "LidarError",
    "LidarHealthError",
    "LidarNoAnswer",
    "LidarStopping",
    "ProtocolViolation",
]


class LidarError(AgentError):
    """The lidar did something the driver cannot use; the message says what and where."""


class LidarConfigError(LidarError, ValueError):
    """A driver parameter out of range (baud, mode, range limits); names the parameter."""


class LidarNoAnswer(LidarError):
    """A request got no (complete) answer in time."""


class LidarDisconnected(LidarError):
    """The port could not be opened or failed (unplugged, gone, locked by someone else)."""


class LidarHealthError(LidarError):
    """Health stays Error (protection stop) after a RESET: a hardware fault."""


class LidarStopping(Exception):
    """The driver is closing: abandon whatever is in progress."""


class ProtocolViolation(ValueError):
    """Bytes that are not what the protocol allows; the message names the field and offset."""
