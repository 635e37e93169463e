"""The merge server's fleet state on disk: each robot's last map, the maps robots left behind
when they started new ones (retired), the accepted transforms and the global map, so that a
restarted server serves the same global map at once."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from merge_server.merging.engine import Placement
from protocol.errors import DecodeError
from protocol.grid import OccupancyGrid
from protocol.gridcodec import decode_snapshot, encode_snapshot
from protocol.messages import MapSnapshot
from protocol.persist import move_aside
from protocol.statefile import load_or_move_aside, save_state

__all__ = ["RestoredFleet", "load_fleet_state", "save_fleet_state"]

log = logging.getLogger(__name__)
KIND, VERSION = "merge-server", 1


@dataclass
class RestoredFleet:
    robot_maps: dict[str, MapSnapshot] = field(default_factory=dict)
    engine_state: dict[str, Any] = field(default_factory=dict)
    placements: dict[str, tuple[float, float, float, float, float, float]] = field(
        default_factory=dict
    )  # x, y, theta, score, 0, placed (1.0/0.0)
    methods: dict[str, str] = field(default_factory=dict)
    placement_maps: dict[str, str] = field(default_factory=dict)  # the map each is for
    retired: dict[str, MapSnapshot] = field(default_factory=dict)  # node -> its last map
    global_map_id: str = ""
    global_seq: int = 0
    global_grid: OccupancyGrid | None = None


def save_fleet_state(path: Path, snap: dict[str, Any]) -> int:
    robots = {}
    for rid, (map_id, seq, grid) in snap["robots"].items():
        robots[rid] = encode_snapshot(grid, source=rid, map_id=map_id, seq=seq, stamp=0.0).encode()
    placements: dict[str, list[float]] = {}
    methods: dict[str, str] = {}
    placement_maps: dict[str, str] = {}
    for rid, p in snap["placements"].items():
        assert isinstance(p, Placement)
        t = p.transform
        placements[rid] = (
            [t.x, t.y, t.theta, p.score, 0.0, 1.0]
            if t is not None and p.placed
            else [0.0, 0.0, 0.0, p.score, 0.0, 0.0]
        )
        methods[rid] = p.method
        if p.map_id:
            placement_maps[rid] = p.map_id
    retired = {
        node: encode_snapshot(grid, source="retired", map_id=mid, seq=0, stamp=0.0).encode()
        for node, (mid, grid) in snap.get("retired", {}).items()
    }
    map_id, seq, grid = snap["global"]
    glob = (
        None
        if grid is None
        else encode_snapshot(grid, source="global", map_id=map_id, seq=seq, stamp=0.0).encode()
    )
    data = {
        "robots": robots,
        "engine": snap["engine"],
        "placements": placements,
        "methods": methods,
        "placement_maps": placement_maps,
        "retired": retired,
        "global": {"map_id": map_id, "seq": seq, "snapshot": glob},
    }
    return save_state(path, KIND, VERSION, data)


def load_fleet_state(path: Path) -> tuple[RestoredFleet | None, str]:
    """The saved fleet (or None) and a log message; a damaged file is moved aside."""
    data, message = load_or_move_aside(path, KIND, VERSION)
    if data is None:
        return None, message
    out = RestoredFleet()
    try:
        for rid, raw in dict(data["robots"]).items():
            out.robot_maps[str(rid)] = MapSnapshot.decode(raw)
        out.engine_state = dict(data["engine"])
        for rid, p in dict(data["placements"]).items():
            vals = [float(v) for v in p]
            if len(vals) != 6:
                raise ValueError(f"placements.{rid}: expected 6 numbers")
            out.placements[str(rid)] = (vals[0], vals[1], vals[2], vals[3], vals[4], vals[5])
        out.methods = {str(k): str(v) for k, v in dict(data.get("methods", {})).items()}
        out.placement_maps = {
            str(k): str(v) for k, v in dict(data.get("placement_maps", {})).items()
        }
        for node, raw in dict(data.get("retired", {})).items():  # absent before map ids
            out.retired[str(node)] = MapSnapshot.decode(raw)
        glob = dict(data["global"])
        if glob.get("snapshot") is not None:
            snap = MapSnapshot.decode(glob["snapshot"])
            out.global_grid = decode_snapshot(snap)
            out.global_map_id, out.global_seq = snap.map_id, snap.seq
    except (KeyError, TypeError, ValueError, DecodeError) as e:
        try:
            moved = move_aside(path)
        except OSError as e2:
            return None, f"{path}: saved state unusable ({e}); could not move it aside: {e2}"
        return None, f"{path}: saved state unusable ({e}); moved aside to {moved}"
    return out, message
