"""``fleetmap lidar PORT {info,health,modes,scan,record}``: ask an RPLIDAR what it is and what
it sees, or record what it says.

PORT is a device path (``/dev/rplidar``), a pyserial URL, ``rplidaremu://?model=A1`` for
the built-in emulator, or ``rplidaremu://?replay=FILE`` to replay a capture. ``scan
--revolutions N --json`` prints one JSON line per revolution, ``{"t": s, "angle": [rad...],
"range": [m...], "quality": [...], "stats": {...}}`` in the REP-103 frame (``stats``: the
driver's counters so far: samples decoded, nodes dropped by each check, resyncs ...).
``record OUT --seconds S`` streams for S seconds and writes every byte both ways to OUT
(the capture format of :mod:`robot_agent.hw.rplidar.capture`).
Exit codes: 0 ok, 1 the device did not answer or failed, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Mapping
from typing import Any

from robot_agent.hw.rplidar.capture import CaptureError, CaptureWriter
from robot_agent.hw.rplidar.driver import RPLidar
from robot_agent.hw.rplidar.errors import LidarError
from robot_agent.hw.rplidar.models import MODELS
from robot_agent.hw.rplidar.protocol import HEALTH_NAMES
from robot_agent.sim.devices.rplidar.emulated import SCHEME, register_url_handler


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("port", help="serial device, pyserial URL or rplidaremu://?model=A1")
    p.add_argument("--model", default="A1", choices=sorted(MODELS), help="default: A1")
    p.add_argument("--baud", type=int, help="default: the model's (A1 115200, S2 1000000...)")
    p.add_argument("--autobaud", action="store_true", help="try 115200/256000/460800/1000000")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    # --json also after the action (``fleetmap lidar PORT scan --json``)
    late = argparse.ArgumentParser(add_help=False)
    late.add_argument(
        "--json", action="store_true", default=argparse.SUPPRESS, help="machine-readable output"
    )
    sub = p.add_subparsers(dest="action", required=True)
    sub.add_parser("info", parents=[late], help="model, firmware, hardware, serial number")
    sub.add_parser("health", parents=[late], help="Good / Warning / Error and the error code")
    sub.add_parser("modes", parents=[late], help="scan modes: format, rate, range, typical")
    scan = sub.add_parser("scan", parents=[late], help="stream revolutions")
    scan.add_argument("--revolutions", type=int, default=10, help="default: 10")
    scan.add_argument("--mode", default="auto", help="auto, standard, express, dense or a name")
    scan.add_argument("--timeout", type=float, default=10.0, help="give up after (s)")
    rec = sub.add_parser("record", parents=[late], help="capture the raw bytes both ways")
    rec.add_argument("out", help="capture file to write (.rplcap)")
    rec.add_argument("--seconds", type=float, default=10.0, help="default: 10")
    rec.add_argument("--mode", default="auto", help="auto, standard, express, dense or a name")


def _out(line: str) -> None:
    """The command's results on stdout (this module is a CLI: its output is the product)."""
    sys.stdout.write(line + "\n")


def _err(line: str) -> None:
    sys.stderr.write(line + "\n")


def _emit(args: argparse.Namespace, obj: dict[str, Any], text: str) -> None:
    _out(json.dumps(obj) if args.json else text)


def run(args: argparse.Namespace) -> int:
    if args.action == "scan" and args.revolutions < 1:
        _err("fleetmap lidar: --revolutions must be >= 1")
        return 2
    if args.action == "record" and not 0 < args.seconds <= 3600:
        _err("fleetmap lidar: --seconds must be in (0, 3600]")
        return 2
    capture = None
    if args.action == "record":
        try:
            capture = CaptureWriter(args.out, port=args.port, model=args.model, baud=args.baud)
        except CaptureError as e:
            _err(f"fleetmap lidar: {e}")
            return 2
    if args.port.startswith(f"{SCHEME}://"):
        register_url_handler()
    try:
        lidar = RPLidar(
            args.port,
            model=args.model,
            baud=args.baud,
            autobaud=args.autobaud,
            scan_mode=getattr(args, "mode", "auto"),
            capture=capture,
        )
    except ValueError as e:
        _err(f"fleetmap lidar: {e}")
        if capture is not None:
            capture.close()
        return 2
    if capture is not None:
        try:
            return _record(args, lidar, capture)
        finally:
            capture.close()
    try:
        if args.action == "info":
            i = lidar.query_info()
            fw = f"{i.firmware[0]}.{i.firmware[1]:02d}"
            _emit(
                args,
                {
                    "model": i.model,
                    "major": i.major,
                    "minor": i.model & 0xF,
                    "firmware": fw,
                    "hardware": i.hardware,
                    "serial": i.serial,
                },
                f"model 0x{i.model:02X} (major {i.major}), firmware {fw}, hardware "
                f"{i.hardware}, serial {i.serial}",
            )
        elif args.action == "health":
            h = lidar.query_health()
            _emit(
                args,
                {
                    "status": h.status,
                    "name": HEALTH_NAMES.get(h.status, "Unknown"),
                    "error_code": h.error_code,
                },
                f"health {h.name}, error code 0x{h.error_code:04X}",
            )
            return 0 if h.status != 2 else 1
        elif args.action == "modes":
            modes, typical = lidar.query_modes()
            for m in modes:
                _emit(
                    args,
                    {
                        "id": m.id,
                        "name": m.name,
                        "answer_type": m.answer_type,
                        "us_per_sample": m.us_per_sample,
                        "samples_per_second": round(m.samples_per_second, 1),
                        "max_distance_m": m.max_distance_m,
                        "typical": m.id == typical,
                        "decodable": m.decodable,
                    },
                    f"{m.id:>2} {m.name:<12} 0x{m.answer_type:02X} "
                    f"{m.samples_per_second / 1000:5.1f} kS/s {m.max_distance_m:5.1f} m"
                    f"{'  typical' if m.id == typical else ''}"
                    f"{'' if m.decodable else '  (format not decoded)'}",
                )
        else:
            return _scan(args, lidar)
    except LidarError as e:
        _err(f"fleetmap lidar: {e}")
        return 1
    except BrokenPipeError:  # `fleetmap lidar ... | head`: the reader left, that is fine
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return 0


def _scan(args: argparse.Namespace, lidar: RPLidar) -> int:
    lidar.start()
    got = 0
    end = time.monotonic() + args.timeout
    try:
        while got < args.revolutions and time.monotonic() < end:
            rev = lidar.read(timeout=min(0.5, max(0.0, end - time.monotonic())))
            if rev is None:
                continue
            got += 1
            _emit(
                args,
                {
                    "t": rev.t_first,
                    "angle": [round(a, 6) for a in rev.angles.tolist()],
                    "range": [round(r, 4) for r in rev.ranges.tolist()],
                    "quality": rev.quality.tolist(),
                    "stats": dict(lidar.counters),
                },
                f"t={rev.t_first:.3f} s  {len(rev)} points  range "
                f"{rev.ranges.min():.2f}..{rev.ranges.max():.2f} m",
            )
            sys.stdout.flush()
    finally:
        error, state = lidar.last_error, lidar.state
        lidar.close()
    if not args.json:
        _out(_stats_line(lidar.counters))
    if got < args.revolutions:
        why = error or f"state {state}"
        _err(
            f"fleetmap lidar: {args.port}: {got} of {args.revolutions} revolutions in "
            f"{args.timeout:g} s: {why}"
        )
        return 1
    return 0


def _stats_line(c: Mapping[str, int]) -> str:
    return (
        f"decoded {c['samples']} samples; dropped {c['check_bit_failures']} by check bits, "
        f"{c['suspects_dropped']} before a misalignment, {c['angle_dropped']} off the angle "
        f"sequence; {c['checksum_failures']} bad capsules, {c['capsule_anomalies']} capsule "
        f"anomalies; {c['resyncs']} resyncs, {c['skipped_bytes']} bytes skipped"
    )


def _record(args: argparse.Namespace, lidar: RPLidar, capture: CaptureWriter) -> int:
    """Stream for ``--seconds`` with every byte going to the capture; then stop the device
    (its goodbye is recorded too) and say what was captured."""
    lidar.start()
    revs = 0
    end = time.monotonic() + args.seconds
    try:
        while time.monotonic() < end:
            if lidar.read(timeout=min(0.5, max(0.0, end - time.monotonic()))) is not None:
                revs += 1
    finally:
        error = lidar.last_error
        lidar.close()
    summary = {
        "out": args.out,
        "seconds": args.seconds,
        "revolutions": revs,
        "records": capture.records,
        "host_bytes": capture.bytes[b"H"],
        "device_bytes": capture.bytes[b"D"],
        "stats": dict(lidar.counters),
    }
    _emit(
        args,
        summary,
        f"{args.out}: {capture.records} records, {capture.bytes[b'H']} bytes to the device, "
        f"{capture.bytes[b'D']} from it, {revs} revolutions in {args.seconds:g} s",
    )
    if revs == 0:
        _err(f"fleetmap lidar: {args.port}: no revolution while recording: {error or 'silent'}")
        return 1
    return 0
