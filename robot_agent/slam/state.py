"""The SLAM's saved state as an explicit record (:class:`SlamState`), to and from plain
values, validating every field (a state file may come from an older run or be damaged).
:class:`~robot_agent.slam.hector.HectorSlam` captures and restores itself through it."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import Pose
from robot_agent.slam.config import SlamConfig

__all__ = ["STATE_VERSION", "SlamState"]

STATE_VERSION = 1


def _need(state: Mapping[str, Any], key: str) -> Any:
    if key not in state:
        raise ValueError(f"SLAM state: missing '{key}'")
    return state[key]


def _floats(value: Any, n: int, name: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError) as e:
        raise ValueError(f"SLAM state: '{name}' must be {n} numbers, got {value!r}") from e
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ValueError(f"SLAM state: '{name}' must be {n} finite numbers, got {value!r}")
    return out


def _config(raw: Any) -> SlamConfig:
    if not isinstance(raw, Mapping):
        raise ValueError("SLAM state: 'config' must be a mapping")
    known = {f.name: f for f in dataclasses.fields(SlamConfig)}
    unknown = sorted(set(raw) - set(known))
    if unknown:
        raise ValueError(f"SLAM state: unknown config keys {unknown}")
    kwargs: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
    try:
        return SlamConfig(**kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"SLAM state: bad config: {e}") from e


@dataclass
class SlamState:
    """Everything the SLAM needs to continue: the map (log-odds levels and origin), the pose
    and its covariance, the last inserted pose, the motion model's and the stamp guard's
    state and counters."""

    config: SlamConfig
    origin: tuple[float, float]
    levels: list[NDArray[np.float32]]
    pose: Pose
    covariance: NDArray[np.float64]
    last_insert: Pose | None
    motion: dict[str, Any]
    scans: int = 0
    map_updates: int = 0
    recoveries: int = 0
    version: int = field(default=STATE_VERSION)
    stamps: dict[str, Any] | None = None  # None: saved before the stamp guard existed

    def to_dict(self) -> dict[str, Any]:
        """Plain Python values and numpy arrays (the agent stores them with msgpack)."""
        return {
            "version": self.version,
            "config": dataclasses.asdict(self.config),
            "origin": list(self.origin),
            "levels": [a.copy() for a in self.levels],
            "pose": list(self.pose),
            "covariance": self.covariance,
            "last_insert": None if self.last_insert is None else list(self.last_insert),
            "motion": self.motion,
            **({} if self.stamps is None else {"stamps": self.stamps}),
            "counters": {
                "scans": self.scans,
                "map_updates": self.map_updates,
                "recoveries": self.recoveries,
            },
        }

    @classmethod
    def from_dict(cls, state: Mapping[str, Any]) -> SlamState:
        """Validate ``state`` (what :meth:`to_dict` gave); ValueError names the field."""
        version = _need(state, "version")
        if version != STATE_VERSION:
            raise ValueError(f"SLAM state: version {version!r}, this build reads {STATE_VERSION}")
        config = _config(_need(state, "config"))
        origin = _floats(_need(state, "origin"), 2, "origin")
        levels = _need(state, "levels")
        if not isinstance(levels, list | tuple) or len(levels) != config.levels:
            raise ValueError(f"SLAM state: 'levels' must be a list of {config.levels} arrays")
        arrays = [np.asarray(a) for a in levels]
        h0, w0 = arrays[0].shape if arrays[0].ndim == 2 else (0, 0)
        unit = 2 ** (config.levels - 1)
        if h0 == 0 or w0 == 0 or h0 % unit or w0 % unit:
            raise ValueError(f"SLAM state: level 0 must be 2-D with sides divisible by {unit}")
        for i, a in enumerate(arrays):
            if a.shape != (h0 >> i, w0 >> i):
                raise ValueError(
                    f"SLAM state: level {i} has shape {a.shape}, expected {(h0 >> i, w0 >> i)}"
                )
            if not np.all(np.isfinite(a)):
                raise ValueError(f"SLAM state: level {i} has non-finite cells")
        pose = _floats(_need(state, "pose"), 3, "pose")
        cov = np.asarray(_need(state, "covariance"), dtype=np.float64)
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
            raise ValueError("SLAM state: 'covariance' must be a finite 3x3 matrix")
        last = _need(state, "last_insert")
        lp = None if last is None else _floats(last, 3, "last_insert")
        last_insert: Pose | None = None if lp is None else (lp[0], lp[1], lp[2])
        motion = _need(state, "motion")
        if not isinstance(motion, Mapping):
            raise ValueError("SLAM state: 'motion' must be a mapping")
        stamps = state.get("stamps")
        if stamps is not None and not isinstance(stamps, Mapping):
            raise ValueError("SLAM state: 'stamps' must be a mapping")
        counters = state.get("counters", {})
        return cls(
            config=config,
            origin=(origin[0], origin[1]),
            levels=[
                np.clip(a.astype(np.float32), config.log_odds_min, config.log_odds_max)
                for a in arrays
            ],
            pose=(pose[0], pose[1], pose[2]),
            covariance=cov,
            last_insert=None
            if last_insert is None
            else (last_insert[0], last_insert[1], last_insert[2]),
            motion=dict(motion),
            scans=int(counters.get("scans", 0)),
            map_updates=int(counters.get("map_updates", 0)),
            recoveries=int(counters.get("recoveries", 0)),
            stamps=None if stamps is None else dict(stamps),
        )
