"""One scan as logs store it: time, beams, and optional odometry and ground truth."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robot_agent.slam.scan import Scan

__all__ = ["Pose", "ScanRecord"]

F64 = NDArray[np.float64]
Pose = tuple[float, float, float]


def _pose(value: object, name: str) -> Pose | None:
    if value is None:
        return None
    try:
        x, y, th = (float(v) for v in value)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as e:
        raise ValueError(f"ScanRecord.{name} must be (x, y, theta), got {value!r}") from e
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
        raise ValueError(f"ScanRecord.{name} must be finite, got {value!r}")
    return (x, y, th)


@dataclass(frozen=True, eq=False)
class ScanRecord:
    """``t``: the scan's stamp (s); ``angles``: REP-103 radians in the sensor frame;
    ``ranges``: metres (0, inf or nan: no return); ``odometry``: the base pose in the
    odometry frame at ``t`` (x, y, theta), if the robot has odometry; ``truth``: the true
    base pose at ``t`` in the world frame, if known (simulators, corrected logs);
    ``times``: each beam's time in seconds on the clock of ``t`` (None: all at ``t``)."""

    t: float
    angles: F64
    ranges: F64
    odometry: Pose | None = None
    truth: Pose | None = None
    times: F64 | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.t):
            raise ValueError(f"ScanRecord.t must be finite, got {self.t!r}")
        a = np.asarray(self.angles, dtype=np.float64).reshape(-1)
        r = np.asarray(self.ranges, dtype=np.float64).reshape(-1)
        if a.shape != r.shape:
            raise ValueError(f"ScanRecord: {a.size} angles but {r.size} ranges")
        if not np.all(np.isfinite(a)):
            raise ValueError("ScanRecord.angles must be finite")
        object.__setattr__(self, "angles", a)
        object.__setattr__(self, "ranges", r)
        object.__setattr__(self, "odometry", _pose(self.odometry, "odometry"))
        object.__setattr__(self, "truth", _pose(self.truth, "truth"))
        if self.times is not None:
            tt = np.asarray(self.times, dtype=np.float64).reshape(-1)
            if tt.shape != a.shape or not np.all(np.isfinite(tt)):
                raise ValueError(f"ScanRecord.times must be {a.size} finite values")
            object.__setattr__(self, "times", tt)

    def __len__(self) -> int:
        return int(self.ranges.size)

    def to_scan(self) -> Scan:
        return Scan(self.angles, self.ranges, self.times, self.t)
