"""``fleetmap demo``: a simulated fleet maps a building and the merge server merges it live.

A merge server (the zenoh router) and N robot agents run as separate processes on loopback,
each robot in the same bundled world at a random start pose that nobody tells the server;
each explores its own frontiers from its own SLAM map and pose (goals coordinated by the
server once it is placed; no robot reads the truth) with the real SLAM, the real RPLIDAR
driver talking to the byte-exact emulator, and the real drive controller. This process
watches the fleet like any zenoh client would, then scores the result against the
simulator's ground truth.

Every run starts empty: the state a previous run left in ``--out`` (the server's placements
and maps, the robots' maps) is deleted first, so no placement of an earlier run is reported
as this one's. ``--resume`` keeps it: the server restores its fleet, the robots their maps,
and each simulated robot starts where the previous run's truth log left it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import zenoh

from fleetmap.coverage_report import coverage_over_time, write_coverage
from fleetmap.devtools.loopback import free_port
from fleetmap.devtools.procstat import ProcUsage, proc_usage
from fleetmap.devtools.progress import Progress
from fleetmap.report import (
    RobotTruth,
    ate_aligned_rms,
    ate_rms,
    merge_error,
    read_truth,
    render_report,
)
from merge_server.render import render_paths
from protocol.errors import DecodeError, KeyExprError, SequenceGap
from protocol.gridcodec import MapReceiver
from protocol.keys import Keys
from protocol.mapfile import read_map, write_map, write_png
from protocol.messages import MapSnapshot, ServerStatus, Transform, decode_map_message
from protocol.se2 import transform_points
from protocol.session import ZenohSettings, close_quietly, open_session
from robot_agent.sim.simulation import random_start_poses
from robot_agent.sim.world import World
from robot_agent.sim.worlds import bundled_world

__all__ = ["add_arguments", "run"]

KEYS = Keys()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, default=2, help="number of robots (default 2)")
    p.add_argument("--world", type=Path, help="map_server YAML (default: bundled small_house)")
    p.add_argument("--duration", type=float, default=120.0, help="seconds of mapping (default 120)")
    p.add_argument("--out", type=Path, default=Path("demo-out"), help="output folder")
    p.add_argument("--seed", type=int, default=1, help="start poses and noise (default 1)")
    p.add_argument(
        "--lidar-link",
        choices=("emulator", "direct"),
        default="emulator",
        help="emulator: the real RPLIDAR driver on the byte-exact emulator",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from the state a previous demo left in --out (default: start empty)",
    )
    p.add_argument(
        "--no-view", action="store_true", help="do not start `fleetmap view` (the browser view)"
    )
    p.add_argument(
        "--view-listen",
        default="127.0.0.1:8080",
        metavar="HOST:PORT",
        help="where the browser view listens (default 127.0.0.1:8080)",
    )
    p.add_argument(
        "--keep-going",
        action="store_true",
        help="run the whole duration even after exploration is done",
    )


@dataclass
class Observer:
    """A plain zenoh client following the fleet: what a user's viewer would see."""

    session: zenoh.Session
    t0: float
    global_rx: MapReceiver = field(default_factory=MapReceiver)
    transforms: dict[str, Transform] = field(default_factory=dict)
    status: ServerStatus | None = None
    bytes_by_robot: dict[str, dict[str, int]] = field(default_factory=dict)
    placed_at: dict[str, float] = field(default_factory=dict)
    first_map_at: dict[str, float] = field(default_factory=dict)  # first map sample seen
    lock: threading.Lock = field(default_factory=threading.Lock)
    errors: int = 0

    def start(self) -> None:
        s = self.session
        s.declare_subscriber(KEYS.wildcard("global.transform"), self._on_transform)
        s.declare_subscriber(KEYS.key("global.status"), self._on_status)
        s.declare_subscriber(KEYS.key("global.map_delta"), self._on_map)
        s.declare_subscriber(f"{KEYS.prefix}/robot/**", self._on_robot)

    def _on_transform(self, s: zenoh.Sample) -> None:
        try:
            tf = Transform.decode(s.payload.to_bytes())
        except DecodeError:
            self.errors += 1
            return
        with self.lock:
            self.transforms[tf.robot_id] = tf
            if tf.placed and tf.robot_id not in self.placed_at:
                self.placed_at[tf.robot_id] = time.monotonic() - self.t0

    def _on_status(self, s: zenoh.Sample) -> None:
        try:
            st = ServerStatus.decode(s.payload.to_bytes())
        except DecodeError:
            self.errors += 1
            return
        with self.lock:
            self.status = st

    def _on_map(self, s: zenoh.Sample) -> None:
        try:
            msg = decode_map_message(s.payload.to_bytes())
            with self.lock:
                if isinstance(msg, MapSnapshot):
                    self.global_rx.on_snapshot(msg)
                else:
                    self.global_rx.on_delta(msg)
        except SequenceGap:
            self.fetch_global()
        except DecodeError:
            self.errors += 1

    def fetch_global(self) -> None:
        """Fetch the global map through its queryable (callback-safe: answered later)."""
        threading.Thread(target=self._fetch, daemon=True).start()

    def _fetch(self) -> None:
        for reply in self.session.get(KEYS.key("global.map"), timeout=5.0):
            if reply.ok is None:
                continue
            try:
                snap = MapSnapshot.decode(reply.ok.payload.to_bytes())
            except DecodeError:
                self.errors += 1
                continue
            with self.lock:
                self.global_rx.on_snapshot(snap)

    def _on_robot(self, s: zenoh.Sample) -> None:
        try:
            stream, rid = KEYS.parse(str(s.key_expr))
        except KeyExprError:
            return
        if rid is None:
            return
        with self.lock:
            d = self.bytes_by_robot.setdefault(rid, {})
            d[stream] = d.get(stream, 0) + len(s.payload)
            if stream == "robot.map_delta" and rid not in self.first_map_at:
                self.first_map_at[rid] = time.monotonic() - self.t0


def _toml_list(values: list[str]) -> str:
    return "[" + ", ".join(json.dumps(v) for v in values) + "]"


def _write_configs(
    out: Path,
    world: Path,
    endpoint: str,
    n: int,
    starts: list[tuple[float, float, float]],
    seed: int,
    link: str,
    resume: bool,
) -> tuple[Path, list[Path]]:
    cfg_dir = out / "config"
    cfg_dir.mkdir(parents=True, exist_ok=True)
    server = cfg_dir / "server.toml"
    server.write_text(
        f"{MARKER}\n[server]\n"
        f'state_dir = "{out / "server"}"\nreference = "r1"\nsave_interval_s = 10.0\n'
        f"[zenoh]\nlisten = {_toml_list([endpoint])}\nshared_memory = false\n"
        "[merging]\nmin_new_cells = 150\n"
        "[explore]\nautostart = true\n"
    )
    robots = []
    for i in range(n):
        rid = f"r{i + 1}"
        x, y, th = starts[i]
        path = cfg_dir / f"{rid}.toml"
        path.write_text(
            f"{MARKER}\n[robot]\n"
            f'id = "{rid}"\nstate_dir = "{out / rid}"\nresume = {str(resume).lower()}\n'
            f"[zenoh]\nconnect = {_toml_list([endpoint])}\nshared_memory = false\n"
            '[lidar]\ndriver = "sim"\n[motors]\nbackend = "sim"\n'
            f'[sim]\nworld = "{world}"\nstart = [{x:.4f}, {y:.4f}, {th:.4f}]\n'
            f'seed = {seed * 100 + i}\nlidar_link = "{link}"\n'
            f'truth_file = "{out / rid / "truth.csv"}"\n'
            # the robots explore on their own SLAM maps and poses; the truth-driven
            # autopilot stays a benchmark baseline only
            "autopilot = false\n[explore]\nautostart = true\n"
        )
        robots.append(path)
    return server, robots


MARKER = "# written by fleetmap demo"
_STATE_DIR = re.compile(r"^(server|r[0-9]+)$")


def _clear_state(out: Path) -> str | None:
    """Delete the state a previous demo left in ``out`` (server/, r1/, r2/ ...); an error
    message instead when those folders are there but ``out`` is not a demo's folder."""
    dirs = [p for p in out.iterdir() if p.is_dir() and _STATE_DIR.match(p.name)]
    if not dirs:
        return None
    cfg = out / "config" / "server.toml"
    try:
        ours = cfg.read_text().startswith(MARKER)
    except OSError:
        ours = False
    if not ours:
        names = ", ".join(sorted(p.name for p in dirs))
        return f"{out} has {names} but no {cfg} of a demo: pick an empty --out folder"
    for p in dirs:
        shutil.rmtree(p)
    return None


def _resumed_starts(
    out: Path, starts: list[tuple[float, float, float]]
) -> list[tuple[float, float, float]]:
    """Each robot's last true pose from the previous run's truth log (its resumed map and
    pose continue from there), or its start pose when there is none."""
    got = []
    for i, start in enumerate(starts):
        try:
            tr = read_truth(out / f"r{i + 1}" / "truth.csv")
        except (OSError, ValueError):
            got.append(start)
            continue
        x, y, th = (float(v) for v in tr.true[-1]) if len(tr.t) else start
        got.append((x, y, th))
    return got


def _spawn(module: str, config: Path, log: IO[bytes]) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", module, "--config", str(config), "--log-level", "INFO"],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
    )


def _stop(procs: list[subprocess.Popen[bytes]], timeout: float = 15.0) -> list[int]:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(timeout))
        except subprocess.TimeoutExpired:
            p.kill()
            codes.append(p.wait(5))
    return codes


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.robots <= 8:
        print("fleetmap demo: --robots must be 1..8", file=sys.stderr)
        return 2
    world_path = (args.world or bundled_world()).resolve()
    try:
        world = World.from_map(world_path)
        truth_grid = read_map(world_path)
    except (OSError, ValueError) as e:
        print(f"fleetmap demo: {world_path}: {e}", file=sys.stderr)
        return 2
    out: Path = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    starts = random_start_poses(world, args.robots, rng, min_separation=2.0, max_separation=6.0)
    if args.resume:
        starts = _resumed_starts(out, starts)
    else:
        try:
            problem = _clear_state(out)
        except OSError as e:
            problem = f"could not clear the previous run's state in {out}: {e}"
        if problem is not None:
            print(f"fleetmap demo: {problem}", file=sys.stderr)
            return 2
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server_cfg, robot_cfgs = _write_configs(
        out, world_path, endpoint, args.robots, starts, args.seed, args.lidar_link, args.resume
    )
    (out / "logs").mkdir(exist_ok=True)
    logs = [open(out / "logs" / "merge-server.log", "wb")]  # noqa: SIM115
    procs = [_spawn("merge_server", server_cfg, logs[0])]
    session = None
    view: subprocess.Popen[bytes] | None = None
    t_start = time.monotonic()
    try:
        session = _connect(endpoint, procs[0])
        obs = Observer(session, t_start)
        obs.start()
        if not args.no_view:
            view = _start_view(out, endpoint, args.view_listen)
        for cfg in robot_cfgs:
            logs.append(open(out / "logs" / f"{cfg.stem}.log", "wb"))  # noqa: SIM115
            procs.append(_spawn("robot_agent", cfg, logs[-1]))
        usage_start = {p.pid: proc_usage(p.pid) for p in procs}
        _watch(obs, procs, args)
        mapped_s = time.monotonic() - t_start
        usage = _usage(procs, usage_start, mapped_s)
        robot_codes = _stop(procs[1:])
        time.sleep(1.5)  # the last global update after the robots' final maps
        with obs.lock:
            status = obs.status
            transforms = dict(obs.transforms)
            grid = obs.global_rx.grid
            placed_at = dict(obs.placed_at)
            first_map_at = dict(obs.first_map_at)
            bytes_by_robot = {k: dict(v) for k, v in obs.bytes_by_robot.items()}
        server_code = _stop(procs[:1])[0]
    finally:
        if view is not None:
            _stop([view], timeout=5.0)
        if session is not None:
            close_quietly(session)
        _stop(procs, timeout=5.0)
        for f in logs:
            f.close()
    truths = {p.stem: read_truth(out / p.stem / "truth.csv") for p in robot_cfgs}
    report = _report(
        args,
        truths,
        transforms,
        status,
        placed_at,
        first_map_at,
        bytes_by_robot,
        mapped_s,
        robot_codes,
        server_code,
    )
    report["processes"] = usage
    if grid is not None:
        write_map(out / "global_map.yaml", grid)
        paths = _fleet_paths(truths, transforms)
        write_png(out / "global_map_paths.png", render_paths(grid, paths))
        report["global_map"] = {
            "file": str(out / "global_map.yaml"),
            "size": [grid.width, grid.height],
            "known_m2": round(float((grid.data >= 0).sum()) * grid.resolution**2, 1),
            "world_free_m2": round(
                float((truth_grid.data == 0).sum()) * truth_grid.resolution**2, 1
            ),
        }
    curve = coverage_over_time(world, truths)
    write_coverage(curve, out)
    report["coverage"] = {
        "final": round(curve[-1][1], 3) if curve else 0.0,
        "t90_s": next((round(t, 1) for t, c in curve if c >= 0.9), None),
        "files": [str(out / "coverage.csv"), str(out / "coverage.png")],
    }
    (out / "report.json").write_text(json.dumps(report, indent=2))
    print(render_report(report))
    print(f"outputs in {out}")
    return 0 if report["merged"] else 1


def _start_view(out: Path, endpoint: str, listen: str) -> subprocess.Popen[bytes] | None:
    """``fleetmap view`` on the demo's fleet; prints its addresses. A view that cannot start
    (port taken, websockets not installed) is reported and the demo goes on without it."""
    token = out / "config" / "view-token"
    token.write_text(secrets.token_urlsafe(18) + "\n")
    token.chmod(0o600)
    log_path = out / "logs" / "view.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "fleetmap.cli",
                "view",
                "--listen",
                listen,
                "--connect",
                endpoint,
                "--token-file",
                str(token),
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and proc.poll() is None:
        lines = log_path.read_text(errors="replace").splitlines()
        urls = [ln.removeprefix("fleetmap view: ") for ln in lines if "http://" in ln]
        if len(urls) >= 2:
            print(f"view: {urls[1]}", flush=True)
            print(f"      {urls[0]}", flush=True)
            return proc
        time.sleep(0.1)
    _stop([proc], timeout=5.0)
    why = log_path.read_text(errors="replace").strip().splitlines()[-1:] or ["no output"]
    print(f"fleetmap demo: the view did not start ({why[0]}); see {log_path}", file=sys.stderr)
    return None


def _usage(
    procs: list[subprocess.Popen[bytes]], start: dict[int, ProcUsage | None], seconds: float
) -> dict[str, Any]:
    """CPU share of one core and memory of the server and the robots while mapping."""
    out: dict[str, Any] = {}
    for i, p in enumerate(procs):
        now, then = proc_usage(p.pid), start.get(p.pid)
        if now is None or then is None:
            continue
        name = "merge-server" if i == 0 else f"r{i}"
        out[name] = {
            "cpu_pct": round(100.0 * (now.cpu_s - then.cpu_s) / seconds, 1),
            "rss_mb": round(now.rss_mb, 1),
            "peak_rss_mb": round(now.peak_rss_mb, 1),
        }
    return out


def _connect(endpoint: str, server: subprocess.Popen[bytes]) -> zenoh.Session:
    settings = ZenohSettings(
        mode="client", connect=(endpoint,), multicast_scouting=False, shared_memory=False
    )
    deadline = time.monotonic() + 30.0
    while True:
        try:
            return open_session(settings)
        except ConnectionError:
            if server.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the merge server did not come up; see logs/") from None
            time.sleep(0.2)


def _watch(obs: Observer, procs: list[subprocess.Popen[bytes]], args: argparse.Namespace) -> None:
    t0 = time.monotonic()
    with Progress(int(args.duration), "demo") as bar:
        while (elapsed := time.monotonic() - t0) < args.duration:
            time.sleep(1.0)
            dead = [p for p in procs if p.poll() is not None]
            if dead:
                raise RuntimeError(
                    f"a fleet process exited early (code {dead[0].returncode});"
                    " see the logs/ folder"
                )
            with obs.lock:
                placed = sum(1 for t in obs.transforms.values() if t.placed)
                g = obs.global_rx.grid
                known = float((g.data >= 0).sum()) * g.resolution**2 if g is not None else 0.0
                done = obs.status is not None and obs.status.counters.get("explore_done", 0) == 1
            bar.n = int(elapsed)
            bar.update(0, f"placed {placed}/{args.robots}, global map {known:.0f} m2")
            if done and placed == args.robots and not args.keep_going:
                break  # the server found no reachable frontier left


def _report(
    args: argparse.Namespace,
    truths: dict[str, RobotTruth],
    transforms: dict[str, Transform],
    status: ServerStatus | None,
    placed_at: dict[str, float],
    first_map_at: dict[str, float],
    bytes_by_robot: dict[str, dict[str, int]],
    mapped_s: float,
    robot_codes: list[int],
    server_code: int,
) -> dict[str, Any]:
    ref = "r1"
    robots = []
    for rid, tr in sorted(truths.items()):
        tf = transforms.get(rid)
        b = bytes_by_robot.get(rid, {})
        map_bytes = b.get("robot.map_delta", 0)
        total = sum(b.values())
        entry: dict[str, Any] = {
            "robot": rid,
            "scans": len(tr.t),
            "ate_rms_m": round(ate_rms(tr), 4),  # in the true start frame: drift counts
            "ate_aligned_m": round(ate_aligned_rms(tr), 4),  # SE(2)-aligned (TUM's ATE)
            "placed": bool(tf and tf.placed),
            "method": tf.method if tf else "",
            "placed_after_s": round(placed_at[rid], 1) if rid in placed_at else None,
            # its first map on the stream in this run: a placement before it is not this run's
            "first_map_after_s": round(first_map_at[rid], 1) if rid in first_map_at else None,
            "map_bytes_per_s": round(map_bytes / mapped_s, 1),
            "total_bytes_per_s": round(total / mapped_s, 1),
        }
        if tf is not None and tf.placed and ref in truths:
            rot, trans = merge_error(tf, truths[ref], tr)
            entry["transform_error_deg"] = round(rot, 3)
            entry["transform_error_m"] = round(trans, 4)
        robots.append(entry)
    timings = status.timings if status is not None else {}
    counters = status.counters if status is not None else {}
    placed = [r["placed_after_s"] for r in robots if r["placed_after_s"] is not None]
    return {
        "robots": robots,
        "n_robots": len(robots),
        "duration_s": round(mapped_s, 1),
        "merged": all(r["placed"] for r in robots) and bool(robots),
        "all_placed_after_s": max(placed) if len(placed) == len(robots) else None,
        "latency_ms_median": round(timings.get("latency_ms_median", math.nan), 1),
        "latency_ms_p95": round(timings.get("latency_ms_p95", math.nan), 1),
        "merge_ms": round(timings.get("merge_ms", math.nan), 1),
        "exit_codes": {"robots": robot_codes, "server": server_code},
        "resumed": bool(args.resume),
        "server_restored": {  # what the merge server restored at its start (its status)
            "robot_maps": counters.get("restored_robot_maps"),
            "placements": counters.get("restored_placements"),
        },
        "world": str(args.world or "bundled small_house"),
        "seed": args.seed,
        "lidar_link": args.lidar_link,
    }


def _fleet_paths(
    truths: dict[str, RobotTruth], transforms: dict[str, Transform]
) -> dict[str, np.ndarray]:
    out = {}
    for rid, tr in truths.items():
        tf = transforms.get(rid)
        if tf is None or not tf.placed or len(tr.t) == 0:
            continue
        x, y = transform_points((tf.x, tf.y, tf.theta), tr.est[:, 0], tr.est[:, 1])
        out[rid] = np.stack([x, y], axis=1)
    return out
