"""One connection to the lidar: open (trying bauds), health, motor, scan start, goodbye."""

from __future__ import annotations

import contextlib
import logging
import threading
from dataclasses import dataclass

from robot_agent.hw.clock import Clock
from robot_agent.hw.rplidar.capture import CaptureWriter
from robot_agent.hw.rplidar.errors import LidarError, LidarHealthError, LidarNoAnswer
from robot_agent.hw.rplidar.link import DISCONNECT_ERRORS, LinkStats, RPLidarLink
from robot_agent.hw.rplidar.models import ModelSpec, MotorControl
from robot_agent.hw.rplidar.modes import ScanMode
from robot_agent.hw.rplidar.protocol import AnswerType, Command, Descriptor, DeviceHealth, request

__all__ = ["Session", "open_session"]

log = logging.getLogger(__name__)


def open_session(
    port: str,
    bauds: list[int],
    clock: Clock,
    stop: threading.Event,
    stats: LinkStats,
    exclusive: bool = True,
    tap: CaptureWriter | None = None,
) -> Session:
    """Open ``port`` at the first of ``bauds`` where the device answers (with one baud, the
    first request made later tells); STOP and drain whatever was streaming."""
    errors = []
    for baud in bauds:
        link = RPLidarLink.open(port, baud, clock, stop, stats=stats, exclusive=exclusive, tap=tap)
        try:
            link.stop_scan()
            if len(bauds) > 1:
                link.query(Command.GET_INFO, timeout=0.3, retries=1)  # answers at this baud?
            return Session(link, baud)
        except LidarNoAnswer as e:
            errors.append(f"{baud}: {e}")
            link.close()
        except BaseException:
            link.close()
            raise
    raise LidarNoAnswer(f"{port}: no answer at " + "; ".join(errors))


@dataclass
class Session:
    link: RPLidarLink
    baud: int

    def motor_method(self, spec: ModelSpec, choice: str) -> MotorControl | None:
        """``choice`` auto: the SDK's rule (S/C: rpm command; A2/A3: PWM when the accessory
        board says so, else DTR; A1: DTR); ``none``: leave the motor alone."""
        if choice == "none":
            return None
        if choice != "auto":
            return MotorControl(choice)
        if spec.motor is MotorControl.RPM:
            return MotorControl.RPM
        if spec.ask_acc_board:
            try:
                if self.link.acc_board_flag() & 1:
                    return MotorControl.PWM
            except LidarNoAnswer:
                log.info("%s: no accessory board flag; motor by DTR", self.link.port)
        return MotorControl.DTR

    def check_health(self) -> tuple[DeviceHealth, bool]:
        """GET_HEALTH; on Error (protection stop) RESET once, past the banner, and ask again.
        Returns the health and whether a reset was needed; raises LidarHealthError when the
        error stays."""
        link = self.link
        health = link.health()
        if health.status == 1:
            log.warning("%s: health Warning, code 0x%04X", link.port, health.error_code)
        if health.status != 2:
            return health, False
        log.warning("%s: health Error 0x%04X: resetting once", link.port, health.error_code)
        link.reset()
        health = link.health()
        if health.status == 2:
            raise LidarHealthError(
                f"{link.port}: health Error (protection stop) code 0x{health.error_code:04X}"
                " persists after RESET: hardware fault, check the motor and power supply"
            )
        return health, True

    def start_scan(
        self, mode: ScanMode, force: bool, motor: MotorControl | None, pwm: int, rpm: int
    ) -> Descriptor:
        """Stop, motor on, start ``mode`` (three tries, waiting longer after STOP each time;
        FORCE_SCAN falls back to SCAN on firmware without it)."""
        link = self.link
        link.stop_scan()
        if motor is not None and motor is not MotorControl.RPM:
            link.motor(motor, True, pwm, rpm)
        force = force and mode.answer_type == AnswerType.MEASUREMENT
        tries = 0
        while True:
            try:
                desc = link.start_scan(mode, force=force)
                break
            except LidarError as e:
                if force and isinstance(e, LidarNoAnswer):
                    force = False  # FORCE_SCAN is gone from newer firmware: plain SCAN
                    log.info("%s: FORCE_SCAN unanswered; using SCAN", link.port)
                tries += 1
                if tries >= 3:
                    raise
                log.info("%s: %s; starting the scan again", link.port, e)
                link.stop_scan(settle=0.1 * tries)  # maybe it ignored a request too soon
        if motor is MotorControl.RPM:
            link.motor(MotorControl.RPM, True, pwm, rpm)  # S series: the rpm while scanning
        return desc

    def goodbye(self, motor: MotorControl | None, pwm: int, rpm: int) -> None:
        """STOP and motor off, even while the driver is closing; errors are ignored (the
        device may be gone). Then close the port."""
        link = self.link
        bye = RPLidarLink(link.ser, link.port, link.clock, threading.Event(), link.stats)
        with contextlib.suppress(LidarError, *DISCONNECT_ERRORS):
            bye.write(request(Command.STOP))
            if motor is not None:
                # the device ignores requests within 1 ms of STOP (protocol manual)
                link.clock.wait(threading.Event(), 0.003)
                bye.motor(motor, on=False, pwm=pwm, rpm=rpm)
        link.close()
