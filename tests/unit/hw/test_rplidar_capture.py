"""Captures: recorded from the emulator in every mode through the real driver, replayed to
the same revolutions; a malformed file or an unanswerable request names what is wrong."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from fleetmap.devtools.loopback import wait_until
from robot_agent.hw.clock import VirtualClock
from robot_agent.hw.interfaces import Revolution
from robot_agent.hw.rplidar.capture import (
    CaptureError,
    CaptureWriter,
    read_capture,
)
from robot_agent.hw.rplidar.driver import RPLidar
from robot_agent.hw.rplidar.protocol import Command
from robot_agent.sim.devices.rplidar import EmulatedRPLidar
from tests.unit.hw.harness import bogus, finish, start

MODES = [
    ("A1", "standard"),
    ("A1", "express"),
    ("A2", "standard"),
    ("A3", "standard"),
    ("A3", "express"),
    ("C1", "auto"),
    ("S1", "dense"),
    ("S2", "auto"),
]


def record(path: Path, model: str, mode: str, revolutions: int = 6) -> list[Revolution]:
    with CaptureWriter(path, model=model, port="emulator") as cap:
        run = start(model, mode, driver={"capture": cap})
        assert run.wait(revolutions), (run.lidar.state, run.lidar.last_error)
        finish(run)
    return run.after(-math.inf)


def replay(path: Path, model: str, mode: str, n: int) -> tuple[list[Revolution], RPLidar]:
    clock = VirtualClock()
    revs: list[Revolution] = []
    emu = EmulatedRPLidar(clock=clock, replay=str(path))
    lidar = RPLidar(emu.url, model=model, scan_mode=mode, clock=clock, listener=revs.append)
    lidar.start()
    wait_until(lambda: len(revs) >= n or "no answer" in lidar.last_error, 20)
    lidar.close()
    emu.close()
    return revs, lidar


@pytest.mark.parametrize(("model", "mode"), MODES)
def test_a_capture_replays_to_the_same_revolutions(model: str, mode: str, tmp_path: Path) -> None:
    path = tmp_path / f"{model}-{mode}.rplcap"
    live = record(path, model, mode)
    cap = read_capture(path)
    assert cap.header["model"] == model and cap.opened_at is not None
    kinds = {r.kind for r in cap.records}
    assert kinds == {b"H", b"D", b"C"}
    first = next(cap.requests())
    assert first.data == bytes((0xA5, Command.STOP))  # the driver's hello: stop, drain
    assert all(b.t >= a.t for a, b in zip(cap.records, cap.records[1:], strict=False))
    n = len(live) - 1  # the last live one may have been cut by the recording's end
    got, lidar = replay(path, model, mode, n)
    assert len(got) >= n, (len(got), n, lidar.last_error)
    for a, b in zip(live[:n], got[:n], strict=True):
        assert np.array_equal(a.angles, b.angles) and np.array_equal(a.ranges, b.ranges)
    assert bogus(got) == 0
    c = lidar.counters
    assert c["angle_dropped"] == c["suspects_dropped"] == c["checksum_failures"] == 0


def test_a_request_the_capture_cannot_answer_is_named(tmp_path: Path) -> None:
    path = tmp_path / "standard.rplcap"
    record(path, "A1", "standard", revolutions=2)
    got, lidar = replay(path, "A1", "express", 1)
    assert got == []
    assert "no answer to request A5 82" in lidar.last_error, lidar.last_error
    assert "(EXPRESS_SCAN)" in lidar.last_error and str(path) in lidar.last_error


def _valid(tmp_path: Path) -> bytes:
    path = tmp_path / "ok.rplcap"
    with CaptureWriter(path, model="A1") as cap:
        cap.control(1.0, open=115200)
        cap.record(b"H", 1.5, b"\xa5\x25")
        cap.record(b"D", 1.6, b"\x01\x02\x03")
    return path.read_bytes()


def test_writer_and_reader_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "rt.rplcap"
    path.write_bytes(_valid(tmp_path))
    cap = read_capture(path)
    assert [(r.kind, r.t, r.data) for r in cap.records] == [
        (b"C", 0.0, b'{"open": 115200}'),
        (b"H", 0.5, b"\xa5\x25"),
        (b"D", pytest.approx(0.6), b"\x01\x02\x03"),
    ]
    assert cap.opened_at == 115200 and cap.device_bytes == b"\x01\x02\x03"


@pytest.mark.parametrize(
    ("mangle", "says"),
    [
        (lambda b: b"NOTACAP!" + b[8:], "bad magic at offset 0"),
        (lambda b: b[:-1], "needs 3 bytes, 2 left"),
        (lambda b: b[:-5], "is cut short"),
        (lambda b: b[:8] + struct.pack("<I", 3) + b"{x}", "is not JSON"),
        (lambda b: b[:-16] + b"X" + b[-15:], "unknown kind b'X'"),
    ],
)
def test_a_malformed_capture_names_file_and_offset(
    tmp_path: Path, mangle: object, says: str
) -> None:
    path = tmp_path / "bad.rplcap"
    path.write_bytes(mangle(_valid(tmp_path)))  # type: ignore[operator]
    with pytest.raises(CaptureError) as e:
        read_capture(path)
    assert says in str(e.value) and str(path) in str(e.value)
