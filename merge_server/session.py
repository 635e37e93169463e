"""Read a ``fleetmap slam`` session directory (graph.json + submaps.npz, the README's
"SLAM" section) as a :class:`Trajectory` of submaps for the fleet graph.

A submap's grid sits in its trajectory's map frame at ``pose * origin^-1 * (grid_origin +
cells)``; its cells are log-odds x ``log_odds_scale`` (0 = never seen). Consecutive submaps
are held to each other by a drift model (``SESSION_SIGMA``: 5 cm + 2 % and 0.5 deg + 0.2
deg per metre between their centres), not by the session's own edge covariances.
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from merge_server.errors import InputError
from merge_server.merging.gridmap import GridMap
from merge_server.merging.se2 import Rigid2
from merge_server.merging.trajectory import Submap, Trajectory, chain

__all__ = ["SESSION_SIGMA", "Session", "is_session", "read_session"]

SESSION_SIGMA = (0.05, 0.02, math.radians(0.5), math.radians(0.2))


@dataclass(frozen=True, eq=False)
class Session:
    trajectory: Trajectory
    nodes: list[tuple[float, Rigid2, int]]  # (stamp, pose in the map frame, nearest submap)


def is_session(path: str | Path) -> bool:
    return Path(path).is_dir()


def _pose(v: Any, where: str) -> Rigid2:
    if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, int | float) for x in v)):
        raise InputError(f"{where}: expected [x, y, theta], got {v!r}")
    try:
        return Rigid2(*(float(x) for x in v))
    except ValueError as e:
        raise InputError(f"{where}: {e}") from e


def read_session(path: str | Path, tid: str) -> Session:
    d = Path(path)
    gj, npz = d / "graph.json", d / "submaps.npz"
    try:
        doc = json.loads(gj.read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"{gj}: cannot read: {e.strerror or e}") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{gj}: not valid JSON: {e}") from e
    if not isinstance(doc, dict) or doc.get("format") != "fleetmap-graph":
        raise InputError(f"{gj}: not a fleetmap-graph file ('format' is not 'fleetmap-graph')")
    if doc.get("version") != 1:
        raise InputError(f"{gj}: unsupported version {doc.get('version')!r} (expected 1)")
    scale = doc.get("log_odds_scale")
    if not isinstance(scale, int | float) or scale <= 0:
        raise InputError(f"{gj}: 'log_odds_scale' must be a positive number, got {scale!r}")
    try:
        arrays = np.load(npz)
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise InputError(f"{npz}: cannot read: {e}") from e
    subs: list[Submap] = []
    with arrays:
        for k, s in enumerate(doc.get("submaps") or []):
            where = f"{gj}: submaps[{k}]"
            if not isinstance(s, dict):
                raise InputError(f"{where}: expected an object")
            key = f"submap_{s.get('id')}"
            if key not in arrays:
                raise InputError(f"{npz}: no array {key!r} (named by {where})")
            lo = np.asarray(arrays[key])
            res = s.get("resolution")
            if lo.ndim != 2 or lo.dtype != np.int8:
                raise InputError(f"{npz}: {key} must be a 2-D int8 array")
            if not isinstance(res, int | float) or not res > 0:
                raise InputError(f"{where}: 'resolution' must be > 0, got {res!r}")
            go = s.get("grid_origin")
            if not (isinstance(go, list) and len(go) == 2):
                raise InputError(f"{where}: 'grid_origin' must be [x, y], got {go!r}")
            p = 1.0 / (1.0 + np.exp(-lo.astype(np.float32) / float(scale)))
            data = np.rint(100.0 * p).astype(np.int8)
            data[lo == 0] = -1
            frame = _pose(s.get("origin"), f"{where}.origin").inverse() @ Rigid2(
                float(go[0]), float(go[1]), 0.0
            )
            grid = GridMap(data, float(res), frame)
            subs.append(Submap(grid, _pose(s.get("pose"), f"{where}.pose")))
    if not subs:
        raise InputError(f"{gj}: the session has no submaps")
    traj = chain(tid, subs, SESSION_SIGMA)
    centres = np.array([s.centre() for s in subs])
    nodes = []
    for k, n in enumerate(doc.get("nodes") or []):
        if not isinstance(n, dict):
            raise InputError(f"{gj}: nodes[{k}]: expected an object")
        pose = _pose(n.get("pose"), f"{gj}: nodes[{k}].pose")
        near = int(np.argmin(((centres - [pose.x, pose.y]) ** 2).sum(axis=1)))
        stamp = n.get("stamp")
        nodes.append((float(stamp) if isinstance(stamp, int | float) else math.nan, pose, near))
    return Session(traj, nodes)
