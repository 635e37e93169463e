"""Errors of the protocol package: everything a peer can send wrong, and bad configuration."""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "DecodeError",
    "KeyExprError",
    "ProtocolError",
    "RobotIdError",
    "SequenceGap",
]


class ProtocolError(Exception):
    """Base class of every error raised by :mod:`protocol`."""


class DecodeError(ProtocolError, ValueError):
    """Bytes from the wire (or a file) that are not a valid message.

    The message names what was wrong: the message type, the field, the byte offset.
    """


class RobotIdError(ProtocolError, ValueError):
    """A robot id (or key prefix) that cannot be used inside a zenoh key expression."""


class KeyExprError(ProtocolError, ValueError):
    """A key expression that does not belong to the fleet's key table."""


class ConfigError(ProtocolError, ValueError):
    """A configuration file (TOML or zenoh json5) that is missing, unreadable or invalid.

    ``str(err)`` names the file and the key, e.g. ``robot.toml: [slam] resolution: must be > 0``.
    """

    def __init__(self, message: str, *, path: str | None = None, key: str | None = None) -> None:
        self.path = path
        self.key = key
        where = ": ".join(part for part in (path, key) if part)
        super().__init__(f"{where}: {message}" if where else message)


class SequenceGap(ProtocolError):
    """A map delta that does not apply on the receiver's state: fetch a snapshot."""
