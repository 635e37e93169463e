"""The RPLIDAR driver's errors; each message says what went wrong and where (port, field)."""

from __future__ import annotations

__all__ = [
    "LidarDisconnected",
    "LidarError",
    "LidarHealthError",
    "LidarNoAnswer",
    "LidarStopping",
    "ProtocolViolation",
]


class LidarError(Exception):
    """The lidar did something the driver cannot use; the message says what and where."""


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
