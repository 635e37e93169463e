"""Raw RPLIDAR scan streams straight from the emulated device model, with its ground truth:
a decoder must turn back into exactly the samples the device measured."""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robot_agent.hw.rplidar.models import MotorControl
from robot_agent.hw.rplidar.protocol import DESCRIPTOR_SIZE, Command, express_scan_request, request
from robot_agent.sim.devices.rplidar import DeviceModel, Faults, RoomScene, profile
from robot_agent.sim.devices.rplidar.profiles import Habits

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Stream:
    data: bytes  # the scan's packets, descriptor removed
    answer_type: int
    t: F64  # truth, one entry per measured sample: time, raw angle (deg), distance (m)
    angle: F64
    dist: F64
    starts: int  # revolution starts (angle wraps) the device measured


def device_stream(
    model: str,
    mode_id: int,
    seconds: float = 2.0,
    faults: Faults | None = None,
    scene: object = None,
    habits: Habits | None = None,
) -> Stream:
    """Scan in mode ``mode_id`` of ``model`` for ``seconds`` (motor on, spun up), with the
    model's habits or ``habits``."""
    prof = profile(model) if habits is None else profile(model, habits=habits)
    mode = prof.mode(mode_id)
    assert mode is not None, (model, mode_id)
    dev = DeviceModel(prof, scene or RoomScene(gap=(1.0, 2.5)), faults, 0.0)  # type: ignore[arg-type]
    t = prof.reset_s + 0.05
    dev.pump(t)
    dev.set_dtr(t, False)
    if prof.motor is MotorControl.PWM:
        dev.receive(t, request(Command.SET_MOTOR_PWM, struct.pack("<H", 600)))
    if mode.answer_type == 0x81:
        dev.receive(t, request(Command.SCAN))
    else:
        dev.receive(t, express_scan_request(mode_id))
    out = bytearray()
    end = t + prof.spin_up_s + seconds
    while t < end:
        t += 0.01
        out += dev.pump(t)
    assert dev.scanner is not None
    truth = dev.scanner.truth
    angle = np.concatenate([c[1] for c in truth])
    wraps = int(np.count_nonzero(np.diff(angle) < -180.0))
    return Stream(
        bytes(out[DESCRIPTOR_SIZE:]),
        mode.answer_type,
        np.concatenate([c[0] for c in truth]),
        angle,
        np.concatenate([c[2] for c in truth]),
        wraps,
    )
