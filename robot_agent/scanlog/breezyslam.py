"""BreezySLAM / CoreSLAM ``.dat`` logs (the Mines ParisTech rover, Hokuyo URG-04LX).

One scan per line, space separated: ``t_us unused left_ticks right_ticks`` then 20
fields every BreezySLAM loader skips, then the ranges in millimetres (0 = no return).
The scan has 682 beams over 240 degrees, beam k at -120 + k * 240/681 deg; the URG-04LX
sweeps them counter-clockwise in 2/3 of its 100 ms turn, so each beam gets its own time
(the line's timestamp is taken as the time of the last beam). Odometry is integrated from
the wheel ticks exactly as BreezySLAM's rover model does: wheel angle (deg) = ticks * 180
/ 2000, forward motion = r (a_left + a_right), turn = r (a_right - a_left) / half_axle,
wheel radius 77 mm, half axle 165 mm (twice the textbook differential drive: that is the
scale the lidar confirms on these logs); the laser sits 145 mm ahead of the axle.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import wrap
from robot_agent.scanlog.errors import ScanLogError
from robot_agent.scanlog.record import ScanRecord
from robot_agent.scanlog.text import is_number, text_lines

__all__ = ["Rover", "read_breezyslam"]

log = logging.getLogger(__name__)

BEAMS = 682
FIRST_RANGE = 24  # token index of the first range
FOV_DEG = 240.0
TURN_S = 0.1  # one mirror turn of the URG-04LX
STEPS_PER_TURN = 1024


@dataclass(frozen=True)
class Rover:
    wheel_radius: float = 0.077
    half_axle: float = 0.165
    ticks_per_half_turn: float = 2000.0  # wheel degrees = ticks * 180 / this
    laser_offset: float = 0.145


def _angles() -> NDArray[np.float64]:
    return np.radians(-FOV_DEG / 2 + np.arange(BEAMS, dtype=np.float64) * (FOV_DEG / (BEAMS - 1)))


def read_breezyslam(
    path: str | os.PathLike[str],
    meta_out: dict[str, Any] | None = None,
    rover: Rover = Rover(),
) -> Iterator[ScanRecord]:
    p = Path(path)
    meta = meta_out if meta_out is not None else {}
    meta.setdefault("source_format", "breezyslam")
    meta.setdefault("sensor_pose", [rover.laser_offset, 0.0, 0.0])
    meta.setdefault("range_max", 5.6)
    meta.setdefault("lidar", "Hokuyo URG-04LX")
    angles = _angles()
    beam_dt = (np.arange(BEAMS) - (BEAMS - 1)) * (TURN_S / STEPS_PER_TURN)
    x = y = th = 0.0
    last_ticks: tuple[float, float] | None = None
    rad_per_tick = math.pi / rover.ticks_per_half_turn
    for lineno, text, complete in text_lines(p):
        tokens = text.split()
        if not tokens:
            continue
        try:
            if len(tokens) < FIRST_RANGE + BEAMS:
                raise ValueError(
                    f"expected at least {FIRST_RANGE + BEAMS} fields, got {len(tokens)}"
                )
            values = np.array(tokens[: FIRST_RANGE + BEAMS], dtype=np.float64)
        except ValueError as e:
            if not complete:
                log.warning("%s:%d: truncated last line skipped", p, lineno)
                return
            msg = str(e)
            if "could not convert" in msg:
                bad = next(t for t in tokens[: FIRST_RANGE + BEAMS] if not is_number(t))
                msg = f"field {tokens.index(bad) + 1} is not a number: {bad!r}"
            raise ScanLogError(msg, path=str(p), line=lineno) from None
        if not np.all(np.isfinite(values)):
            raise ScanLogError("non-finite field", path=str(p), line=lineno)
        t = values[0] * 1e-6
        left, right = values[2], values[3]
        if last_ticks is not None:
            dl = (left - last_ticks[0]) * rad_per_tick * rover.wheel_radius
            dr = (right - last_ticks[1]) * rad_per_tick * rover.wheel_radius
            d = dl + dr
            dth = (dr - dl) / rover.half_axle
            x += d * math.cos(th + 0.5 * dth)
            y += d * math.sin(th + 0.5 * dth)
            th = wrap(th + dth)
        last_ticks = (left, right)
        ranges = values[FIRST_RANGE:] * 1e-3
        yield ScanRecord.of(t, angles, ranges, odometry=(x, y, th), times=t + beam_dt)


def is_breezyslam(head: bytes) -> bool:
    lines = head.decode("latin-1").splitlines()
    if not lines:
        return False
    tokens = lines[0].split()
    return len(tokens) >= FIRST_RANGE + BEAMS and all(is_number(t) for t in tokens[:40])
