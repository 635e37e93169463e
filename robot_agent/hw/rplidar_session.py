"""Choices the driver makes once per connection: the scan mode and the motor control."""

from __future__ import annotations

import logging
from dataclasses import dataclass

from robot_agent.hw.rplidar_link import LidarError, LidarNoAnswer, RPLidarLink, ScanMode
from robot_agent.hw.rplidar_models import ModelSpec, MotorControl
from robot_agent.hw.rplidar_protocol import AnswerType

__all__ = ["Session", "choose_mode"]

log = logging.getLogger(__name__)
_KIND = {
    "standard": AnswerType.MEASUREMENT,
    "express": AnswerType.CAPSULED,
    "dense": AnswerType.DENSE_CAPSULED,
}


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


def choose_mode(modes: list[ScanMode], typical: int, wanted: str) -> ScanMode:
    """``auto``: the typical mode if this driver decodes it, else the fastest decodable one;
    ``standard`` / ``express`` / ``dense``: the first mode of that format; otherwise a mode
    name (``DenseBoost``) or id."""
    names = ", ".join(f"{m.id}:{m.name}(0x{m.answer_type:02X})" for m in modes)
    usable = [m for m in modes if m.decodable]
    if wanted == "auto":
        best = next((m for m in usable if m.id == typical and m.answer_type != 0x81), None)
        if best is None and usable:
            best = min(usable, key=lambda m: m.us_per_sample)
        if best is None:
            raise LidarError(f"no scan mode this driver decodes among {names}")
        return best
    kind = _KIND.get(wanted.lower())
    for m in usable:
        if (
            (kind is not None and m.answer_type == kind)
            or m.name.lower() == wanted.lower()
            or (wanted.isdigit() and m.id == int(wanted) and kind is None)
        ):
            return m
    raise LidarError(f"scan mode {wanted!r} is not available; the device offers {names}")
