"""RPLIDAR decode throughput, and the reader thread's CPU share on a pty.

    .venv/bin/python benchmarks/lidar_decode.py [--samples 320000] [--repeat 7] [--seconds 10]
        [--against GIT_REF] [--skip-pty] [--json out.json]

1. Decode throughput on one core, in samples/s, for standard nodes (0x81), express (0x82)
   and dense capsules (0x85): the driver's vectorised decoders fed 4 KiB chunks, against a
   per-packet decoder with struct.unpack / byte indexing (what the common Python drivers
   do), measured in the same run. Target: >= 20x the fastest device, an S2 at 32 000 S/s.
   ``--against REF``: the decoders of git revision REF too, timed alternately with today's
   on the same bytes (plus a standard stream with a real unit's habits: no-return nodes
   reported ahead, early start flags); the ratio is REF's time over today's (> 1: faster).
2. CPU share of the driver's reader thread while an emulated A1 streams 8 000 samples/s
   through a pty in real time (CPU time of that thread from its pthread clock / wall time).
   A real A1 sends its 8k "Boost" mode as ultra capsules (0x84, not decoded here), so the
   emulator streams the same sample rate as express capsules (2.6 B/sample, more bytes than
   ultra's 1.4) and as dense capsules, at 256000 baud. The baseline is a reader thread that
   reads packet by packet (``read(84)``) and decodes with struct, as the common drivers do.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import struct
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import median_time
from fleetmap.devtools.progress import Progress
from robot_agent.hw.rplidar.decode import CapsuleDecoder, StandardNodeDecoder
from robot_agent.hw.rplidar.driver import RPLidar
from robot_agent.hw.rplidar.protocol import AnswerType, express_scan_request
from robot_agent.sim.devices.rplidar import EmulatedRPLidar, ModeSpec, SmoothScene
from robot_agent.sim.devices.rplidar.encoders import encode_dense, encode_express, encode_nodes

S2_RATE = 32_000
CHUNK = 4096


def streams(samples: int, rng: np.random.Generator) -> dict[str, tuple[bytes, int]]:
    """Encoded byte streams of about ``samples`` samples per format (10 Hz rotation)."""
    step = 360.0 * 10 / S2_RATE
    n = samples
    angle = np.round(np.mod(np.arange(n) * step * 10, 360.0) * 64).astype(np.int64) % 23040
    start = np.concatenate([[True], np.diff(angle) < 0])
    dist = rng.integers(600, 40000, n).astype(np.int64)
    out = {"standard": (encode_nodes(angle, dist, np.full(n, 30), start), n)}
    for name, per in (("express", 32), ("dense", 40)):
        k = n // per
        start_q6 = np.round(np.mod(np.arange(k) * step * per, 360.0) * 64).astype(np.int64)
        s_bit = np.zeros(k, dtype=bool)
        mm = rng.integers(150, 12000, (k, per)).astype(np.int64)
        if name == "express":
            data = encode_express(start_q6, s_bit, mm, rng.integers(0, 64, (k, per)))
        else:
            data = encode_dense(start_q6, s_bit, mm)
        out[name] = (data, k * per)
    return out


def vectorised(kind: str, decoders: Any = None) -> Callable[[bytes], int]:
    """Today's decoders, or those of another revision (``decoders``: a module namespace with
    StandardNodeDecoder and CapsuleDecoder)."""
    std = decoders.StandardNodeDecoder if decoders is not None else StandardNodeDecoder
    caps = decoders.CapsuleDecoder if decoders is not None else CapsuleDecoder

    def run(data: bytes) -> int:
        if kind.startswith("standard"):
            dec = std(max_step_deg=20.0)
        else:
            answer = AnswerType.CAPSULED if kind == "express" else AnswerType.DENSE_CAPSULED
            dec = caps(answer_type=answer, max_diff_deg=120.0)
        return sum(len(dec.feed(data[i : i + CHUNK])) for i in range(0, len(data), CHUNK))

    return run


def decoders_at(ref: str) -> Any:
    """The stream decoders as they were at git revision ``ref``, loaded under a private
    package name (their own samples/protocol modules too), so both can run in one process."""
    import subprocess
    import types

    root = Path(__file__).resolve().parents[1]
    pkg = types.ModuleType("_rplidar_ref")
    pkg.__path__ = []
    sys.modules[pkg.__name__] = pkg
    for name in ("errors", "protocol", "samples", "nodes", "capsules"):
        for where in ("robot_agent/hw/rplidar", "robot_agent/hw"):  # before/after the moves
            path = (
                f"{where}/{name}.py" if where.endswith("rplidar") else f"{where}/rplidar_{name}.py"
            )
            got = subprocess.run(
                ["git", "-C", str(root), "show", f"{ref}:{path}"], capture_output=True, text=True
            )
            if got.returncode == 0:
                break
        else:
            if name == "errors":
                continue
            raise SystemExit(f"lidar_decode: {ref} has no {name} decoder module")
        src = got.stdout.replace("robot_agent.hw.rplidar.", "_rplidar_ref.").replace(
            "robot_agent.hw.rplidar_", "_rplidar_ref."
        )
        mod = types.ModuleType(f"_rplidar_ref.{name}")
        sys.modules[mod.__name__] = mod
        exec(compile(src, f"{ref}:{path}", "exec"), mod.__dict__)
        setattr(pkg, name, mod)
    return types.SimpleNamespace(
        StandardNodeDecoder=pkg.nodes.StandardNodeDecoder,
        CapsuleDecoder=pkg.capsules.CapsuleDecoder,
    )


def habits_stream(samples: int) -> tuple[bytes, int]:
    """Standard nodes as an A3 sends them (its emulated habits), with no-return stretches."""
    from fleetmap.devtools.synthetic.lidar_streams import device_stream
    from robot_agent.sim.devices.rplidar import Faults, RoomScene

    seconds = samples / 2000.0
    s = device_stream("A3", 0, seconds=seconds, faults=Faults(seed=5), scene=RoomScene())
    return s.data, len(s.data) // 5


def ratio_rows(samples: int, repeat: int, ref: str) -> list[dict[str, Any]]:
    """Today's decoders against REF's, timed alternately on the same streams."""
    old = decoders_at(ref)
    data = streams(samples, np.random.default_rng(7))
    data["standard+habits"] = habits_stream(min(samples, 60_000))
    rows = []
    with Progress(len(data) * repeat, f"vs {ref}") as bar:
        for kind, (stream, n) in data.items():
            new_f, old_f = vectorised(kind), vectorised(kind, old)
            new_f(stream), old_f(stream)  # warm-up
            t_new, t_old = [], []
            for _ in range(repeat):
                for f, acc in ((new_f, t_new), (old_f, t_old)):
                    t0 = time.perf_counter()
                    f(stream)
                    acc.append(time.perf_counter() - t0)
                bar.update(1, kind)
            tn, to = statistics.median(t_new), statistics.median(t_old)
            rows.append(
                {
                    "format": kind,
                    "samples": n,
                    "samples_per_s": round(n / tn),
                    "ref_samples_per_s": round(n / to),
                    "ref_time_over_new": round(to / tn, 3),
                    "new_decoded": new_f(stream),
                    "ref_decoded": old_f(stream),
                }
            )
    return rows


def naive_standard(data: bytes) -> int:
    """Per node, with the checks the common drivers make (S/S̄, C bit)."""
    out = []
    for i in range(0, len(data) - 4, 5):
        b0, b1, b2, d0, d1 = data[i : i + 5]
        s, s_inv = b0 & 1, (b0 >> 1) & 1
        if s == s_inv or not b1 & 1:
            continue
        out.append((s, b0 >> 2, ((b1 >> 1) + (b2 << 7)) / 64.0, (d0 + (d1 << 8)) / 4.0))
    return len(out)


def naive_capsules(per: int) -> Callable[[bytes], int]:
    """Per capsule with struct.unpack, XOR checked, angles from the next start angle."""
    cabin = struct.Struct("<HHB")

    def run(data: bytes) -> int:
        out = []
        prev: tuple[float, list[tuple[float, float]]] | None = None
        for i in range(0, len(data) - 83, 84):
            cap = data[i : i + 84]
            check = 0
            for b in cap[2:]:
                check ^= b
            if (
                cap[0] >> 4 != 0xA
                or cap[1] >> 4 != 0x5
                or check != ((cap[0] & 0xF) | ((cap[1] & 0xF) << 4))
            ):
                prev = None
                continue
            (word,) = struct.unpack_from("<H", cap, 2)
            start = (word & 0x7FFF) / 64.0
            if per == 40:
                dists = [(float(d), 0.0) for d in struct.unpack_from("<40H", cap, 4)]
            else:
                dists = []
                for c in range(16):
                    d1, d2, off = cabin.unpack_from(cap, 4 + 5 * c)
                    dists.append((float(d1 >> 2), ((off & 0xF) | ((d1 & 3) << 4)) / 8.0))
                    dists.append((float(d2 >> 2), ((off >> 4) | ((d2 & 3) << 4)) / 8.0))
            if prev is not None:
                p_start, p_d = prev
                diff = start - p_start if p_start <= start else 360.0 + start - p_start
                for k, (d, o) in enumerate(p_d):
                    out.append(((p_start + diff * k / per - o) % 360.0, d))
            prev = (start, dists)
        return len(out)

    return run


def decode_rows(samples: int, repeat: int) -> list[dict[str, Any]]:
    rows = []
    data = streams(samples, np.random.default_rng(7))
    base = {"standard": naive_standard, "express": naive_capsules(32), "dense": naive_capsules(40)}
    with Progress(len(data) * 2, "decode") as bar:
        for kind, (stream, n) in data.items():
            fast = vectorised(kind)
            t_fast = median_time(lambda s=stream, f=fast: f(s), repeat)
            bar.update(1, kind)
            t_base = median_time(lambda s=stream, b=base[kind]: b(s), max(3, repeat // 2))
            bar.update(1, f"{kind} baseline")
            rows.append(
                {
                    "format": kind,
                    "samples": n,
                    "samples_per_s": round(n / t_fast),
                    "baseline_samples_per_s": round(n / t_base),
                    "speedup_vs_baseline": round(t_base / t_fast, 1),
                    "x_s2_rate": round(n / t_fast / S2_RATE, 1),
                }
            )
    return rows


def _cpu(thread: threading.Thread) -> float:
    assert thread.ident is not None
    return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))


def _a1_8k(answer_type: int) -> EmulatedRPLidar:
    modes = (
        ModeSpec(0, "Standard", AnswerType.MEASUREMENT, 500.0, 12.0),
        ModeSpec(1, "Boost8k", answer_type, 125.0, 12.0),
    )
    return EmulatedRPLidar("A1", SmoothScene(), baud=256000, modes=modes, typical_mode=1)


def reader_cpu(answer_type: int, seconds: float) -> dict[str, Any]:
    """CPU share of the driver's reader thread streaming 8 kS/s from an emulated A1."""
    emu = _a1_8k(answer_type)
    link = emu.pty()
    lidar = RPLidar(link.path, model="A1", baud=256000, scan_mode="Boost8k")
    try:
        lidar.start()
        end = time.monotonic() + 15
        while lidar.counters["revolutions"] < 3 and time.monotonic() < end:
            time.sleep(0.05)
        thread = lidar._thread
        assert thread is not None and link._thread is not None
        revs0, c0, e0, w0 = (
            lidar.counters["revolutions"],
            _cpu(thread),
            _cpu(link._thread),
            (time.monotonic()),
        )
        time.sleep(seconds)
        revs1, c1, e1, w1 = (
            lidar.counters["revolutions"],
            _cpu(thread),
            _cpu(link._thread),
            (time.monotonic()),
        )
        samples = (revs1 - revs0) * 8000 / 5.5
        return {
            "format": "express" if answer_type == AnswerType.CAPSULED else "dense",
            "reader_cpu_pct": round(100 * (c1 - c0) / (w1 - w0), 2),
            "emulator_cpu_pct": round(100 * (e1 - e0) / (w1 - w0), 2),
            "revolutions_per_s": round((revs1 - revs0) / (w1 - w0), 2),
            "samples_per_s": round(samples / (w1 - w0)),
            "errors": lidar.counters["checksum_failures"] + lidar.counters["resyncs"],
        }
    finally:
        lidar.close()
        link.close()


def baseline_reader_cpu(answer_type: int, seconds: float) -> float:
    """CPU share of a packet-at-a-time reader (read(84) + struct decode) on the same pty."""
    import serial

    emu = _a1_8k(answer_type)
    link = emu.pty()
    ser = serial.Serial(link.path, 256000, timeout=1.0)
    time.sleep(0.2)  # past the emulated boot; a pty has no DTR, the motor runs
    ser.write(express_scan_request(1))
    decode = naive_capsules(32 if answer_type == AnswerType.CAPSULED else 40)
    stop = threading.Event()
    got = [0]

    def loop() -> None:
        ser.read(7)
        while not stop.is_set():
            got[0] += decode(ser.read(84))

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    time.sleep(1.0)
    c0, w0 = _cpu(th), time.monotonic()
    time.sleep(seconds)
    c1, w1 = _cpu(th), time.monotonic()
    stop.set()
    th.join(2)
    ser.close()
    link.close()
    return 100 * (c1 - c0) / (w1 - w0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=320_000)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=10.0, help="pty streaming time per format")
    ap.add_argument("--json", type=Path, help="also write the results as JSON here")
    ap.add_argument("--against", metavar="REF", help="also time the decoders of git REF")
    ap.add_argument("--skip-pty", action="store_true", help="only the decode throughput")
    args = ap.parse_args(argv)
    if args.against:
        ratios = ratio_rows(args.samples, args.repeat, args.against)
        print(
            f"format | samples/s | {args.against} samples/s | {args.against} time / new | "
            f"decoded new / {args.against}"
        )
        for r in ratios:
            print(
                f"{r['format']} | {r['samples_per_s']} | {r['ref_samples_per_s']} | "
                f"{r['ref_time_over_new']} | {r['new_decoded']} / {r['ref_decoded']}"
            )
        if args.skip_pty:
            if args.json:
                args.json.write_text(json.dumps({"against": ratios}, indent=1))
            return 0
    rows = decode_rows(args.samples, args.repeat)
    print("format | samples/s | baseline samples/s | speedup | x S2 rate (32 kS/s)")
    for r in rows:
        print(
            f"{r['format']} | {r['samples_per_s']} | {r['baseline_samples_per_s']} | "
            f"{r['speedup_vs_baseline']}x | {r['x_s2_rate']}x"
        )
    cpu = []
    with Progress(4, "pty") as bar:
        for answer in (AnswerType.CAPSULED, AnswerType.DENSE_CAPSULED):
            row = reader_cpu(answer, args.seconds)
            bar.update(1, row["format"])
            row["baseline_reader_cpu_pct"] = round(baseline_reader_cpu(answer, args.seconds), 2)
            bar.update(1, f"{row['format']} baseline")
            row["cpu_ratio_vs_baseline"] = round(
                row["reader_cpu_pct"] / max(row["baseline_reader_cpu_pct"], 1e-9), 2
            )
            cpu.append(row)
    print("A1 at 8000 S/s over a pty, 256000 baud, real time:")
    for r in cpu:
        print(
            f"  {r['format']}: reader thread {r['reader_cpu_pct']}% of one core "
            f"(baseline packet reader {r['baseline_reader_cpu_pct']}%, ratio "
            f"{r['cpu_ratio_vs_baseline']}), {r['revolutions_per_s']} rev/s, "
            f"{r['samples_per_s']} S/s, stream errors {r['errors']}, emulator thread "
            f"{r['emulator_cpu_pct']}%"
        )
    worst = min(r["x_s2_rate"] for r in rows if r["format"] in ("standard", "dense"))
    print(
        f"decode: slowest of standard/dense is {worst}x the S2's 32 kS/s (target >= 20x); "
        f"median speedup over per-packet decoding "
        f"{statistics.median(r['speedup_vs_baseline'] for r in rows)}x"
    )
    if args.json:
        args.json.write_text(json.dumps({"decode": rows, "reader_cpu": cpu}, indent=1))
    return 0 if math.isfinite(worst) else 1


if __name__ == "__main__":
    raise SystemExit(main())
