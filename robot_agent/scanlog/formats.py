"""Opening a scan log of any supported format, with ``auto`` detection from its content."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robot_agent.scanlog.breezyslam import FIRST_RANGE, is_breezyslam, read_breezyslam
from robot_agent.scanlog.carmen import is_carmen, read_carmen
from robot_agent.scanlog.errors import ScanLogError
from robot_agent.scanlog.fleetmap_log import MAGIC, count_fleetmap_records, read_fleetmap_log
from robot_agent.scanlog.record import ScanRecord
from robot_agent.scanlog.text import read_head, text_lines

__all__ = ["FORMATS", "LogInfo", "count_records", "detect_format", "open_log"]

FORMATS = ("auto", "carmen", "breezyslam", "fleetmap")


@dataclass
class LogInfo:
    """An opened log: its format, its metadata (filled as reading proceeds; e.g.
    ``sensor_pose``, ``range_max``, ``truth``) and its records."""

    path: Path
    format: str
    records: Iterator[ScanRecord]
    meta: dict[str, Any] = field(default_factory=dict)


def detect_format(path: str | os.PathLike[str]) -> str:
    p = Path(path)
    if not p.is_file():
        raise ScanLogError("no such file", path=str(p))
    with open(p, "rb") as f:
        if f.read(len(MAGIC)) == MAGIC:
            return "fleetmap"
    head = read_head(p)
    if is_carmen(head):
        return "carmen"
    if is_breezyslam(head):
        return "breezyslam"
    first = head.decode("latin-1").splitlines()[:1]
    raise ScanLogError(
        "cannot tell the log format (not fleetmap, CARMEN or BreezySLAM); first line: "
        f"{(first[0][:60] if first else '')!r}",
        path=str(p),
    )


def open_log(path: str | os.PathLike[str], fmt: str = "auto") -> LogInfo:
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    p = Path(path)
    if fmt == "auto":
        fmt = detect_format(p)
    elif not p.is_file():
        raise ScanLogError("no such file", path=str(p))
    meta: dict[str, Any] = {}
    if fmt == "fleetmap":
        records = read_fleetmap_log(p, meta)
    elif fmt == "carmen":
        records = read_carmen(p, meta)
    else:
        records = read_breezyslam(p, meta)
    return LogInfo(p, fmt, records, meta)


def count_records(path: str | os.PathLike[str], fmt: str) -> int:
    """How many scans the log holds (a quick pass, for progress bars)."""
    if fmt == "fleetmap":
        return count_fleetmap_records(path)
    n = 0
    for _, text, _ in text_lines(path):
        if fmt == "carmen":
            n += text.startswith(("FLASER", "ROBOTLASER1", "RAWLASER1"))
        else:
            n += len(text.split(maxsplit=FIRST_RANGE + 1)) > FIRST_RANGE
    return n
