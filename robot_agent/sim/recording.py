"""Recording a simulated run: scans with odometry and ground truth, into one log file.

INTERIM FORMAT. The scan-log format belongs to the SLAM side (``ScanLogWriter`` /
``ScanRecord``, issue 4); until it lands, runs are written as one ``.npz`` bundle by
:class:`NpzLogWriter`. Everything that knows the file format is in this module, and
:func:`open_log` is the only function ``fleetmap sim-log`` calls to get a writer: swapping
formats means returning the scan-log writer there (its ``write(record)`` takes the same
fields) and moving the full-rate truth into that format's ground-truth records.

The ``.npz`` bundle (``numpy.load(path)``), all float64 unless noted:

=================  =======================================================================
``format``         ``"fleetmap-sim-npz"``; ``version``: 1; ``meta``: a JSON string
``stamp``          (S,) time of each scan (its first sample), seconds
``offsets``        (S+1,) int64: samples of scan i are ``[offsets[i], offsets[i+1])``
``angles``         (N,) REP-103 angles in the lidar frame, rad, measurement order
``ranges``         (N,) metres (invalid samples already dropped)
``times``          (N,) time of each sample, seconds
``quality``        (N,) uint8
``odometry``       (S, 3) x, y, theta at each stamp, integrated from the commanded wheel
                   rates (odometry frame: the start pose is the origin)
``truth``          (S, 3) true base pose at each stamp (world frame)
``truth_lidar``    (S, 3) true lidar pose at each stamp (base pose composed with the mount)
``truth_t``        (T,) and ``truth_pose`` (T, 3): the full-rate ground-truth trajectory
=================  =======================================================================
"""

from __future__ import annotations

import io
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.persist import atomic_write_bytes

__all__ = ["LOG_FORMAT", "NpzLogWriter", "ScanRecord", "SimLog", "open_log", "read_log"]

LOG_FORMAT = "fleetmap-sim-npz"
LOG_VERSION = 1

Pose = tuple[float, float, float]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ScanRecord:
    """One scan as logs carry it: the fields (and their order) of the scan log's
    ``ScanRecord``, plus the sample qualities and the lidar's own true pose."""

    t: float
    angles: FloatArray
    ranges: FloatArray
    odometry: Pose | None = None
    truth: Pose | None = None
    times: FloatArray | None = None
    # beyond the scan log's fields: kept in the interim bundle only
    quality: NDArray[np.uint8] | None = None
    truth_lidar: Pose | None = None


class LogError(ValueError):
    """A log file that is not a simulator log, or is damaged; names the file and field."""


class NpzLogWriter:
    """Collects records and writes the bundle atomically on :meth:`close`."""

    def __init__(self, path: str | os.PathLike[str], meta: dict[str, Any]) -> None:
        self.path = Path(path)
        self.meta = dict(meta)
        self._records: list[ScanRecord] = []
        self._truth: tuple[FloatArray, FloatArray] | None = None
        self._closed = False

    def __enter__(self) -> NpzLogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        # a failed run still leaves what was recorded so far (never lose data)
        self.close()

    def write(self, record: ScanRecord) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: log already closed")
        self._records.append(record)

    def write_truth(self, t: FloatArray, poses: FloatArray) -> None:
        """The full-rate ground truth (times (T,), poses (T, 3))."""
        self._truth = (np.asarray(t, dtype=np.float64), np.asarray(poses, dtype=np.float64))

    def __len__(self) -> int:
        return len(self._records)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        recs = self._records
        counts = np.array([len(r.ranges) for r in recs], dtype=np.int64)

        def poses(name: str) -> FloatArray:
            nan = (math.nan,) * 3
            rows = [nan if getattr(r, name) is None else getattr(r, name) for r in recs]
            return np.asarray(rows, dtype=np.float64).reshape(-1, 3)

        def cat(name: str, dtype: type, missing: float) -> NDArray[Any]:
            parts: list[NDArray[Any]] = []
            for r in recs:
                v = getattr(r, name)
                n = len(r.ranges)
                parts.append(
                    np.full(n, missing, dtype=dtype) if v is None else np.asarray(v, dtype)
                )
            return np.concatenate(parts) if parts else np.zeros(0, dtype=dtype)

        truth_t, truth_pose = self._truth or (np.zeros(0), np.zeros((0, 3)))
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            format=np.array(LOG_FORMAT),
            version=np.array(LOG_VERSION),
            meta=np.array(json.dumps(self.meta, sort_keys=True)),
            stamp=np.array([r.t for r in recs], dtype=np.float64),
            offsets=np.concatenate(([0], np.cumsum(counts))).astype(np.int64),
            angles=cat("angles", np.float64, math.nan),
            ranges=cat("ranges", np.float64, math.nan),
            times=np.concatenate(
                [np.full(len(r.ranges), r.t) if r.times is None else r.times for r in recs]
            )
            if recs
            else np.zeros(0),
            quality=cat("quality", np.uint8, 0),
            odometry=poses("odometry"),
            truth=poses("truth"),
            truth_lidar=poses("truth_lidar"),
            truth_t=truth_t,
            truth_pose=truth_pose.reshape(-1, 3),
        )
        atomic_write_bytes(self.path, buf.getvalue())


def open_log(path: str | os.PathLike[str], meta: dict[str, Any]) -> NpzLogWriter:
    """The writer ``fleetmap sim-log`` records into (swap point for the scan-log format)."""
    return NpzLogWriter(path, meta)


@dataclass(frozen=True, eq=False)
class SimLog:
    meta: dict[str, Any]
    records: list[ScanRecord]
    truth_t: FloatArray
    truth_pose: FloatArray


def read_log(path: str | os.PathLike[str]) -> SimLog:
    """Read a bundle written by :class:`NpzLogWriter`; LogError names what is wrong."""
    p = Path(path)
    try:
        z = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise LogError(f"{p}: not a readable .npz simulator log: {e}") from e
    with z:
        need = ("format", "version", "meta", "stamp", "offsets", "angles", "ranges", "times")
        missing = [k for k in need if k not in z.files]
        if missing:
            raise LogError(f"{p}: missing field(s) {', '.join(missing)}")
        if str(z["format"]) != LOG_FORMAT or int(z["version"]) != LOG_VERSION:
            raise LogError(
                f"{p}: format {z['format']!s} v{z['version']!s}, expected "
                f"{LOG_FORMAT} v{LOG_VERSION}"
            )
        off = z["offsets"]
        n = int(off[-1]) if off.size else 0
        if off.size != z["stamp"].size + 1 or any(z[k].size != n for k in ("angles", "ranges")):
            raise LogError(f"{p}: field 'offsets' does not match the sample arrays")
        d = {k: z[k] for k in z.files}
    recs = []
    for i in range(d["stamp"].size):
        a, b = int(d["offsets"][i]), int(d["offsets"][i + 1])

        def pose(name: str, i: int = i) -> Pose | None:
            row = d[name][i] if name in d else None
            if row is None or not np.all(np.isfinite(row)):
                return None
            return (float(row[0]), float(row[1]), float(row[2]))

        recs.append(
            ScanRecord(
                t=float(d["stamp"][i]),
                angles=d["angles"][a:b],
                ranges=d["ranges"][a:b],
                times=d["times"][a:b],
                quality=d["quality"][a:b],
                odometry=pose("odometry"),
                truth=pose("truth"),
                truth_lidar=pose("truth_lidar"),
            )
        )
    return SimLog(json.loads(str(d["meta"])), recs, d["truth_t"], d["truth_pose"])
