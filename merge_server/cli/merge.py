"""``fleetmap merge``: merge map_server maps (YAML + PGM/PNG) into the first map's frame.

    fleetmap merge A.yaml B.yaml [C.yaml ...] [-o merged.yaml] [--json] [--init-poses FILE]
    fleetmap merge sessA/ sessB/ [...] [-o merged.yaml] [--json]

Session directories (``fleetmap slam --out DIR``: graph.json + submaps.npz) go through the
fleet pose graph (:mod:`merge_server.merging.fleet_graph`): every submap of a later session
matched against the earlier sessions' maps, the consistent matches and each session's submap
chain optimized together, the first session's first submap pinned. ``--json`` prints
``{"reference": DIR, "sessions": [{"session", "placed", "submaps", "candidates",
"constraints", "transform" (best rigid fit: session map frame -> the first one's),
"submap_poses": [[x, y, theta]], "trajectory": [[stamp, x, y, theta]] (every node's pose
moved with its nearest submap), "reason" (when not placed)}], "outputs"}``; the merged map
is every placed submap rendered at its optimized pose.

Writes ``merged.yaml`` + ``merged.pgm`` + ``merged.png`` and ``merged_overlay.png`` (each
robot's map in its own colour, cells the maps disagree on in magenta). ``--json`` prints
``{"reference": "A.yaml", "maps": [{"map": "B.yaml", "placed": true, "transform": {"x": m,
"y": m, "theta": rad}, "score": s, "method": "orb"}, ...], "outputs": [...]}``; a transform
maps points of that map's frame (metres, as its YAML origin defines) into A's map frame.

``--init-poses FILE``: JSON ``{"B.yaml": {"x": 1.5, "y": -2.0, "theta": 0.3}, ...}``, the
known pose of each map's frame in A's map frame (metres, radians), keyed by the path as given
on the command line or by its file name; those maps are placed there (refined where their
overlap verifies a nearby fit).

Exit status: 0 all placed; 2 unreadable input (names the file and what is wrong); 3 some map
could not be placed (the outputs hold the placed ones).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from merge_server.cli.overlay import overlay_image
from merge_server.convert import from_occupancy, to_occupancy
from merge_server.errors import InputError
from merge_server.merging.engine import MergeEngine, Placement
from merge_server.merging.fleet_graph import FleetGraph, TrajectoryPlacement, render_fleet
from merge_server.merging.fuse import FusedMap, fuse
from merge_server.merging.gridmap import GridMap
from merge_server.merging.piecewise import place_piecewise
from merge_server.merging.se2 import Rigid2
from merge_server.merging.trajectory import Trajectory, render
from merge_server.session import is_session, read_session
from protocol.errors import DecodeError
from protocol.mapfile import read_map, write_map, write_png

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("maps", nargs="+", metavar="MAP.yaml", help="maps; the first is the frame")
    p.add_argument("-o", "--output", default="merged.yaml", help="merged map YAML to write")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--init-poses", metavar="FILE", help="JSON of known map poses (see --help)")


def _read_init_poses(path: str, maps: list[str]) -> dict[int, Rigid2]:
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"{path}: cannot read initial poses: {e.strerror or e}") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not valid JSON: {e}") from e
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a JSON object keyed by map path")
    out: dict[int, Rigid2] = {}
    for key, value in doc.items():
        idx = [i for i, m in enumerate(maps) if key in (m, Path(m).name)]
        if not idx:
            raise InputError(f"{path}: key {key!r} is not one of the maps given")
        if idx[0] == 0:
            raise InputError(f"{path}: key {key!r} is the reference map (its pose is the frame)")
        if not isinstance(value, dict):
            raise InputError(f'{path}: {key!r}: expected {{"x": m, "y": m, "theta": rad}}')
        nums = []
        for f in ("x", "y", "theta"):
            v = value.get(f)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InputError(f"{path}: {key!r}: '{f}' must be a finite number, got {v!r}")
            nums.append(float(v))
        out[idx[0]] = Rigid2(*nums)
    return out


def _fuse_with_pieces(
    gm: dict[str, GridMap],
    reference: str,
    placements: dict[str, Placement],
    pieces: dict[str, tuple[TrajectoryPlacement, Trajectory]],
) -> FusedMap:
    """Rigidly placed maps at their transforms, piecewise ones as their pieces at their
    optimized poses, fused by log-odds; the overlay shows each map (all its pieces) in one
    colour."""
    grids: dict[str, GridMap] = {}
    poses: dict[str, Rigid2] = {}
    owner: dict[str, str] = {}
    for rid, p in placements.items():
        if p.placed and p.transform is not None:
            grids[rid], poses[rid], owner[rid] = gm[rid], p.transform, rid
    for rid, (pp, traj) in pieces.items():
        for k, (sub, q) in enumerate(zip(traj.submaps, pp.poses, strict=True)):
            key = f"{rid}#{k}"
            grids[key], poses[key], owner[key] = sub.grid, q, rid
    f = fuse(grids, poses, reference)
    layers: dict[str, NDArray[np.int8]] = {}
    for key, layer in f.layers.items():
        rid = owner[key]
        prev = layers.get(rid)
        layers[rid] = layer if prev is None else np.where(prev >= 0, prev, layer)
    return FusedMap(f.grid, f.conflict, layers)


def _merge_sessions(args: argparse.Namespace) -> tuple[dict[str, Any], bool]:
    """Session directories through the fleet graph (see the module docstring)."""
    dirs: list[str] = list(args.maps)
    if not all(is_session(d) for d in dirs):
        raise InputError("give either session directories or map files, not both")
    if args.init_poses:
        raise InputError("--init-poses is for map files, not session directories")
    sessions = [read_session(d, f"{i}:{d}") for i, d in enumerate(dirs)]
    fleet = FleetGraph()
    for s in sessions:
        fleet.add(s.trajectory)
    placements = fleet.solve()
    subs, poses = render_fleet([s.trajectory for s in sessions], placements)
    fused = render(subs, poses, subs[0].grid.resolution)
    out = Path(args.output)
    written = [str(p) for p in write_map(out, to_occupancy(fused))]
    rows = []
    for s, d in zip(sessions, dirs, strict=True):
        t = s.trajectory
        p = placements[t.id]
        row: dict[str, Any] = {"session": d, "placed": p.placed, "submaps": len(t.submaps)}
        row["candidates"] = p.candidates
        if p.placed and p.transform is not None:
            tf = p.transform
            row["transform"] = {"x": tf.x, "y": tf.y, "theta": tf.theta}
            row["constraints"] = len(p.constraints)
            row["submap_poses"] = [[round(v, 4) for v in q.pose] for q in p.poses]
            row["trajectory"] = [
                [stamp, *(round(v, 4) for v in (p.poses[k] @ t.submaps[k].pose.inverse() @ q).pose)]
                for stamp, q, k in s.nodes
            ]
        else:
            row["reason"] = p.reason
        rows.append(row)
    result = {"reference": dirs[0], "sessions": rows, "outputs": written}
    return result, all(r["placed"] for r in rows)


def _merge(args: argparse.Namespace) -> tuple[dict[str, Any], bool]:
    maps: list[str] = list(args.maps)
    if len(maps) < 2:
        raise InputError("need at least two maps")
    if any(is_session(m) for m in maps):
        return _merge_sessions(args)
    grids = []
    for m in maps:
        try:
            grids.append(read_map(m))
        except (DecodeError, OSError) as e:
            raise InputError(str(e) if m in str(e) else f"{m}: {e}") from e
    init = _read_init_poses(args.init_poses, maps) if args.init_poses else {}
    ids = [f"{i}:{m}" for i, m in enumerate(maps)]
    engine = MergeEngine(reference=ids[0])
    gm = {rid: from_occupancy(g) for rid, g in zip(ids, grids, strict=True)}
    for rid, g in gm.items():
        engine.update(rid, g)
    for i, pose in init.items():
        engine.set_initial_pose(ids[i], pose)
    placements = engine.solve()
    pieces: dict[str, tuple[TrajectoryPlacement, Trajectory]] = {}
    for rid in ids[1:]:
        if not placements[rid].placed:
            got = place_piecewise(gm[ids[0]], gm[rid])
            if got[0].placed:
                pieces[rid] = got
    fused = _fuse_with_pieces(gm, ids[0], placements, pieces) if pieces else engine.fuse()
    out = Path(args.output)
    written: list[str] = []
    if fused is not None:
        written = [str(p) for p in write_map(out, to_occupancy(fused.grid))]
        ov = out.with_name(out.stem + "_overlay.png")
        write_png(ov, overlay_image(fused))
        written.append(str(ov))
    rows = []
    for rid, m in zip(ids[1:], maps[1:], strict=True):
        p = placements[rid]
        row: dict[str, Any] = {"map": m, "placed": p.placed or rid in pieces, "piecewise": False}
        if p.transform is not None:
            t = p.transform
            row["transform"] = {"x": t.x, "y": t.y, "theta": t.theta}
            row["score"] = round(p.score, 4)
            row["method"] = p.method
            if p.via is not None and p.via != ids[0]:
                row["via"] = maps[ids.index(p.via)]
        elif rid in pieces:
            pp, traj = pieces[rid]
            assert pp.transform is not None
            t = pp.transform
            row["piecewise"] = True
            row["transform"] = {"x": t.x, "y": t.y, "theta": t.theta}
            row["method"] = "piecewise"
            row["rigid_reason"] = p.reason
            row["constraints"] = len(pp.constraints)
            row["pieces"] = [
                {"map_pose": list(s.pose.pose), "pose": list(q.pose)}
                for s, q in zip(traj.submaps, pp.poses, strict=True)
            ]
        else:
            row["reason"] = p.reason
        rows.append(row)
    result = {"reference": maps[0], "maps": rows, "outputs": written}
    return result, all(r["placed"] for r in rows)


def _say(text: str, stream: TextIO | None = None) -> None:
    """The command's output (a CLI prints; library code does not)."""
    (stream or sys.stdout).write(text + "\n")


def run(args: argparse.Namespace) -> int:
    try:
        result, all_placed = _merge(args)
    except InputError as e:
        _say(f"fleetmap merge: {e}", sys.stderr)
        return 2
    except OSError as e:
        _say(f"fleetmap merge: cannot write {args.output}: {e}", sys.stderr)
        return 1
    if args.json:
        _say(json.dumps(result))
    elif "sessions" in result:
        _say(f"reference: {result['reference']}")
        for r in result["sessions"][1:]:
            if r["placed"]:
                t = r["transform"]
                _say(
                    f"{r['session']}: x={t['x']:.3f} m y={t['y']:.3f} m "
                    f"theta={math.degrees(t['theta']):.2f} deg ({r['constraints']} consistent "
                    f"of {r['candidates']} verified submap matches)"
                )
            else:
                _say(f"{r['session']}: NOT PLACED: {r['reason']}")
        for f in result["outputs"]:
            _say(f"wrote {f}")
    else:
        _say(f"reference: {result['reference']}")
        for r in result["maps"]:
            if r["placed"]:
                t = r["transform"]
                _say(
                    f"{r['map']}: x={t['x']:.3f} m y={t['y']:.3f} m "
                    f"theta={math.degrees(t['theta']):.2f} deg score={r['score']:.3f} "
                    f"({r['method']})"
                )
            else:
                _say(f"{r['map']}: NOT PLACED: {r['reason']}")
        for f in result["outputs"]:
            _say(f"wrote {f}")
    return 0 if all_placed else 3
