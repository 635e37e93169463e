"""Rebuilding a :class:`~robot_agent.slam.hector.HectorSlam` from its ``state_dict``,
validating every field (a state file may come from an older run or be damaged)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from robot_agent.slam.config import SlamConfig

if TYPE_CHECKING:
    from robot_agent.slam.hector import HectorSlam

__all__ = ["capture", "restore"]

H = TypeVar("H", bound="HectorSlam")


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


def capture(slam: HectorSlam) -> dict[str, Any]:
    from robot_agent.slam.hector import STATE_VERSION

    last = slam._last_insert
    return {
        "version": STATE_VERSION,
        "config": dataclasses.asdict(slam.config),
        "origin": list(slam.map.finest.origin),
        "levels": [level.data.copy() for level in slam.map.levels],
        "pose": list(slam.pose),
        "covariance": slam.covariance,
        "last_insert": None if last is None else list(last),
        "motion": slam._motion.state_dict(),
        "stamps": {**slam._stamps.state_dict(), "time": slam._time},
        "counters": {
            "scans": slam.scans,
            "map_updates": slam.map_updates,
            "recoveries": slam.recoveries,
        },
    }


def restore(cls: type[H], state: Mapping[str, Any]) -> H:
    from robot_agent.slam.hector import STATE_VERSION

    version = _need(state, "version")
    if version != STATE_VERSION:
        raise ValueError(f"SLAM state: version {version!r}, this build reads {STATE_VERSION}")
    config = _config(_need(state, "config"))
    slam = cls(config)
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
    for level, a in zip(slam.map.levels, arrays, strict=True):
        level.data = np.clip(a.astype(np.float32), config.log_odds_min, config.log_odds_max)
        level.origin = (origin[0], origin[1])
    pose = _floats(_need(state, "pose"), 3, "pose")
    cov = np.asarray(_need(state, "covariance"), dtype=np.float64)
    if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
        raise ValueError("SLAM state: 'covariance' must be a finite 3x3 matrix")
    last = _need(state, "last_insert")
    motion = _need(state, "motion")
    if not isinstance(motion, Mapping):
        raise ValueError("SLAM state: 'motion' must be a mapping")
    try:
        slam._motion.load_state_dict(dict(motion))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"SLAM state: bad motion state: {e}") from e
    stamps = state.get("stamps")  # absent in states saved before the stamp guard
    if stamps is not None:
        if not isinstance(stamps, Mapping):
            raise ValueError("SLAM state: 'stamps' must be a mapping")
        try:
            slam._stamps.load_state_dict(dict(stamps))
            slam._time = float(stamps.get("time", 0.0))
        except (TypeError, ValueError) as e:
            raise ValueError(f"SLAM state: bad stamps state: {e}") from e
    elif slam._motion.stamp is not None:
        slam._time = slam._motion.stamp
    slam._pose = (pose[0], pose[1], pose[2])
    slam._cov = cov
    slam._last_insert = None if last is None else _floats(last, 3, "last_insert")  # type: ignore[assignment]
    counters = state.get("counters", {})
    slam.scans = int(counters.get("scans", 0))
    slam.map_updates = int(counters.get("map_updates", 0))
    slam.recoveries = int(counters.get("recoveries", 0))
    return slam
