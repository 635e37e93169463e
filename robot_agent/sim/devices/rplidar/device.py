"""The RPLIDAR as a pure protocol model: requests in, bytes out, on a clock you drive.

``receive(t, data)`` takes the host's bytes at time t; ``advance(t)`` runs the device up to
t and ``pump(t)`` returns the bytes that have crossed the serial line by then. States:
idle, booting (after RESET / power-on: a text banner, requests ignored), scanning (data only
once the motor has spun up, except FORCE_SCAN) and protection stop (health Error). No I/O.

The scene: ``scene(angles, t) -> distances``. ``angles`` is a float64 array of REP-103 angles
(rad, counter-clockwise, lidar frame: x = the device's 0° direction); ``t`` is a float, the
time of the middle sample of a span of at most 10 ms of samples; distances in metres, where
0, inf or nan mean no return.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from robot_agent.hw.rplidar.models import MotorControl
from robot_agent.hw.rplidar.protocol import (
    AnswerType,
    Command,
    DeviceHealth,
    SendMode,
    encode_descriptor,
)
from robot_agent.sim.devices.rplidar import answers
from robot_agent.sim.devices.rplidar.faults import Faults
from robot_agent.sim.devices.rplidar.line import Line
from robot_agent.sim.devices.rplidar.profiles import DeviceProfile, ModeSpec
from robot_agent.sim.devices.rplidar.scanner import Scanner

__all__ = ["DeviceModel", "DeviceState", "RequestRecord", "Scene"]

Scene = Callable[[NDArray[np.float64], float], NDArray[np.float64]]


class DeviceState(Enum):
    IDLE = "idle"
    BOOTING = "booting"
    SCANNING = "scanning"
    PROTECTION_STOP = "protection_stop"


@dataclass(frozen=True)
class RequestRecord:
    t: float
    command: int
    payload: bytes
    accepted: bool
    note: str = ""


class DeviceModel:
    def __init__(
        self, profile: DeviceProfile, scene: Scene, faults: Faults | None = None, t0: float = 0.0
    ) -> None:
        self.profile = profile
        self.scene = scene
        # > 0: samples are produced in spans of this many seconds (one scene call each), at
        # most this much after their time, like a USB adapter's latency; 0: as soon as due
        self.scene_span = 0.0
        self.faults = faults or Faults()
        self.rng = np.random.default_rng(self.faults.seed)
        self.line = Line(profile.baud)
        self.host_baud = profile.baud
        self.requests: deque[RequestRecord] = deque(maxlen=2000)
        self.dtr = True  # pyserial asserts DTR when it opens a port
        self.pwm = 0
        self.rpm = 0
        self.motor_stalled = False
        self._rpm_enabled = True
        self.injected: dict[str, int] = {}
        self.scanner: Scanner | None = None
        self._rx = bytearray()
        self._deaf_until = -math.inf
        self._events: list[tuple[float, Callable[[float], None]]] = []
        self._descriptor_faults = self.faults.descriptor_faults
        self._truncations = self.faults.truncate_descriptors
        self.health = DeviceHealth(self.faults.health_status, self.faults.health_code)
        self.state = DeviceState.IDLE
        self._motor_since: float | None = None
        self.now = t0
        self.power_on(t0)

    # ---- life ---------------------------------------------------------------------------
    def power_on(self, t: float) -> None:
        self.line.clear()
        self._rx.clear()
        self.pwm = 0
        self.rpm = 0
        self.motor_stalled = False
        self.scanner = None
        self._boot(t)
        if self.faults.stale_stream:
            self._events.append((self._deaf_until, self._start_stale))

    def _boot(self, t: float) -> None:
        self.state = DeviceState.BOOTING
        reset_s = self.faults.reset_s if self.faults.reset_s is not None else self.profile.reset_s
        self._deaf_until = t + reset_s
        self.line.send(t + 0.002, self.profile.banner)
        self._events.append((self._deaf_until, self._booted))
        self._update_motor(t)

    def _booted(self, t: float) -> None:
        if self.state is DeviceState.BOOTING:
            self.state = (
                DeviceState.PROTECTION_STOP if self.health.status == 2 else DeviceState.IDLE
            )

    def _start_stale(self, t: float) -> None:
        self.dtr = False
        self._update_motor(t)
        mode = answers.express_mode(self.profile, self.profile.typical_mode)
        if mode is not None:
            self._start_scan(t, mode, force=False)

    def at(self, t: float, action: Callable[[float], None]) -> None:
        """Run ``action(t)`` when the device's time reaches t (fault injection)."""
        self._events.append((t, action))

    # ---- motor --------------------------------------------------------------------------
    @property
    def motor_on(self) -> bool:
        if self.motor_stalled:
            return False
        kind = self.profile.motor
        if kind is MotorControl.DTR:
            return not self.dtr
        if kind is MotorControl.PWM:
            return self.pwm > 0
        # S/C: the head spins while scanning, at the default speed unless told otherwise
        return self.state is DeviceState.SCANNING and self._rpm_enabled

    @property
    def rotation_hz(self) -> float:
        if not self.motor_on:
            return 0.0
        if self.profile.motor is MotorControl.PWM:
            return self.profile.rotation_hz * min(self.pwm, 1023) / 600.0
        if self.profile.motor is MotorControl.RPM and self.rpm > 0:
            return self.rpm / 60.0
        return self.profile.rotation_hz

    def set_dtr(self, t: float, value: bool) -> None:
        self.advance(t)
        self.dtr = bool(value)
        if not value and self.profile.motor is MotorControl.DTR:
            self.motor_stalled = False  # clearing DTR again restarts a stopped motor
        self._update_motor(t)

    def stall_motor(self, t: float) -> None:
        """The motor stops (a glitch on the control line) until the host commands it again."""
        self.motor_stalled = True
        self._update_motor(t)

    def _update_motor(self, t: float) -> None:
        on = self.motor_on
        if on and self._motor_since is None:
            self._motor_since = t
        elif not on:
            self._motor_since = None
        if self.scanner is not None:
            spin = (
                self.faults.spin_up_s
                if self.faults.spin_up_s is not None
                else (self.profile.spin_up_s)
            )
            ready = None if self._motor_since is None else self._motor_since + spin
            self.scanner.set_motion(t, self.rotation_hz, ready)

    # ---- host -> device -----------------------------------------------------------------
    def receive(self, t: float, data: bytes) -> None:
        self.advance(t)
        if self.host_baud != self.profile.baud:
            return  # framing errors: the device sees noise
        self._rx += data
        while self._rx:
            if self._rx[0] != 0xA5:
                del self._rx[0]  # e.g. the 0x41 auto-baud byte or line noise
                continue
            if len(self._rx) < 2:
                return
            cmd = self._rx[1]
            if cmd & 0x80:
                if len(self._rx) < 3 or len(self._rx) < 4 + self._rx[2]:
                    return
                size = self._rx[2]
                packet = bytes(self._rx[: 4 + size])
                del self._rx[: 4 + size]
                check = 0
                for b in packet[:-1]:
                    check ^= b
                if check != packet[-1]:
                    self._log(t, cmd, packet[3:-1], False, "bad checksum")
                    continue
                self._handle(t, cmd, packet[3:-1])
            else:
                del self._rx[:2]
                self._handle(t, cmd, b"")

    def _log(self, t: float, cmd: int, payload: bytes, ok: bool, note: str = "") -> None:
        self.requests.append(RequestRecord(t, cmd, payload, ok, note))

    def _handle(self, t: float, cmd: int, payload: bytes) -> None:
        if t < self._deaf_until:
            self._log(t, cmd, payload, False, "too soon (booting or just stopped)")
            return
        if cmd in self.faults.ignore_commands:
            self._log(t, cmd, payload, False, "not supported by this firmware")
            return
        handler = _HANDLERS.get(cmd)
        if handler is None:
            self._log(t, cmd, payload, False, "unknown command")
            return
        if self.state is DeviceState.SCANNING and cmd not in (
            Command.SET_MOTOR_PWM,
            Command.MOTOR_SPEED_CTRL,
        ):
            self._stop_scan(t)  # any request ends the stream; queued bytes still arrive
        ok = handler(self, t, payload)
        self._log(t, cmd, payload, ok, "" if ok else "ignored")

    def _answer(self, t: float, answer_type: int, payload: bytes) -> None:
        if self.faults.garbage_before_descriptor:
            self.line.send(t, self._garbage(self.faults.garbage_before_descriptor))
        self.line.send(t + 0.0005, encode_descriptor(len(payload), SendMode.SINGLE, answer_type))
        self.line.send(t + 0.0005, payload)

    def _garbage(self, n: int) -> bytes:
        g = bytearray(self.rng.integers(0, 256, n, dtype=np.uint8).tobytes())
        g[n // 2] = 0xA5  # a false start: A5 not followed by 5A
        if n // 2 + 1 < n:
            g[n // 2 + 1] = 0x11
        return bytes(g)

    # ---- commands -----------------------------------------------------------------------
    def _cmd_stop(self, t: float, payload: bytes) -> bool:
        self._deaf_until = t + self.faults.deaf_after_stop_s
        if self.profile.motor is MotorControl.RPM:
            self._update_motor(t)
        return True

    def _cmd_reset(self, t: float, payload: bytes) -> bool:
        if self.faults.health_clears_on_reset:
            self.health = DeviceHealth(0, 0)
        self.scanner = None
        if self.profile.motor is MotorControl.PWM:
            self.pwm = 0
        self._boot(t)
        return True

    def _cmd_info(self, t: float, payload: bytes) -> bool:
        self._answer(t, AnswerType.DEVINFO, answers.device_info(self.profile))
        return True

    def _cmd_health(self, t: float, payload: bytes) -> bool:
        self._answer(t, AnswerType.DEVHEALTH, self.health.encode())
        return True

    def _cmd_samplerate(self, t: float, payload: bytes) -> bool:
        if not self.profile.has_samplerate:
            return False
        self._answer(t, AnswerType.SAMPLERATE, answers.sample_rate(self.profile))
        return True

    def _cmd_conf(self, t: float, payload: bytes) -> bool:
        data = answers.lidar_conf(self.profile, payload)
        if data is None:
            return False
        self._answer(t, AnswerType.LIDAR_CONF, data)
        return True

    def _cmd_acc_flag(self, t: float, payload: bytes) -> bool:
        if self.profile.acc_board_flag is None:
            return False
        self._answer(t, AnswerType.ACC_BOARD_FLAG, struct.pack("<I", self.profile.acc_board_flag))
        return True

    def _cmd_pwm(self, t: float, payload: bytes) -> bool:
        if self.profile.motor is not MotorControl.PWM or len(payload) != 2:
            return False
        self.pwm = struct.unpack("<H", payload)[0]
        if self.pwm:
            self.motor_stalled = False
        self._update_motor(t)
        return True

    def _cmd_rpm(self, t: float, payload: bytes) -> bool:
        if self.profile.motor is not MotorControl.RPM or len(payload) != 2:
            return False
        self.rpm = struct.unpack("<H", payload)[0]
        self._rpm_enabled = self.rpm != 0
        if self.rpm:
            self.motor_stalled = False
        self._update_motor(t)
        return True

    def _cmd_scan(self, t: float, payload: bytes) -> bool:
        return self._start_scan(t, answers.standard_mode(self.profile), force=False)

    def _cmd_force_scan(self, t: float, payload: bytes) -> bool:
        if not self.profile.force_scan:
            return False
        return self._start_scan(t, answers.standard_mode(self.profile), force=True)

    def _cmd_express(self, t: float, payload: bytes) -> bool:
        if not self.profile.has_samplerate or len(payload) != 5:
            return False
        mode = answers.express_mode(self.profile, payload[0])
        return mode is not None and self._start_scan(t, mode, force=False)

    # ---- scanning -----------------------------------------------------------------------
    def _start_scan(self, t: float, mode: ModeSpec, force: bool) -> bool:
        if self.state is DeviceState.PROTECTION_STOP or self.state is DeviceState.BOOTING:
            return False
        answer_type, size = mode.answer_type, _PACKET.get(mode.answer_type, 84)
        send_mode: int = SendMode.MULTIPLE
        if self._descriptor_faults > 0 and (
            self.faults.descriptor_type is not None
            or self.faults.descriptor_length is not None
            or self.faults.descriptor_send_mode is not None
        ):
            self._descriptor_faults -= 1
            if self.faults.descriptor_type is not None:
                answer_type = self.faults.descriptor_type
                mode = ModeSpec(
                    mode.id, mode.name, answer_type, mode.us_per_sample, mode.max_distance_m
                )
            size = self.faults.descriptor_length or _PACKET.get(answer_type, size)
            send_mode = (
                self.faults.descriptor_send_mode
                if (self.faults.descriptor_send_mode is not None)
                else send_mode
            )
        if self.faults.garbage_before_descriptor:
            self.line.send(t, self._garbage(self.faults.garbage_before_descriptor))
        descriptor = encode_descriptor(size, send_mode, answer_type)
        if self._truncations > 0:
            self._truncations -= 1
            self.line.send(t + 0.0005, descriptor[:4])
            return True
        self.line.send(t + 0.0005, descriptor)
        self.state = DeviceState.SCANNING
        if self.profile.motor is MotorControl.RPM:
            self.motor_stalled = False  # a new scan spins the head up again
        self.scanner = Scanner(self, mode, force, t + 0.001)
        self._update_motor(t)
        return True

    def _stop_scan(self, t: float) -> None:
        self.scanner = None
        self.state = DeviceState.IDLE
        self._update_motor(t)

    # ---- time ---------------------------------------------------------------------------
    def advance(self, t: float) -> None:
        """Run the device up to time ``t`` (scheduled faults fire on the way)."""
        while True:
            due = [e for e in self._events if e[0] <= t]
            if not due:
                break
            first = min(due, key=lambda e: e[0])
            self._events.remove(first)
            self._run_to(first[0])
            first[1](max(first[0], self.now))
        self._run_to(t)

    def _run_to(self, t: float) -> None:
        if t < self.now:
            return
        if self.scanner is not None:
            self.scanner.run_to(t)
        self.now = t

    def pump(self, t: float) -> bytes:
        """Advance to ``t``; the bytes that reached the host by then."""
        self.advance(t)
        data = self.line.pump(t)
        if data and self.host_baud != self.profile.baud:
            return self.rng.integers(0, 256, len(data), dtype=np.uint8).tobytes()
        return data

    def next_event(self) -> float | None:
        """The next time anything can reach the host (for a virtual clock to jump to)."""
        times = [e[0] for e in self._events]
        nxt = self.line.next_arrival()
        if nxt is not None:
            times.append(nxt)
        if self.scanner is not None:
            s = self.scanner.next_packet_time()
            if s is not None:
                times.append(s)
        return min(times) if times else None


_PACKET: dict[int, int] = {
    AnswerType.MEASUREMENT: 5,
    AnswerType.CAPSULED: 84,
    AnswerType.DENSE_CAPSULED: 84,
    AnswerType.ULTRA_CAPSULED: 132,
    AnswerType.ULTRA_DENSE_CAPSULED: 170,
}

_HANDLERS: dict[int, Callable[[DeviceModel, float, bytes], bool]] = {
    Command.STOP: DeviceModel._cmd_stop,
    Command.RESET: DeviceModel._cmd_reset,
    Command.SCAN: DeviceModel._cmd_scan,
    Command.FORCE_SCAN: DeviceModel._cmd_force_scan,
    Command.EXPRESS_SCAN: DeviceModel._cmd_express,
    Command.GET_INFO: DeviceModel._cmd_info,
    Command.GET_HEALTH: DeviceModel._cmd_health,
    Command.GET_SAMPLERATE: DeviceModel._cmd_samplerate,
    Command.GET_LIDAR_CONF: DeviceModel._cmd_conf,
    Command.GET_ACC_BOARD_FLAG: DeviceModel._cmd_acc_flag,
    Command.SET_MOTOR_PWM: DeviceModel._cmd_pwm,
    Command.MOTOR_SPEED_CTRL: DeviceModel._cmd_rpm,
}
