"""The emulated device byte for byte: answers, state machine, motor, line timing."""

from __future__ import annotations

import numpy as np
import pytest
import serial

from robot_agent.hw.clock import VirtualClock
from robot_agent.hw.rplidar.protocol import Command, express_scan_request, request
from robot_agent.sim.devices.rplidar import (
    DeviceModel,
    DeviceState,
    EmulatedRPLidar,
    Faults,
    profile,
)
from robot_agent.sim.devices.rplidar.scene import RoomScene, SmoothScene


def booted(model: str = "A1", faults: Faults | None = None, **overrides: object) -> DeviceModel:
    dev = DeviceModel(profile(model, **overrides), SmoothScene(), faults)
    dev.advance(1.0)
    dev.pump(1.0)  # the boot banner
    return dev


def test_answers_byte_for_byte() -> None:
    dev = booted("A1")
    dev.receive(1.0, request(Command.GET_INFO) + request(Command.GET_HEALTH))
    out = dev.pump(1.1)
    assert out[:7] == bytes.fromhex("A5 5A 14 00 00 00 04")
    assert out[7:11] == bytes([0x18, 29, 1, 7])
    assert out[27:] == bytes.fromhex("A5 5A 03 00 00 00 06 00 00 00")
    dev.receive(1.2, bytes.fromhex("A5 84 04 70 00 00 00 55"))  # scan-mode count
    assert dev.pump(1.3) == bytes.fromhex("A5 5A 06 00 00 00 20 70 00 00 00 03 00")
    dev.receive(1.4, bytes.fromhex("A5 84 06 71 00 00 00 01 00 57"))  # us/sample of mode 1
    assert dev.pump(1.5)[7:] == bytes.fromhex("71 00 00 00") + (250 * 256).to_bytes(4, "little")


def test_bad_checksum_and_unknown_commands_are_ignored_and_logged() -> None:
    dev = booted("A1")
    dev.receive(1.0, bytes.fromhex("A5 82 05 00 00 00 00 00 23") + bytes.fromhex("A5 33"))
    assert dev.pump(1.2) == b""
    notes = [(r.command, r.note) for r in dev.requests]
    assert notes[-2:] == [(0x82, "bad checksum"), (0x33, "unknown command")]


def test_reset_banner_and_deafness() -> None:
    dev = booted("A1", Faults(reset_s=0.3))
    dev.receive(1.0, request(Command.RESET))
    assert dev.state is DeviceState.BOOTING
    dev.receive(1.1, request(Command.GET_INFO))
    banner = dev.pump(1.2)
    assert banner.startswith(b"RP LIDAR System.") and b"Firmware Ver 1.29" in banner
    assert dev.requests[-1].note.startswith("too soon")
    dev.receive(1.4, request(Command.GET_INFO))
    assert dev.pump(1.5)[:2] == b"\xa5\x5a"


def test_scan_waits_for_the_motor_but_force_scan_does_not() -> None:
    dev = booted("A1")
    dev.receive(1.0, request(Command.SCAN))  # DTR asserted: motor off
    assert dev.pump(2.0) == bytes.fromhex("A5 5A 05 00 00 40 81")
    dev.set_dtr(2.0, False)  # motor on; spin-up 0.3 s
    assert dev.pump(2.25) == b""
    assert len(dev.pump(2.6)) > 100
    dev.receive(3.0, request(Command.STOP))
    dev.set_dtr(3.0, True)
    dev.pump(3.1)
    dev.receive(3.2, request(Command.FORCE_SCAN))
    assert len(dev.pump(3.5)) > 100


def test_protection_stop_refuses_to_scan_until_reset() -> None:
    dev = booted("A2", Faults(health_status=2, health_code=7))
    assert dev.state is DeviceState.PROTECTION_STOP
    dev.receive(1.0, express_scan_request(1))
    assert dev.pump(1.2) == b""
    dev.receive(1.3, request(Command.RESET))
    dev.advance(2.0)
    assert dev.state is DeviceState.IDLE and dev.health.status == 0


def test_line_carries_baud_over_ten_bytes_per_second() -> None:
    dev = booted("A1")
    dev.set_dtr(1.0, False)
    dev.receive(1.0, request(Command.SCAN))
    dev.pump(2.0)
    got = len(dev.pump(3.0))
    assert got == pytest.approx(2000 * 5, rel=0.01)  # 2 kS/s standard: 10 kB/s of 11.5
    s2 = booted("S2")
    s2.receive(1.0, express_scan_request(1))
    s2.pump(2.0)
    assert len(s2.pump(3.0)) == pytest.approx(32000 / 40 * 84, rel=0.01)


def test_scene_receives_rep103_angles() -> None:
    seen: list[np.ndarray] = []

    def scene(angles: np.ndarray, t: float) -> np.ndarray:
        seen.append(angles)
        return np.full(angles.shape, 2.0)

    dev = DeviceModel(profile("S2"), scene)
    dev.advance(1.5)
    dev.receive(1.5, express_scan_request(1))
    dev.pump(2.1)
    a = np.concatenate(seen)
    # the head turns clockwise, so REP-103 angles decrease sample after sample
    assert np.median(np.diff(np.unwrap(a))) == pytest.approx(-2 * np.pi * 10 / 32000, rel=0.01)


def test_room_scene_geometry() -> None:
    room = RoomScene(width=4, height=3, pose=(1.0, 1.0, 0.0), box=(9, 9, 9.5, 9.5))
    d = room(np.array([0.0, np.pi / 2, np.pi, -np.pi / 2]), 0.0)
    np.testing.assert_allclose(d, [3.0, 2.0, 1.0, 1.0])


def test_wrong_baud_garbles_the_line() -> None:
    with EmulatedRPLidar("A1", clock=VirtualClock()) as emu:
        port = serial.serial_for_url(emu.url, baudrate=9600, timeout=0.1)
        banner = port.read(16)
        assert len(banner) == 16 and not banner.startswith(b"RP LIDAR")


def test_fake_serial_url_errors_like_an_unplugged_adapter() -> None:
    clock = VirtualClock()
    with EmulatedRPLidar("A1", clock=clock) as emu:
        port = serial.serial_for_url(emu.url, baudrate=115200, timeout=0.1)
        assert port.read(10).startswith(b"RP LIDAR")
        emu.unplug()
        with pytest.raises(serial.SerialException, match="disconnected"):
            port.read(1)
        with pytest.raises(serial.SerialException, match="write failed"):
            port.write(b"\xa5\x25")
        with pytest.raises(OSError):
            _ = port.in_waiting
        with pytest.raises(serial.SerialException, match="could not open"):
            serial.serial_for_url(emu.url)
        emu.replug()
        clock.advance(0.1)
        again = serial.serial_for_url(emu.url, baudrate=115200, timeout=0.1)
        assert again.read(8) == b"RP LIDAR"
    with pytest.raises(serial.SerialException, match="no emulated lidar"):
        serial.serial_for_url(emu.url)
    with pytest.raises(serial.SerialException, match="unknown option"):
        serial.serial_for_url("rplidaremu://?model=A1&colour=red")
