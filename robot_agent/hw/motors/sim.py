"""The ``sim`` motor backend: duties become wheel rates of a simulated omni base.

The wire between this driver and the simulated motors is ideal: ``rate = duty *
max_wheel_rate``, exactly the open-loop model the drive controller inverts, so a simulated
robot moves as commanded (the simulator adds its own wheel slip).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from robot_agent.hw.interfaces import WheelBase
from robot_agent.hw.motors.errors import MotorError, MotorSetupError

__all__ = ["SimMotors"]

log = logging.getLogger(__name__)


class SimMotors:
    """:class:`~robot_agent.hw.interfaces.MotorDriver` for a :class:`WheelBase`."""

    def __init__(self, base: WheelBase, n_wheels: int, max_wheel_rate: float) -> None:
        if not callable(getattr(base, "set_wheel_rates", None)):
            raise MotorSetupError(
                f"[motors] backend = 'sim' needs a simulated base with set_wheel_rates(), "
                f"got {type(base).__name__}"
            )
        if n_wheels < 1 or not (max_wheel_rate > 0 and math.isfinite(max_wheel_rate)):
            raise MotorSetupError(
                f"sim motors need >= 1 wheel and max_wheel_rate > 0, got {n_wheels}, "
                f"{max_wheel_rate}"
            )
        self.base = base
        self.n_wheels = n_wheels
        self.max_wheel_rate = float(max_wheel_rate)
        self.duties: tuple[float, ...] = (0.0,) * n_wheels
        self._closed = False
        self.base.set_wheel_rates(np.zeros(n_wheels, dtype=np.float64))

    def set_duty(self, duties: tuple[float, ...]) -> None:
        if self._closed:
            raise MotorError("sim motors are closed")
        if len(duties) != self.n_wheels:
            raise ValueError(f"expected {self.n_wheels} duties, got {len(duties)}")
        for i, d in enumerate(duties):
            if not (math.isfinite(d) and -1.0 <= d <= 1.0):
                raise ValueError(f"duty of wheel {i + 1} must be in [-1, 1], got {d}")
        self.duties = tuple(float(d) for d in duties)
        self.base.set_wheel_rates(np.asarray(self.duties, dtype=np.float64) * self.max_wheel_rate)

    def stop(self) -> None:
        if self._closed:
            return
        self.duties = (0.0,) * self.n_wheels
        self.base.set_wheel_rates(np.zeros(self.n_wheels, dtype=np.float64))

    def close(self) -> None:
        if self._closed:
            return
        self.stop()
        self._closed = True
        log.debug("sim motors closed")
