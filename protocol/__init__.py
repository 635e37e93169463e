"""The contract both fleetmap daemons speak: key expressions, messages and the grid codec.

Everything here except :mod:`protocol.session` is pure (stdlib, numpy, msgpack) so that it
can be used by tools and tests without a zenoh session.
"""

from protocol.errors import ConfigError, DecodeError, ProtocolError, RobotIdError
from protocol.grid import OccupancyGrid

__all__ = ["ConfigError", "DecodeError", "OccupancyGrid", "ProtocolError", "RobotIdError"]
__version__ = "0.1.0"
