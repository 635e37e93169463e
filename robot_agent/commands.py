"""Where the drive's commands come from: teleop over the network, or an automatic command
source (the simulator's autopilot today, an explorer tomorrow). Teleop wins: after a
teleop command the automatic source is held off for a while."""

from __future__ import annotations

import math
from collections.abc import Callable

from robot_agent.drive.kinematics import Twist

__all__ = ["TELEOP_HOLD_S", "CommandArbiter", "CommandSource"]

TELEOP_HOLD_S = 2.0  # after a teleop command, the automatic source waits this long
CommandSource = Callable[[float], Twist]  # seconds since its last call -> body twist


class CommandArbiter:
    """Asks ``source`` once per control ``period`` while the robot may drive itself."""

    def __init__(
        self,
        source: CommandSource | None,
        period: float,
        start: float,
        hold_s: float = TELEOP_HOLD_S,
    ) -> None:
        self.source = source
        self.period = period
        self.hold_s = hold_s
        self._last_source = start
        self._last_teleop = -math.inf

    def teleop(self, now: float) -> None:
        """A teleop command arrived at ``now``."""
        self._last_teleop = now

    def poll(self, now: float, may_drive: bool) -> Twist | None:
        """The automatic source's twist, if it is its turn (``may_drive``: mapping, with a
        pose); None when teleop holds it off or the period has not passed."""
        if self.source is None or not may_drive:
            return None
        dt = now - self._last_source
        if dt < self.period:
            return None
        self._last_source = now
        if now - self._last_teleop < self.hold_s:
            return None
        return self.source(dt)
