"""Feed a log's scans through :class:`HectorSlam`, one by one, keeping every pose."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from robot_agent.scanlog.record import ScanRecord
from robot_agent.slam.config import SlamConfig
from robot_agent.slam.evaluation import ate_rms, relative_errors
from robot_agent.slam.hector import HectorSlam, SlamResult
from robot_agent.slam.stamps import FAULTS as STAMP_FAULTS

__all__ = ["Mapper", "Replay", "replay", "slam_config_for"]

DEFAULT_MAX_RANGE = 30.0  # for logs whose lidar reaches further (hector's laser_max_dist)


class Mapper(Protocol):
    """What the outputs need of a SLAM: its map (HectorSlam, GraphSlam)."""

    def occupancy(self) -> tuple[NDArray[np.int8], float, tuple[float, float]]: ...


@dataclass
class Replay:
    slam: Mapper
    stamps: list[float] = field(default_factory=list)
    poses: list[tuple[float, float, float]] = field(default_factory=list)
    truth: list[tuple[float, float, float] | None] = field(default_factory=list)
    times: list[float] = field(default_factory=list)  # seconds per update(), wall clock
    cpu_times: list[float] = field(default_factory=list)  # ... CPU time of this thread
    results: list[SlamResult] = field(default_factory=list)
    odometry_used: bool = False

    @property
    def trajectory(self) -> NDArray[np.float64]:
        return np.array(self.poses, dtype=np.float64).reshape(-1, 3)

    def truth_pairs(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(estimated, true) poses of the scans that have ground truth."""
        keep = [i for i, t in enumerate(self.truth) if t is not None]
        est = self.trajectory[keep] if keep else np.zeros((0, 3))
        true = np.array([self.truth[i] for i in keep], dtype=np.float64).reshape(-1, 3)
        return est, true

    def summary(self, deltas: Iterable[int] = (1, 5, 20)) -> dict[str, Any]:
        times_ms = np.array(self.times) * 1e3
        cpu_ms = np.array(self.cpu_times) * 1e3
        traj = self.trajectory
        steps = np.hypot(*np.diff(traj[:, :2], axis=0).T) if len(traj) > 1 else np.zeros(0)
        out: dict[str, Any] = {
            "scans": len(self.poses),
            "matched": sum(r.matched for r in self.results),
            "recovered": sum(r.recovered for r in self.results),
            "degenerate": sum(r.degenerate for r in self.results),
            "map_updates": sum(r.map_updated for r in self.results),
            "stamp_faults": {
                k: sum(r.stamp_fault == k for r in self.results) for k in STAMP_FAULTS
            },
            "odometry": self.odometry_used,
            "time_ms_median": _r(float(np.median(times_ms))) if len(times_ms) else None,
            "time_ms_p95": _r(float(np.percentile(times_ms, 95))) if len(times_ms) else None,
            "time_ms_max": _r(float(times_ms.max())) if len(times_ms) else None,
            "cpu_ms_median": _r(float(np.median(cpu_ms))) if len(cpu_ms) else None,
            "cpu_ms_p95": _r(float(np.percentile(cpu_ms, 95))) if len(cpu_ms) else None,
            "distance_m": _r(float(steps.sum())),
            "final_pose": [_r(v) for v in self.poses[-1]] if self.poses else None,
        }
        est, true = self.truth_pairs()
        if len(true) >= 2:
            out["truth_scans"] = len(true)
            out["ate_rms_m"] = _r(ate_rms(est, true))
            rpe = {}
            for d in deltas:
                e = relative_errors(est, true, d)
                if e.pairs:
                    rpe[str(d)] = {
                        "pairs": e.pairs,
                        "trans_mean_m": _r(e.trans_mean),
                        "rot_mean_deg": _r(math.degrees(e.rot_mean)),
                        "trans_median_m": _r(e.trans_median),
                        "rot_median_deg": _r(math.degrees(e.rot_median)),
                    }
            out["rpe"] = rpe
        return out


def _r(v: float, digits: int = 4) -> float:
    return round(v, digits) if math.isfinite(v) else v


def slam_config_for(
    meta: Mapping[str, Any], base: SlamConfig | None = None, **overrides: Any
) -> SlamConfig:
    """A SLAM configuration for a log: the lidar's pose and range from the log's metadata
    (unless ``base`` sets them away from the defaults), then ``overrides``."""
    cfg = base if base is not None else SlamConfig()
    default = SlamConfig()
    changes: dict[str, Any] = {}
    pose = meta.get("sensor_pose")
    if cfg.sensor_pose == default.sensor_pose and isinstance(pose, list | tuple) and len(pose) == 3:
        changes["sensor_pose"] = tuple(float(v) for v in pose)
    rmax = meta.get("range_max")
    if cfg.max_range == default.max_range and isinstance(rmax, int | float) and rmax > 0:
        changes["max_range"] = min(float(rmax) - 1e-3, DEFAULT_MAX_RANGE)
    changes.update(overrides)
    return dataclasses.replace(cfg, **changes) if changes else cfg


def replay(
    records: Iterable[ScanRecord],
    slam: HectorSlam,
    *,
    odometry: bool = False,
    on_scan: Callable[[SlamResult], None] | None = None,
    clock: Callable[[], float] | None = None,
) -> Replay:
    """Every record through ``slam.update`` in order (with its odometry if asked)."""
    import time

    tick = clock if clock is not None else time.perf_counter
    out = Replay(slam, odometry_used=odometry)
    for rec in records:
        scan = rec.scan
        c0 = time.thread_time()
        t0 = tick()
        res = slam.update(scan, rec.odometry if odometry else None)
        out.times.append(tick() - t0)
        out.cpu_times.append(time.thread_time() - c0)
        out.stamps.append(rec.stamp)
        out.poses.append(res.pose)
        out.truth.append(rec.truth)
        out.results.append(res)
        if on_scan is not None:
            on_scan(res)
    return out
