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

States: idle, connecting, starting, streaming, stalled, disconnected (retrying), error
(retrying: e.g. a persistent health error; ``last_error`` says why), closed.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from collections.abc import Callable, Mapping
from typing import TypeVar

from protocol.daemon import RateLimitedLog
from robot_agent.hw.clock import Clock, SystemClock
from robot_agent.hw.interfaces import Revolution
from robot_agent.hw.rplidar.capture import CaptureWriter
from robot_agent.hw.rplidar.decode import (
    CapsuleDecoder,
    DecodeStats,
    StandardNodeDecoder,
    make_decoder,
)
from robot_agent.hw.rplidar.errors import (
    LidarConfigError,
    LidarDisconnected,
    LidarError,
    LidarHealthError,
    LidarNoAnswer,
    LidarStopping,
)
from robot_agent.hw.rplidar.link import LinkStats
from robot_agent.hw.rplidar.models import AUTO_BAUDS, MotorControl, model_spec
from robot_agent.hw.rplidar.modes import ScanMode, choose_mode, query_scan_modes
from robot_agent.hw.rplidar.protocol import DeviceHealth, DeviceInfo, SampleRate
from robot_agent.hw.rplidar.revolutions import Mounting, RevolutionAssembler, SampleStamper
from robot_agent.hw.rplidar.session import Session, open_session

__all__ = ["LidarError", "RPLidar", "ScanMode"]

log = logging.getLogger(__name__)
T = TypeVar("T")
SPIN_UP_S = 3.0  # the first revolution may take this long after a scan start (+1 s)
BATCH_S = 0.02  # the reader takes the port's bytes in batches of about this much time
BACKOFF = (0.1, 0.2, 0.5)  # s between reconnect attempts; opening a missing path is cheap
COUNTERS = (
    "revolutions",
    "dropped_revolutions",
    "reconnects",
    "restarts",
    "stalls",
    "health_resets",
    "health_warnings",
    "connect_failures",
)


class RPLidar:
    """``port``: a device path (best a stable one: /dev/rplidar, /dev/serial/by-id/...), a
    pyserial URL, or an emulator's ``rplidaremu://`` URL. ``model``: A1, A2, A2M7, A3, C1,
    S1, S2 (the baud follows; ``autobaud`` also tries 115200/256000/460800/1000000).
    ``scan_mode``: auto (the typical mode if decodable, else the fastest decodable one),
    standard, express, dense, or a mode name/id. ``mounting_yaw`` (rad, counter-clockwise)
    and ``inverted`` place the lidar's 0° mark on the robot; ranges outside
    [``min_range``, ``max_range``] are dropped. ``motor``: auto, dtr, pwm, rpm or none.
    ``listener`` sees every revolution in the reader thread (it must not block);
    ``capture`` records every byte both ways (:mod:`.capture`)."""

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
        capture: CaptureWriter | None = None,
    ) -> None:
        self.spec = model_spec(model)
        _check(bool(port), "port", port, "must not be empty")
        _check(baud is None or baud > 0, "baud", baud, "must be > 0")
        _check(
            motor in ("auto", "dtr", "pwm", "rpm", "none"),
            "motor",
            motor,
            "must be auto, dtr, pwm, rpm or none",
        )
        _check(min_range >= 0, "min_range", min_range, "must be >= 0 m")
        _check(
            max_range is None or max_range > min_range,
            "max_range",
            max_range,
            "must be > min_range",
        )
        _check(
            motor_pwm is None or 0 < motor_pwm <= 1023, "motor_pwm", motor_pwm, "must be 1..1023"
        )
        _check(
            motor_rpm is None or 0 < motor_rpm <= 3000, "motor_rpm", motor_rpm, "must be 1..3000"
        )
        _check(watchdog_s > 0, "watchdog_s", watchdog_s, "must be > 0 s")
        _check(math.isfinite(mounting_yaw), "mounting_yaw", mounting_yaw, "must be finite")
        self.port = port
        self.bauds = [baud or self.spec.baud]
        if autobaud:
            self.bauds += [b for b in AUTO_BAUDS if b not in self.bauds]
        self.scan_mode = scan_mode
        self.motor_choice = motor
        self.pwm = motor_pwm if motor_pwm is not None else self.spec.default_pwm
        self.rpm = motor_rpm if motor_rpm is not None else self.spec.default_rpm
        self.force_scan = force_scan
        self.watchdog_s = watchdog_s
        self.exclusive = exclusive
        self.listener = listener
        self.capture = capture
        self.mounting = Mounting(
            mounting_yaw, inverted, min_range, max_range if max_range is not None else math.inf
        )
        self.clock: Clock = clock if clock is not None else SystemClock()
        self.info: DeviceInfo | None = None
        self.health: DeviceHealth | None = None
        self.mode: ScanMode | None = None
        self.modes: list[ScanMode] = []
        self._modes_of = ""  # serial number of the unit whose modes are cached
        self.last_error = ""
        self._log = RateLimitedLog(log, interval=10.0, clock=self.clock.now)
        self._state = "idle"
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._latest: Revolution | None = None
        self._thread: threading.Thread | None = None
        self._session: Session | None = None
        self._motor: MotorControl | None = None
        self._link_stats = LinkStats()
        self._decode_totals = DecodeStats()
        self._decoder: StandardNodeDecoder | CapsuleDecoder | None = None
        self._assembler = RevolutionAssembler(self.mounting)
        self._n: dict[str, int] = dict.fromkeys(COUNTERS, 0)

    # ---- LidarDriver --------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._state = "connecting"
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
        session = self._session
        if session is not None:
            with contextlib.suppress(Exception):
                session.link.ser.cancel_read()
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
    def baud(self) -> int | None:
        """The serial speed of the current connection (None while not connected)."""
        session = self._session
        return session.baud if session is not None else None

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
            "samples": d.samples + cur.samples,
            "invalid_nodes": d.invalid_nodes + cur.invalid_nodes,
            "check_bit_failures": d.check_bit_failures + cur.check_bit_failures,
            "suspects_dropped": d.suspects_dropped + cur.suspects_dropped,
            "angle_dropped": d.angle_dropped + cur.angle_dropped,
            "start_flags_ignored": d.start_flags_ignored + cur.start_flags_ignored,
            "capsule_anomalies": d.capsule_anomalies + cur.capsule_anomalies,
            "degenerate_revolutions": self._assembler.degenerate,
            "partial_revolutions": self._assembler.discarded_partial,
            "timeouts": s.timeouts,
            "descriptor_errors": s.descriptor_errors,
        }

    # ---- one-shot commands (while not streaming) ----------------------------------------
    def query_info(self) -> DeviceInfo:
        return self._oneshot(lambda s: s.link.info())

    def query_health(self) -> DeviceHealth:
        return self._oneshot(lambda s: s.link.health())

    def query_sample_rate(self) -> SampleRate:
        return self._oneshot(lambda s: s.link.sample_rate())

    def query_modes(self) -> tuple[list[ScanMode], int]:
        """The device's scan modes and the id of its typical one."""
        return self._oneshot(
            lambda s: query_scan_modes(s.link, s.link.info(), self.spec.max_range_m)
        )

    def _oneshot(self, fn: Callable[[Session], T]) -> T:
        if self._thread is not None:
            raise LidarError(f"{self.port}: streaming; one-shot commands need an idle driver")
        session = self._open(threading.Event())
        try:
            return fn(session)
        finally:
            session.link.close()

    def _open(self, stop: threading.Event) -> Session:
        return open_session(
            self.port, self.bauds, self.clock, stop, self._link_stats, self.exclusive, self.capture
        )

    # ---- the reader thread --------------------------------------------------------------
    def _run(self) -> None:
        attempt = 0
        try:
            while not self._stop.is_set():
                try:
                    self._connect_and_stream()
                    attempt = 0
                except LidarStopping:
                    break
                except (LidarError, OSError) as e:
                    self._n["connect_failures"] += 1
                    self._note_error(e)
                except Exception as e:  # a bug must not kill the robot's lidar for good
                    log.exception("%s: unexpected error in the reader", self.port)
                    self.last_error = f"internal error: {e!r}"
                    self._state = "error"
                self._goodbye()
                if self._stop.is_set():
                    break
                self._n["reconnects"] += 1
                self.clock.wait(self._stop, BACKOFF[min(attempt, len(BACKOFF) - 1)])
                attempt += 1
        finally:
            self._goodbye()

    def _note_error(self, e: BaseException) -> None:
        self.last_error = str(e)
        if isinstance(e, LidarHealthError):
            self._state = "error"
        elif isinstance(e, LidarDisconnected | LidarNoAnswer | OSError):
            self._state = "disconnected"
        else:
            self._state = "error"
        self._log(logging.WARNING, type(e).__name__, "%s: %s", self.port, e)

    def _goodbye(self) -> None:
        session, self._session = self._session, None
        if session is not None:
            session.goodbye(self._motor, self.pwm, self.rpm)

    def _connect_and_stream(self) -> None:
        self._session = session = self._open(self._stop)
        self.info = info = session.link.info()
        self.health, was_reset = session.check_health()
        self._n["health_warnings"] += self.health.status == 1
        self._n["health_resets"] += was_reset
        if not self.modes or self._modes_of != info.serial:  # another unit on this port
            self.modes, typical = query_scan_modes(session.link, info, self.spec.max_range_m)
            self.mode = choose_mode(self.modes, typical, self.scan_mode)
            self._modes_of = info.serial
        self._motor = session.motor_method(self.spec, self.motor_choice)
        while not self._stop.is_set():
            self._start_stream(session)
            if not self._stream(session):
                raise LidarNoAnswer(f"{self.port}: no data after restarting the scan")

    def _start_stream(self, session: Session) -> None:
        assert self.mode is not None
        self._state = "starting"
        desc = session.start_scan(self.mode, self.force_scan, self._motor, self.pwm, self.rpm)
        if self._decoder is not None:
            self._decode_totals.add(self._decoder.stats)
        step = 360.0 * 20.0 * self.mode.us_per_sample * 1e-6  # angle per sample at 20 Hz
        self._decoder = make_decoder(
            desc.answer_type,
            max_step_deg=max(4.0, 4 * step),
            max_diff_deg=min(120.0, max(20.0, 2 * 40 * step)),
        )
        self._assembler.restart()
        self._n["restarts"] += 1

    def _stream(self, session: Session) -> bool:
        """Decode until stop (True) or until the watchdog sees no revolution for too long:
        True when the stream had worked (restart the scan), False when it never did."""
        decoder, mode, link = self._decoder, self.mode, session.link
        assert decoder is not None and mode is not None
        dt = mode.us_per_sample * 1e-6
        baud = int(link.ser.baudrate)
        byte_time = 10.0 / baud
        stamper = SampleStamper(
            dt, byte_time, decoder.packet_size * byte_time + decoder.held_samples * dt
        )
        started = self.clock.now()
        last_rev: float | None = None
        chunk = max(decoder.packet_size * 2, int(baud / 10 * BATCH_S))
        while not self._stop.is_set():
            data = link.read_batch(chunk, BATCH_S)
            now = self.clock.now()
            samples = decoder.feed(data) if data else None
            if samples is not None and len(samples):
                times = stamper.stamp(now, len(samples), decoder.buffered_bytes)
                for rev in self._assembler.push(samples, times):
                    last_rev = now
                    self._publish(rev)
            limit = self.watchdog_s if last_rev is not None else SPIN_UP_S + 1.0
            quiet = now - (last_rev if last_rev is not None else started)
            if quiet > limit:
                self._n["stalls"] += 1
                self._state = "stalled"
                self._log(
                    logging.WARNING,
                    "stall",
                    "%s: no revolution for %.1f s; restarting the scan",
                    self.port,
                    quiet,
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


def _check(ok: bool, name: str, value: object, rule: str) -> None:
    if not ok:
        raise LidarConfigError(f"RPLidar {name}={value!r}: {rule}")
