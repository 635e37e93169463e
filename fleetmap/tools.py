"""``fleetmap inspect | watch | get-map | drive``: a person's view of a running fleet.

All four are plain zenoh clients of the fleet's router (the merge server by default) and
speak only the protocol of :mod:`protocol`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from fleetmap.client import add_connection_arguments, connect, decode_sample, dumps, keys_from
from protocol.daemon import Pacer, stop_on_signals
from protocol.errors import ProtocolError
from protocol.gridcodec import decode_snapshot
from protocol.keys import validate_robot_id
from protocol.mapfile import write_map
from protocol.messages import MapSnapshot, RobotStatus, ServerStatus, Transform, VelocityCommand
from protocol.session import SessionError, close_quietly, qos


def _fail(cmd: str, message: str, code: int = 1) -> int:
    print(f"fleetmap {cmd}: {message}", file=sys.stderr)
    return code


# --- inspect ---------------------------------------------------------------------------


class InspectCommand:
    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        add_connection_arguments(p)
        p.add_argument(
            "--wait",
            type=float,
            default=2.5,
            help="seconds to listen for status messages (default 2.5)",
        )
        p.add_argument("--json", action="store_true", help="one JSON object on stdout")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        keys = keys_from(args)
        try:
            session = connect(args)
        except SessionError as e:
            return _fail("inspect", str(e))
        statuses: dict[str, RobotStatus] = {}
        transforms: dict[str, Transform] = {}
        server: list[ServerStatus] = []
        lock = threading.Lock()

        def on_sample(s: zenoh.Sample) -> None:
            try:
                stream, rid = keys.parse(str(s.key_expr))
                raw = s.payload.to_bytes()
                with lock:
                    if stream == "robot.status" and rid:
                        statuses[rid] = RobotStatus.decode(raw)
                    elif stream == "global.transform" and rid:
                        transforms[rid] = Transform.decode(raw)
                    elif stream == "global.status":
                        server[:] = [ServerStatus.decode(raw)]
            except ProtocolError:
                pass  # a bad sample is not this tool's problem; watch shows it

        try:
            alive = sorted(
                keys.parse(str(r.ok.key_expr))[1] or ""
                for r in session.liveliness().get(keys.wildcard("robot.alive"), timeout=2.0)
                if r.ok is not None
            )
            server_alive = any(
                r.ok is not None
                for r in session.liveliness().get(keys.key("global.alive"), timeout=2.0)
            )
            for name in ("robot.status", "global.transform", "global.status"):
                session.declare_subscriber(keys.wildcard(name), on_sample)
            time.sleep(max(args.wait, 0.0))  # collecting periodic streams for a fixed window
        finally:
            close_quietly(session)
        with lock:
            report = _inspect_report(
                alive, server_alive, statuses, transforms, server[0] if server else None
            )
        if args.json:
            print(json.dumps(report))
        else:
            _print_inspect(report)
        return 0


def _inspect_report(
    alive: list[str],
    server_alive: bool,
    statuses: dict[str, RobotStatus],
    transforms: dict[str, Transform],
    server: ServerStatus | None,
) -> dict[str, Any]:
    robots = []
    entries = {e.robot_id: e for e in server.robots} if server else {}
    for rid in sorted(set(alive) | set(statuses) | set(entries)):
        st, tf, entry = statuses.get(rid), transforms.get(rid), entries.get(rid)
        robots.append(
            {
                "robot": rid,
                "alive": rid in alive,
                "mode": st.mode if st else None,
                "reason": st.reason if st else "",
                "motor": st.motor_state if st else None,
                "scan_hz": st.scan_rate_hz if st else None,
                "slam_ms": st.slam_ms if st else None,
                "degenerate": st.degenerate if st else None,
                "map_seq": st.map_seq if st else None,
                "placed": tf.placed if tf else (entry.placed if entry else None),
                "transform": [tf.x, tf.y, tf.theta] if tf and tf.placed else None,
                "score": tf.score if tf else None,
                "method": tf.method if tf else None,
            }
        )
    return {
        "server": {
            "alive": server_alive,
            "reference": server.reference_id if server else None,
            "global_seq": server.global_seq if server else None,
            "timings": server.timings if server else {},
            "counters": server.counters if server else {},
        },
        "robots": robots,
    }


def _print_inspect(report: dict[str, Any]) -> None:
    srv = report["server"]
    print(
        f"merge server: {'up' if srv['alive'] else 'not seen'}"
        f"  reference: {srv['reference'] or '-'}  global map seq: {srv['global_seq'] or '-'}"
    )
    if not report["robots"]:
        print("no robots seen")
        return
    head = (
        f"{'robot':<12} {'alive':<6} {'mode':<9} {'motor':<8} {'scan Hz':>7} "
        f"{'slam ms':>7} {'placed':<7} {'x':>7} {'y':>7} {'theta':>6} {'score':>6}"
    )
    print(head)
    for r in report["robots"]:
        t = r["transform"] or [math.nan] * 3

        def num(v: float | None, fmt: str) -> str:
            return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt % v

        print(
            f"{r['robot']:<12} {'yes' if r['alive'] else 'no':<6} {r['mode'] or '-':<9} "
            f"{r['motor'] or '-':<8} {num(r['scan_hz'], '%.1f'):>7} "
            f"{num(r['slam_ms'], '%.2f'):>7} "
            f"{('yes' if r['placed'] else 'no') if r['placed'] is not None else '-':<7} "
            f"{num(t[0], '%.2f'):>7} {num(t[1], '%.2f'):>7} {num(t[2], '%.2f'):>6} "
            f"{num(r['score'], '%.2f'):>6}"
        )
        if r["reason"]:
            print(f"{'':<12} reason: {r['reason']}")


# --- watch -----------------------------------------------------------------------------


class WatchCommand:
    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("key", help="key expression, e.g. 'fleet/robot/*/pose' or 'fleet/**'")
        add_connection_arguments(p)
        p.add_argument("--count", type=int, default=0, help="stop after N samples")
        p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds")
        p.add_argument("--full", action="store_true", help="decode map snapshots fully")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        keys = keys_from(args)
        try:
            session = connect(args)
        except SessionError as e:
            return _fail("watch", str(e))
        stop = threading.Event()
        seen = 0
        try:
            sub = session.declare_subscriber(args.key, zenoh.handlers.FifoChannel(256))
        except zenoh.ZError as e:
            close_quietly(session)
            return _fail("watch", f"bad key expression {args.key!r}: {e}", 2)
        deadline = time.monotonic() + args.duration if args.duration > 0 else math.inf
        try:
            with stop_on_signals(stop):
                while not stop.is_set() and time.monotonic() < deadline:
                    sample = sub.try_recv()
                    if sample is None:
                        stop.wait(0.02)
                        continue
                    view = decode_sample(
                        keys, str(sample.key_expr), sample.payload.to_bytes(), full=args.full
                    )
                    print(dumps(view), flush=True)
                    seen += 1
                    if args.count and seen >= args.count:
                        break
        finally:
            close_quietly(session)
        return 0


# --- get-map ---------------------------------------------------------------------------


class GetMapCommand:
    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "source",
            nargs="?",
            default="global",
            help="a robot id, or 'global' for the merged map (default)",
        )
        p.add_argument(
            "-o",
            "--output",
            required=True,
            type=Path,
            help="map_server YAML to write (PGM and PNG are written next to it)",
        )
        add_connection_arguments(p)
        p.add_argument("--timeout", type=float, default=10.0)

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        keys = keys_from(args)
        try:
            key = (
                keys.key("global.map")
                if args.source == "global"
                else keys.key("robot.map", validate_robot_id(args.source))
            )
        except ProtocolError as e:
            return _fail("get-map", str(e), 2)
        try:
            session = connect(args)
        except SessionError as e:
            return _fail("get-map", str(e))
        try:
            replies = list(session.get(key, timeout=args.timeout))
        finally:
            close_quietly(session)
        for r in replies:
            if r.ok is None:
                continue
            try:
                snap = MapSnapshot.decode(r.ok.payload.to_bytes())
                grid = decode_snapshot(snap)
            except ProtocolError as e:
                return _fail("get-map", f"bad map from {key}: {e}")
            written = write_map(args.output, grid)
            print(
                json.dumps(
                    {
                        "key": key,
                        "seq": snap.seq,
                        "size": [grid.width, grid.height],
                        "resolution": grid.resolution,
                        "files": [str(p) for p in written],
                    }
                )
            )
            return 0
        errors = [r.err.payload.to_string() for r in replies if r.err is not None]
        why = f" ({'; '.join(errors)})" if errors else ""
        return _fail("get-map", f"no map answered on {key}{why}")


# --- drive -----------------------------------------------------------------------------


class DriveCommand:
    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("robot", help="robot id")
        p.add_argument("--vx", type=float, default=0.0, help="forward m/s")
        p.add_argument("--vy", type=float, default=0.0, help="left m/s")
        p.add_argument("--wz", type=float, default=0.0, help="counter-clockwise rad/s")
        p.add_argument(
            "--duration", type=float, default=0.0, help="seconds to drive (default: until Ctrl-C)"
        )
        p.add_argument(
            "--rate",
            type=float,
            default=10.0,
            help="repeat rate in Hz; the robot stops when commands go stale",
        )
        add_connection_arguments(p)

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        keys = keys_from(args)
        try:
            robot = validate_robot_id(args.robot)
            key = keys.key("robot.cmd_vel", robot)
            VelocityCommand.decode(VelocityCommand(args.vx, args.vy, args.wz).encode())
        except ProtocolError as e:
            return _fail("drive", str(e), 2)
        if not 0.5 <= args.rate <= 100:
            return _fail("drive", "--rate must be between 0.5 and 100 Hz", 2)
        try:
            session = connect(args)
        except SessionError as e:
            return _fail("drive", str(e))
        stop = threading.Event()
        sent = 0
        # the robot's count of received commands, from its status: the router drops a
        # denied command silently, so this is the only proof that one arrived
        counts: deque[int] = deque(maxlen=64)
        status_key = keys.key("robot.status", robot)

        def on_status(sample: zenoh.Sample) -> None:
            try:
                st = RobotStatus.decode(sample.payload.to_bytes())
            except ProtocolError:
                return
            counts.append(int(st.counters.get("cmd_vel_received", 0)))

        try:
            session.declare_subscriber(status_key, on_status)
            _wait_for(lambda: bool(counts), STATUS_WAIT_S, stop)
            before = counts[-1] if counts else None
            pub = session.declare_publisher(key, **qos("robot.cmd_vel"))
            pacer = Pacer(1.0 / args.rate)
            end = time.monotonic() + args.duration if args.duration > 0 else math.inf
            with stop_on_signals(stop):
                while time.monotonic() < end and pacer.wait(stop):
                    pub.put(
                        VelocityCommand(
                            args.vx, args.vy, args.wz, time.time(), "teleop", sent
                        ).encode()
                    )
                    sent += 1
            for i in range(3):  # stop explicitly; the robot's watchdog is the backstop
                pub.put(VelocityCommand(0.0, 0.0, 0.0, time.time(), "teleop", sent + i).encode())
            if before is not None:
                first = before
                _wait_for(lambda: max(counts) > first, STATUS_WAIT_S, threading.Event())
        finally:
            close_quietly(session)
        if before is None:
            return _fail(
                "drive",
                f"no status from {robot} on {status_key} within {STATUS_WAIT_S:.0f} s, so "
                "whether a command reached it is unknown: is it running, and may this "
                "identity read its status?",
            )
        received = max(counts) - before
        if received <= 0:
            return _fail("drive", f"no command reached {robot}: not allowed, or not listening")
        print(json.dumps({"robot": robot, "commands": sent, "received": received, "stopped": True}))
        return 0


STATUS_WAIT_S = 3.0  # robots report their status once a second by default


def _wait_for(predicate: Callable[[], bool], timeout: float, stop: threading.Event) -> bool:
    """Poll ``predicate`` until it holds, ``timeout`` passes or ``stop`` is set."""
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() >= end or stop.wait(0.05):
            return False
    return True
