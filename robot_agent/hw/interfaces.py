"""What the agent needs from hardware, as Protocols that real and simulated drivers satisfy.

Conventions: angles in radians, REP-103 (counter-clockwise, x forward); ranges in metres;
times in seconds on the driver's clock (``time.monotonic`` unless a clock is injected).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["LidarDriver", "MotorDriver", "Revolution", "WheelBase"]


@dataclass(frozen=True, eq=False)
class Revolution:
    """One whole lidar turn, invalid points already dropped, in measurement order.

    ``times[i]`` is when sample i was measured (the real device gives none: drivers
    interpolate between the first and last sample; the simulator knows them exactly).
    """

    angles: NDArray[np.float64]
    ranges: NDArray[np.float64]
    quality: NDArray[np.uint8]
    times: NDArray[np.float64]
    t_first: float
    t_last: float

    def __len__(self) -> int:
        return int(self.ranges.size)


@runtime_checkable
class LidarDriver(Protocol):
    """A lidar that delivers whole revolutions. ``start()`` begins streaming in the
    background (connecting, and reconnecting after an unplug, with backoff); ``read()``
    returns the newest revolution (older unread ones are dropped and counted) or None on
    timeout; ``close()`` returns within 200 ms and leaves the motor off."""

    def start(self) -> None: ...

    def read(self, timeout: float) -> Revolution | None: ...

    def close(self) -> None: ...

    @property
    def state(self) -> str: ...  # e.g. "connecting", "streaming", "stalled", "disconnected"

    @property
    def counters(self) -> Mapping[str, int]: ...


@runtime_checkable
class MotorDriver(Protocol):
    """Wheel motors driven by signed duty cycles in [-1, 1] (open loop, one per wheel).

    Implementations validate pins/libraries in their constructor (a wrong pin fails at
    start-up, never at the first command); ``stop()`` sets every duty to zero; ``close()``
    stops and releases the hardware, and is safe to call twice."""

    def set_duty(self, duties: tuple[float, ...]) -> None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class WheelBase(Protocol):
    """What the ``sim`` motor backend drives: a simulated omni base (robot_agent.sim).

    ``rates`` are wheel rates in rad/s, one per wheel, in the convention of the drive's
    :class:`~robot_agent.drive.kinematics.KiwiGeometry` (signed by ``[drive] wheel_signs``):
    build the simulated base with the same geometry as the drive.
    """

    def set_wheel_rates(self, rates: NDArray[np.float64]) -> None: ...
