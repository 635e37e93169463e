"""``RPLidar``: a :class:`~robot_agent.hw.interfaces.LidarDriver` for Slamtec RPLIDARs.

A reader thread owns the serial port. It connects (stop, drain, GET_INFO, GET_HEALTH with
one RESET on a protection stop, scan modes, motor on, scan start, spin-up up to 3 s), then
decodes the stream into whole revolutions, resynchronising on corrupt bytes. A data watchdog
restarts a stalled scan and reconnects when that does not help; an unplugged device is
reopened by the same path (a udev symlink may point somewhere new) with backoff. The newest
revolution wins: ``read()`` returns it, older unread ones are dropped and counted.
``close()`` returns within 200 ms and leaves the motor off.

    lidar = RPLidar("/dev/rplidar", model="A1")
    lidar.start()
    rev = lidar.read(timeout=1.0)   # Revolution in REP-103, or None
    lidar.close()
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from collections.abc import Callable, Mapping
from typing import TypeVar

import numpy as np

from protocol.daemon import RateLimitedLog
from robot_agent.hw.clock import Clock, SystemClock
from robot_agent.hw.interfaces import Revolution
from robot_agent.hw.rplidar_decode import (
    CapsuleDecoder,
    DecodeStats,
    StandardNodeDecoder,
    make_decoder,
)
from robot_agent.hw.rplidar_link import (
    LidarDisconnected,
    LidarError,
    LidarNoAnswer,
    LidarStopping,
    LinkStats,
    RPLidarLink,
    ScanMode,
)
from robot_agent.hw.rplidar_models import AUTO_BAUDS, MotorControl, model_spec
from robot_agent.hw.rplidar_protocol import (
    AnswerType,
    Command,
    DeviceHealth,
    DeviceInfo,
    SampleRate,
    request,
)
from robot_agent.hw.rplidar_revolutions import Mounting, RevolutionAssembler
from robot_agent.hw.rplidar_session import Session, choose_mode

__all__ = ["LidarError", "RPLidar", "ScanMode"]

log = logging.getLogger(__name__)
T = TypeVar("T")
SPIN_UP_S = 3.0
BATCH_S = 0.02  # the reader takes the port's bytes in batches of about this much time
BACKOFF = (0.1, 0.2, 0.5)  # s between reconnect attempts; opening a missing path is cheap


class RPLidar:
    def __init__(
        self,
        port: str,
        model: str = "A1",
        baud: int | None = None,
        autobaud: bool = False,
        scan_mode: str = "auto",
        mounting_yaw: float = 0.0,
        inverted: bool = False,
        min_range: float = 0.15,
        max_range: float | None = None,
        clock: Clock | None = None,
        motor: str = "auto",
        motor_pwm: int | None = None,
        motor_rpm: int | None = None,
        force_scan: bool = False,
        watchdog_s: float = 0.8,
        exclusive: bool = True,
        listener: Callable[[Revolution], None] | None = None,
    ) -> None:
        self.listener = listener  # sees every revolution, in the reader thread: never block
        self.spec = model_spec(model)
        self.port = port
        self.bauds = [baud or self.spec.baud]
        if autobaud:
            self.bauds += [b for b in AUTO_BAUDS if b not in self.bauds]
        self.scan_mode = scan_mode
        if motor not in ("auto", "dtr", "pwm", "rpm", "none"):
            raise ValueError(f"motor must be auto, dtr, pwm, rpm or none, not {motor!r}")
        self.motor_choice = motor
        self.pwm = motor_pwm if motor_pwm is not None else self.spec.default_pwm
        self.rpm = motor_rpm if motor_rpm is not None else self.spec.default_rpm
        self.force_scan = force_scan
        self.watchdog_s = watchdog_s
        self.exclusive = exclusive
        self.mounting = Mounting(
            mounting_yaw, inverted, min_range, max_range if max_range is not None else math.inf
        )
        self.clock: Clock = clock if clock is not None else SystemClock()
        self._log = RateLimitedLog(log, interval=10.0, clock=self.clock.now)
        self.info: DeviceInfo | None = None
        self.health: DeviceHealth | None = None
        self.mode: ScanMode | None = None
        self.modes: list[ScanMode] = []
        self.last_error = ""
        self._state = "idle"
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._latest: Revolution | None = None
        self._thread: threading.Thread | None = None
        self._link: RPLidarLink | None = None
        self._motor_method: MotorControl | None = None
        self._link_stats = LinkStats()
        self._decode_totals = DecodeStats()
        self._decoder: StandardNodeDecoder | CapsuleDecoder | None = None
        self._assembler = RevolutionAssembler(self.mounting)
        self._n: dict[str, int] = dict.fromkeys(
            (
                "revolutions",
                "dropped_revolutions",
                "reconnects",
                "restarts",
                "stalls",
                "health_resets",
                "health_warnings",
                "connect_failures",
            ),
            0,
        )

    # ---- LidarDriver --------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"rplidar {self.port}", daemon=True)
        self._thread.start()

    def read(self, timeout: float) -> Revolution | None:
        with self._cond:
            if self._latest is None:
                self._cond.wait_for(
                    lambda: self._latest is not None or self._stop.is_set(), timeout
                )
            rev, self._latest = self._latest, None
            return rev

    def close(self) -> None:
        """Stop the reader (it sends STOP and turns the motor off) within 200 ms."""
        self._stop.set()
        link = self._link
        if link is not None:
            with contextlib.suppress(Exception):
                link.ser.cancel_read()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(0.18)
            if self._thread.is_alive():
                log.warning("%s: reader did not stop in time; it exits on its own", self.port)
        self._thread = None
        self._state = "closed"

    def __enter__(self) -> RPLidar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def state(self) -> str:
        return self._state

    @property
    def counters(self) -> Mapping[str, int]:
        d = self._decode_totals
        cur = self._decoder.stats if self._decoder is not None else DecodeStats()
        s = self._link_stats
        return {
            "bytes": s.bytes,
            **self._n,
            "checksum_failures": d.checksum_failures + cur.checksum_failures,
            "resyncs": d.resyncs + cur.resyncs,
            "skipped_bytes": d.skipped_bytes + cur.skipped_bytes + s.garbage_bytes,
            "invalid_nodes": d.invalid_nodes + cur.invalid_nodes,
            "capsule_anomalies": d.capsule_anomalies + cur.capsule_anomalies,
            "degenerate_revolutions": self._assembler.degenerate,
            "partial_revolutions": self._assembler.discarded_partial,
            "timeouts": s.timeouts,
            "descriptor_errors": s.descriptor_errors,
        }

    # ---- one-shot commands (the port must not be streaming) -----------------------------
    def query_info(self) -> DeviceInfo:
        return self._oneshot(lambda s: s.link.info())

    def query_health(self) -> DeviceHealth:
        return self._oneshot(lambda s: s.link.health())

    def query_sample_rate(self) -> SampleRate:
        return self._oneshot(lambda s: s.link.sample_rate())

    def query_modes(self) -> tuple[list[ScanMode], int]:
        return self._oneshot(lambda s: s.link.scan_modes(s.link.info(), self.spec.max_range_m))

    def _oneshot(self, fn: Callable[[Session], T]) -> T:
        if self._thread is not None:
            raise LidarError(f"{self.port}: streaming; one-shot commands need an idle driver")
        stop = threading.Event()
        session = self._open_session(stop)
        try:
            return fn(session)
        finally:
            session.link.close()

    # ---- the reader thread --------------------------------------------------------------
    def _open_session(self, stop: threading.Event) -> Session:
        errors = []
        for baud in self.bauds:
            link = RPLidarLink.open(
                self.port, baud, self.clock, stop, stats=self._link_stats, exclusive=self.exclusive
            )
            try:
                link.stop_scan()
                if len(self.bauds) > 1:
                    link.query(
                        Command.GET_INFO, timeout=0.3, retries=1
                    )  # GET_INFO answers at this baud?
                return Session(link, baud)
            except LidarNoAnswer as e:
                errors.append(f"{baud}: {e}")
                link.close()
            except BaseException:
                link.close()
                raise
        raise LidarNoAnswer(f"{self.port}: no answer at " + "; ".join(errors))

    def _run(self) -> None:
        attempt = 0
        try:
            while not self._stop.is_set():
                try:
                    if self._state not in ("disconnected", "error"):
                        self._state = "connecting"  # retries keep showing why they retry
                    self._connect_and_stream()
                    attempt = 0
                except LidarStopping:
                    break
                except (LidarError, *_IO_ERRORS) as e:
                    self._n["connect_failures"] += 1
                    self._note_error(e)
                except Exception as e:  # a bug must not kill the robot's lidar for good
                    log.exception("%s: unexpected error in the reader", self.port)
                    self.last_error = f"internal error: {e!r}"
                    self._state = "error"
                self._close_link()
                if self._stop.is_set():
                    break
                self._n["reconnects"] += 1
                delay = BACKOFF[min(attempt, len(BACKOFF) - 1)]
                attempt += 1
                self.clock.wait(self._stop, delay)
        finally:
            self._close_link()

    def _note_error(self, e: BaseException) -> None:
        self.last_error = str(e)
        if isinstance(e, LidarDisconnected | OSError):
            self._state = "disconnected"
        elif self._state != "error":
            self._state = "disconnected" if isinstance(e, LidarNoAnswer) else "error"
        self._log(logging.WARNING, type(e).__name__, "%s: %s", self.port, e)

    def _close_link(self) -> None:
        link, self._link = self._link, None
        if link is None:
            return
        goodbye = RPLidarLink(link.ser, link.port, link.clock, threading.Event(), link.stats)
        with contextlib.suppress(LidarError, *_IO_ERRORS):
            goodbye.write(request(Command.STOP))
            if self._motor_method is not None:
                # the device ignores requests within 1 ms of STOP (protocol manual)
                self.clock.wait(threading.Event(), 0.003)
                goodbye.motor(self._motor_method, on=False, pwm=self.pwm, rpm=self.rpm)
        link.close()

    def _connect_and_stream(self) -> None:
        session = self._open_session(self._stop)
        self._link = link = session.link
        self.info = info = link.info()
        self._check_health(link)
        if not self.modes:
            self.modes, typical = link.scan_modes(info, self.spec.max_range_m)
            self.mode = choose_mode(self.modes, typical, self.scan_mode)
        self._motor_method = session.motor_method(self.spec, self.motor_choice)
        while not self._stop.is_set():
            self._start_stream(link)
            if not self._stream(link):
                raise LidarNoAnswer(f"{self.port}: no data after restarting the scan")

    def _check_health(self, link: RPLidarLink) -> None:
        self.health = health = link.health()
        if health.status == 1:
            self._n["health_warnings"] += 1
            log.warning("%s: health Warning, code 0x%04X", self.port, health.error_code)
        if health.status == 2:
            self._n["health_resets"] += 1
            log.warning("%s: health Error 0x%04X: resetting once", self.port, health.error_code)
            link.reset()
            self.health = health = link.health()
            if health.status == 2:
                self._state = "error"
                raise LidarError(
                    f"{self.port}: health Error (protection stop) code 0x{health.error_code:04X}"
                    " persists after RESET: hardware fault, check the motor and power supply"
                )

    def _start_stream(self, link: RPLidarLink) -> None:
        assert self.mode is not None
        self._state = "starting"
        link.stop_scan()
        if self._motor_method not in (MotorControl.RPM, None):
            link.motor(self._motor_method, True, self.pwm, self.rpm)
        tries = 0
        force = self.force_scan and self.mode.answer_type == AnswerType.MEASUREMENT
        while True:
            try:
                desc = link.start_scan(self.mode, force=force)
                break
            except LidarError as e:
                if force and isinstance(e, LidarNoAnswer):
                    force = False  # FORCE_SCAN is gone from newer firmware: plain SCAN
                    log.info("%s: FORCE_SCAN unanswered; using SCAN", self.port)
                tries += 1
                if tries >= 3:
                    raise
                self._log(
                    logging.WARNING, "scan start", "%s: %s; starting the scan again", self.port, e
                )
                link.stop_scan(settle=0.1 * tries)  # maybe it ignored a request too soon
        if self._motor_method is MotorControl.RPM:
            link.motor(MotorControl.RPM, True, self.pwm, self.rpm)
        if self._decoder is not None:
            _add_stats(self._decode_totals, self._decoder.stats)
        step = 360.0 * 20.0 * self.mode.us_per_sample * 1e-6  # angle per sample at 20 Hz
        self._decoder = make_decoder(
            desc.answer_type,
            max_step_deg=max(4.0, 4 * step),
            max_diff_deg=min(120.0, max(20.0, 2 * 40 * step)),
        )
        self._assembler.restart()
        self._n["restarts"] += 1

    def _stream(self, link: RPLidarLink) -> bool:
        """Decode until stop (True) or a stall the watchdog gives up on (False)."""
        decoder = self._decoder
        assert decoder is not None and self.mode is not None
        dt = self.mode.us_per_sample * 1e-6
        baud = link.ser.baudrate
        byte_time = 10.0 / baud
        # the newest decoded sample was measured before its packet crossed the line, and
        # before the samples the decoder still holds back
        lag = decoder.packet_size * byte_time + decoder.held_samples * dt
        started = self.clock.now()
        last_rev: float | None = None
        last_t = -math.inf
        # ~20 ms of line bytes per read: few wake-ups, latency far below a revolution
        chunk = max(decoder.packet_size * 2, int(baud / 10 * BATCH_S))
        while not self._stop.is_set():
            data = link.read_batch(chunk, BATCH_S)
            now = self.clock.now()
            if data:
                samples = decoder.feed(data)
                n = len(samples)
                if n:
                    t_end = now - lag - decoder.buffered_bytes * byte_time
                    times = t_end - dt * np.arange(n - 1, -1, -1, dtype=np.float64)
                    if times[0] <= last_t:
                        times += last_t + dt - times[0]
                    last_t = float(times[-1])
                    for rev in self._assembler.push(samples, times):
                        last_rev = now
                        self._publish(rev)
            limit = self.watchdog_s if last_rev is not None else SPIN_UP_S + 1.0
            if now - (last_rev if last_rev is not None else started) > limit:
                self._n["stalls"] += 1
                self._state = "stalled"
                self._log(
                    logging.WARNING,
                    "stall",
                    "%s: no revolution for %.1f s; restarting the scan",
                    self.port,
                    now - (last_rev or started),
                )
                return last_rev is not None
        return True

    def _publish(self, rev: Revolution) -> None:
        self._state = "streaming"
        self.last_error = ""
        self._n["revolutions"] += 1
        if self.listener is not None:
            try:
                self.listener(rev)
            except Exception:
                log.exception("%s: revolution listener failed", self.port)
        with self._cond:
            if self._latest is not None:
                self._n["dropped_revolutions"] += 1
            self._latest = rev
            self._cond.notify_all()


_IO_ERRORS = (OSError,)


def _add_stats(total: DecodeStats, s: DecodeStats) -> None:
    total.checksum_failures += s.checksum_failures
    total.resyncs += s.resyncs
    total.skipped_bytes += s.skipped_bytes
    total.invalid_nodes += s.invalid_nodes
    total.capsule_anomalies += s.capsule_anomalies
