"""Requests and answers on an open RPLIDAR serial port, with timeouts everywhere.

``RPLidarLink.open(port, baud)`` opens a device path or pyserial URL (``exclusive``; DTR
asserted, i.e. an A1 motor off, until ``motor()`` clears it); then ``stop_scan()``,
``info()``, ``health()``, ``sample_rate()``, ``scan_modes()``, ``reset()``, ``motor(...)``
and ``start_scan(mode)``.
Answers are found by hunting ``A5 5A`` (stale scan bytes and garbage before a descriptor
are skipped and counted); descriptors are checked against what was asked. Every wait is
bounded and aborts when the driver's stop event is set.
"""

from __future__ import annotations

import contextlib
import logging
import struct
import termios
import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import serial

from robot_agent.hw.clock import Clock
from robot_agent.hw.rplidar.capture import CaptureWriter
from robot_agent.hw.rplidar.errors import (
    LidarDisconnected,
    LidarError,
    LidarNoAnswer,
    LidarStopping,
    ProtocolViolation,
)
from robot_agent.hw.rplidar.models import MotorControl
from robot_agent.hw.rplidar.protocol import (
    DESCRIPTOR_SIZE,
    EXPECTED_ANSWER,
    STREAM_PACKET_SIZE,
    UNSUPPORTED_STREAM_SIZE,
    AnswerType,
    Command,
    Descriptor,
    DeviceHealth,
    DeviceInfo,
    SampleRate,
    SendMode,
    conf_request,
    express_scan_request,
    parse_conf_answer,
    parse_descriptor,
    request,
)

__all__ = [
    "DISCONNECT_ERRORS",
    "RPLidarLink",
]

if TYPE_CHECKING:
    from robot_agent.hw.rplidar.modes import ScanMode

log = logging.getLogger(__name__)
DISCONNECT_ERRORS = (serial.SerialException, OSError, termios.error)


@dataclass
class LinkStats:
    bytes: int = 0
    garbage_bytes: int = 0
    timeouts: int = 0
    descriptor_errors: int = 0


@dataclass
class RPLidarLink:
    ser: serial.Serial
    port: str
    clock: Clock
    stop: threading.Event
    stats: LinkStats = field(default_factory=LinkStats)
    tap: CaptureWriter | None = None  # records every byte both ways (``lidar ... record``)
    _pending: bytearray = field(default_factory=bytearray)

    @classmethod
    def open(
        cls,
        port: str,
        baud: int,
        clock: Clock,
        stop: threading.Event,
        read_timeout: float = 0.05,
        exclusive: bool = True,
        stats: LinkStats | None = None,
        tap: CaptureWriter | None = None,
    ) -> RPLidarLink:
        try:
            ser = serial.serial_for_url(
                port,
                do_not_open=True,
                baudrate=baud,
                timeout=read_timeout,
                write_timeout=0.2,
                exclusive=exclusive,
            )
            # asserted DTR = motor off on the Slamtec adapter: the motor spins only once
            # motor() clears it, and a failed connection leaves it off
            ser.dtr = True
            ser.open()
        except (ValueError, *DISCONNECT_ERRORS) as e:
            raise LidarDisconnected(f"could not open {port} at {baud} baud: {e}") from e
        _keep_modem_lines_on_close(ser)
        if tap is not None:
            tap.control(clock.now(), open=baud, dtr=True)
        return cls(ser, port, clock, stop, stats or LinkStats(), tap)

    def _tapped(self, kind: bytes, data: bytes) -> bytes:
        if self.tap is not None and data:
            self.tap.record(kind, self.clock.now(), data)
        return data

    def close(self) -> None:
        with contextlib.suppress(*DISCONNECT_ERRORS):
            self.ser.close()

    # ---- bytes --------------------------------------------------------------------------
    def _check_stop(self) -> None:
        if self.stop.is_set():
            raise LidarStopping

    def write(self, data: bytes) -> None:
        self._check_stop()
        try:
            self.ser.write(data)
            self._tapped(b"H", data)
        except DISCONNECT_ERRORS as e:
            raise LidarDisconnected(f"{self.port}: write failed: {e}") from e

    def read_chunk(self, at_least: int = 1) -> bytes:
        """Whatever arrived, waiting up to the port timeout for ``at_least`` bytes."""
        if self._pending:
            out = bytes(self._pending)
            self._pending.clear()
            return out
        try:
            data = self._tapped(b"D", bytes(self.ser.read(max(self.ser.in_waiting, at_least))))
        except DISCONNECT_ERRORS as e:
            raise LidarDisconnected(f"{self.port}: read failed: {e}") from e
        self.stats.bytes += len(data)
        return data

    def read_batch(self, target: int, max_wait: float) -> bytes:
        """Sleep until about ``target`` bytes should be waiting (at most ``max_wait`` s),
        then take what is there (waiting up to the port timeout for one byte). One wake-up
        per batch instead of one per USB frame: the reader thread costs little CPU."""
        if self._pending:
            return self.read_chunk()
        try:
            n = self.ser.in_waiting
            if n < target:
                byte_time = 10.0 / max(int(self.ser.baudrate), 1)
                self.clock.wait(self.stop, min(max_wait, (target - n) * byte_time))
            data = self._tapped(b"D", bytes(self.ser.read(max(self.ser.in_waiting, 1))))
        except DISCONNECT_ERRORS as e:
            raise LidarDisconnected(f"{self.port}: read failed: {e}") from e
        self.stats.bytes += len(data)
        return data

    def drain(self, quiet: float = 0.03, limit: float = 0.5) -> int:
        """Read and discard until the line is quiet for ``quiet`` s (at most ``limit`` s):
        bytes still in flight after STOP, a reset banner, a stale stream."""
        self._pending.clear()
        t0 = last = self.clock.now()
        dropped = 0
        try:
            while True:
                self._check_stop()
                n = self.ser.in_waiting
                now = self.clock.now()
                if n:
                    dropped += len(self._tapped(b"D", bytes(self.ser.read(n))))
                    last = now
                elif now - last >= quiet or now - t0 >= limit:
                    break
                else:
                    self.clock.wait(self.stop, 0.005)
            self.ser.reset_input_buffer()
        except DISCONNECT_ERRORS as e:
            raise LidarDisconnected(f"{self.port}: {e}") from e
        self.stats.bytes += dropped
        return dropped

    def _read_exact(self, n: int, deadline: float) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            self._check_stop()
            if self.clock.now() > deadline:
                raise LidarNoAnswer(f"{self.port}: answer cut short ({len(buf)} of {n} bytes)")
            chunk = self.read_chunk(n - len(buf))
            buf += chunk
        self._pending[:0] = buf[n:]
        return bytes(buf[:n])

    def read_descriptor(self, timeout: float) -> Descriptor:
        """Hunt for ``A5 5A`` and parse the 7-byte descriptor; skipped bytes are counted."""
        deadline = self.clock.now() + timeout
        buf = bytearray()
        while True:
            self._check_stop()
            i = buf.find(b"\xa5\x5a")
            if i >= 0 and len(buf) - i >= DESCRIPTOR_SIZE:
                self.stats.garbage_bytes += i
                desc = parse_descriptor(bytes(buf[i : i + DESCRIPTOR_SIZE]))
                self._pending[:0] = buf[i + DESCRIPTOR_SIZE :]
                return desc
            if self.clock.now() > deadline:
                self.stats.timeouts += 1
                what = "no answer" if not buf else f"no valid descriptor in {len(buf)} bytes"
                raise LidarNoAnswer(f"{self.port}: {what} within {timeout:g} s")
            buf += self.read_chunk(DESCRIPTOR_SIZE)
            if i < 0 and len(buf) > 4096:
                self.stats.garbage_bytes += len(buf) - 1
                del buf[:-1]

    # ---- requests -----------------------------------------------------------------------
    def query(
        self, cmd: int, payload: bytes = b"", timeout: float = 0.5, retries: int = 2
    ) -> bytes:
        """Send a request with a single answer; retry (after a drain) when none comes."""
        answer_type, length, _ = EXPECTED_ANSWER[cmd]
        packet = request(cmd, payload)
        last: LidarError | None = None
        for attempt in range(retries + 1):
            if attempt:
                self.drain(quiet=0.02, limit=0.2)
            self.write(packet)
            try:
                desc = self.read_descriptor(timeout)
                if desc.answer_type != answer_type or desc.send_mode != SendMode.SINGLE:
                    raise LidarError(
                        f"{self.port}: answer to 0x{cmd:02X} has {desc.describe()}, expected "
                        f"type 0x{answer_type:02X} single"
                    )
                if length is not None and desc.length != length:
                    raise LidarError(
                        f"{self.port}: answer to 0x{cmd:02X} is {desc.length} bytes, expected "
                        f"{length}"
                    )
                return self._read_exact(desc.length, self.clock.now() + timeout)
            except (LidarNoAnswer, ProtocolViolation) as e:
                last = e if isinstance(e, LidarError) else LidarError(str(e))
            except LidarError as e:
                self.stats.descriptor_errors += 1
                last = e
        assert last is not None
        raise last

    def stop_scan(self, settle: float = 0.0) -> None:
        """STOP, then drain until quiet (and at least ``settle`` s: a device may ignore
        requests sent too soon after STOP)."""
        self.write(request(Command.STOP))
        if settle > 0:
            self.clock.wait(self.stop, settle)
        self.drain()

    def info(self) -> DeviceInfo:
        return DeviceInfo.parse(self.query(Command.GET_INFO))

    def health(self) -> DeviceHealth:
        return DeviceHealth.parse(self.query(Command.GET_HEALTH))

    def sample_rate(self) -> SampleRate:
        return SampleRate.parse(self.query(Command.GET_SAMPLERATE, retries=0))

    def conf(self, key: int, mode_id: int | None = None) -> bytes:
        raw = self.query(
            Command.GET_LIDAR_CONF, conf_request(key, mode_id)[3:-1], timeout=0.3, retries=1
        )
        return parse_conf_answer(key, raw)

    def acc_board_flag(self) -> int:
        return int(
            struct.unpack(
                "<I", self.query(Command.GET_ACC_BOARD_FLAG, b"\0" * 4, timeout=0.3, retries=0)
            )[0]
        )

    def reset(self, wait: float = 2.0) -> None:
        """RESET, then wait for the banner and for the device to answer GET_INFO again."""
        self.write(request(Command.RESET))
        self.clock.wait(self.stop, 0.02)
        deadline = self.clock.now() + wait
        while True:
            self.drain(quiet=0.05, limit=0.5)
            try:
                self.query(Command.GET_INFO, timeout=0.2, retries=0)
                self.drain(quiet=0.02, limit=0.2)
                return
            except LidarNoAnswer as e:
                if self.clock.now() > deadline:
                    raise LidarNoAnswer(f"{self.port}: no answer within {wait:g} s of RESET") from e

    def motor(self, method: MotorControl, on: bool, pwm: int = 600, rpm: int = 600) -> None:
        if method is MotorControl.DTR:
            try:
                self.ser.dtr = not on  # asserted DTR = motor off on the Slamtec adapter
                if self.tap is not None:
                    self.tap.control(self.clock.now(), dtr=not on)
            except (OSError, termios.error, serial.SerialException) as e:
                log.debug("%s: DTR not available (%s); motor line left as is", self.port, e)
        elif method is MotorControl.PWM:
            self.write(request(Command.SET_MOTOR_PWM, struct.pack("<H", pwm if on else 0)))
        else:
            self.write(request(Command.MOTOR_SPEED_CTRL, struct.pack("<H", rpm if on else 0)))

    def start_scan(self, mode: ScanMode, force: bool = False, timeout: float = 1.0) -> Descriptor:
        """Start streaming ``mode``; returns the checked descriptor (dispatch on its type)."""
        if mode.answer_type == AnswerType.MEASUREMENT:
            self.write(request(Command.FORCE_SCAN if force else Command.SCAN))
        else:
            self.write(express_scan_request(mode.id))
        try:
            desc = self.read_descriptor(timeout)
        except ProtocolViolation as e:
            self.stats.descriptor_errors += 1
            raise LidarError(f"{self.port}: {e}") from e
        size = STREAM_PACKET_SIZE.get(desc.answer_type)
        problem = ""
        if desc.send_mode != SendMode.MULTIPLE:
            problem = "is not a stream (send mode single)"
        elif desc.answer_type in UNSUPPORTED_STREAM_SIZE:
            problem = "is a format this driver does not decode (ultra/HQ capsules)"
        elif size is None:
            problem = "is an unknown scan format"
        elif desc.length != size:
            problem = f"announces {desc.length}-byte packets, the format has {size}"
        if problem:
            self.stats.descriptor_errors += 1
            raise LidarError(f"{self.port}: scan answer ({desc.describe()}) {problem}")
        if desc.answer_type != mode.answer_type:
            log.info(
                "%s: mode %s answered with type 0x%02X; decoding that",
                self.port,
                mode.name,
                desc.answer_type,
            )
        return desc


def _keep_modem_lines_on_close(ser: serial.Serial) -> None:
    """Clear HUPCL on a real tty: the kernel would otherwise drop DTR when the port closes,
    which on the Slamtec adapter starts an A1's motor again after the driver said stop."""
    fileno = getattr(ser, "fileno", None)
    if fileno is None:
        return
    try:
        fd = fileno()
        attrs = termios.tcgetattr(fd)
        attrs[2] &= ~termios.HUPCL
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except (OSError, termios.error, serial.SerialException, AttributeError) as e:
        log.debug("%s: HUPCL left as is (%s)", ser.port, e)
