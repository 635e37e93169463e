"""CARMEN logs (Radish, Freiburg): FLASER / ROBOTLASER1 / RAWLASER1 scans with ODOM,
TRUEPOS and PARAM lines, gzip or plain.

``FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_timestamp host logger_timestamp``
carries no angles: CARMEN's convention (``carmen_laser_get_fov``) is a scan from -90 deg
in steps of 1 deg (180 or 181 beams) or 0.5 deg (360 or 361 beams), else pi/(n-1).
ROBOTLASER1 and RAWLASER1 give start angle and resolution. Odometry is the line's own
odometry pose (FLASER, ROBOTLASER1) or the last ODOM line (RAWLASER1). Ground truth, with
``truth="auto"``, is the last TRUEPOS line if the log has any, else the FLASER pose when the
log is GMapping's corrected output (it has NEFF lines, and its FLASER poses are GMapping's
estimate). Other message types are skipped.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterator
from itertools import islice
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from robot_agent.scanlog.errors import ScanLogError
from robot_agent.scanlog.record import Pose, ScanRecord
from robot_agent.scanlog.text import is_number, text_lines

__all__ = ["carmen_angles", "read_carmen"]

log = logging.getLogger(__name__)

Truth = Literal["auto", "flaser", "truepos", "none"]
_KEYWORDS = ("FLASER", "ROBOTLASER1", "RAWLASER1", "ODOM", "TRUEPOS", "PARAM", "SYNC", "NEFF")


def carmen_angles(n: int) -> NDArray[np.float64]:
    """Beam angles (rad) of an ``n``-beam FLASER scan in CARMEN's convention."""
    if n in (180, 181):
        step = math.radians(1.0)
    elif n in (360, 361):
        step = math.radians(0.5)
    elif n in (400, 401):
        step = math.radians(0.25)
        return -math.radians(50.0) + step * np.arange(n, dtype=np.float64)
    else:
        step = math.pi / max(n - 1, 1)
    return -math.pi / 2 + step * np.arange(n, dtype=np.float64)


class _Bad(Exception):
    pass


def _num(tokens: list[str], i: int, what: str) -> float:
    try:
        v = float(tokens[i])
    except IndexError:
        raise _Bad(f"missing {what} (token {i + 1})") from None
    except ValueError:
        raise _Bad(f"{what} is not a number: {tokens[i]!r} (token {i + 1})") from None
    if not math.isfinite(v):
        raise _Bad(f"{what} is not finite: {tokens[i]!r} (token {i + 1})")
    return v


def _count(tokens: list[str], i: int, what: str) -> int:
    v = _num(tokens, i, what)
    if v != int(v) or not 0 < v <= 100_000:
        raise _Bad(f"{what} must be a positive integer, got {tokens[i]!r}")
    return int(v)


def _ranges(tokens: list[str], start: int, n: int) -> NDArray[np.float64]:
    if len(tokens) < start + n:
        raise _Bad(f"expected {n} ranges, the line has only {max(len(tokens) - start, 0)}")
    try:
        r = np.array(tokens[start : start + n], dtype=np.float64)
    except ValueError:
        bad = next(t for t in tokens[start : start + n] if not is_number(t))
        raise _Bad(f"range {bad!r} is not a number") from None
    return r


def _pose(tokens: list[str], i: int, what: str) -> Pose:
    return (
        _num(tokens, i, f"{what} x"),
        _num(tokens, i + 1, f"{what} y"),
        _num(tokens, i + 2, f"{what} theta"),
    )


def _prescan(path: Path, lines: int = 2000) -> tuple[bool, bool]:
    """(has TRUEPOS, has NEFF) among the first lines."""
    truepos = neff = False
    for _, text, _ in islice(text_lines(path), lines):
        truepos |= text.startswith("TRUEPOS")
        neff |= text.startswith("NEFF")
    return truepos, neff


def read_carmen(
    path: str | os.PathLike[str],
    meta_out: dict[str, Any] | None = None,
    truth: Truth = "auto",
) -> Iterator[ScanRecord]:
    p = Path(path)
    has_truepos, has_neff = _prescan(p) if truth == "auto" else (False, False)
    use_truepos = truth == "truepos" or (truth == "auto" and has_truepos)
    use_flaser = truth == "flaser" or (truth == "auto" and not has_truepos and has_neff)
    meta = meta_out if meta_out is not None else {}
    meta.setdefault("source_format", "carmen")
    meta.setdefault("range_max", 50.0)
    if use_flaser:
        meta["truth"] = "FLASER pose (GMapping-corrected log)"
    elif use_truepos:
        meta["truth"] = "TRUEPOS"
    last_odom: Pose | None = None
    last_true: Pose | None = None
    for lineno, text, complete in text_lines(p):  # only the last line can be incomplete
        tokens = text.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        kind = tokens[0]
        try:
            rec: ScanRecord | None = None
            if kind == "FLASER":
                n = _count(tokens, 1, "beam count")
                r = _ranges(tokens, 2, n)
                pose = _pose(tokens, 2 + n, "laser pose")
                odom = _pose(tokens, 5 + n, "odometry")
                t = _num(tokens, 8 + n, "ipc timestamp")
                true = pose if use_flaser else (last_true if use_truepos else None)
                rec = ScanRecord.of(t, carmen_angles(n), r, odometry=odom, truth=true)
            elif kind in ("ROBOTLASER1", "RAWLASER1"):
                start = _num(tokens, 2, "start angle")
                res = _num(tokens, 4, "angular resolution")
                n = _count(tokens, 8, "beam count")
                r = _ranges(tokens, 9, n)
                nrem = int(_num(tokens, 9 + n, "remission count"))
                i = 10 + n + nrem
                if kind == "ROBOTLASER1":
                    odom = _pose(tokens, i + 3, "robot pose")
                    t = _num(tokens, i + 11, "ipc timestamp")
                else:
                    odom = last_odom  # type: ignore[assignment]
                    t = _num(tokens, i, "ipc timestamp")
                true = last_true if use_truepos else None
                angles = start + res * np.arange(n, dtype=np.float64)
                rec = ScanRecord.of(t, angles, r, odometry=odom, truth=true)
            elif kind == "ODOM":
                last_odom = _pose(tokens, 1, "odometry")
            elif kind == "TRUEPOS":
                last_true = _pose(tokens, 1, "true pose")
            elif kind == "PARAM" and len(tokens) >= 3:
                _param(tokens[1], tokens[2], meta)
        except (_Bad, ValueError) as e:
            if not complete:
                log.warning("%s:%d: truncated last line skipped (%s)", p, lineno, e)
                return
            raise ScanLogError(f"{kind}: {e}", path=str(p), line=lineno) from None
        if rec is not None:
            yield rec


def _param(name: str, value: str, meta: dict[str, Any]) -> None:
    try:
        v = float(value)
    except ValueError:
        return
    if name == "robot_frontlaser_offset":
        meta["frontlaser_offset"] = v  # FLASER poses are the laser's: not used
    elif name == "robot_front_laser_max":
        meta["range_max"] = v


def is_carmen(head: bytes) -> bool:
    for line in head.decode("latin-1").splitlines()[:50]:
        tokens = line.split()
        if not tokens:
            continue
        if tokens[0].startswith("#"):
            continue
        return tokens[0] in _KEYWORDS or tokens[0].endswith("LASER") or tokens[0] == "RLASER"
    return False
