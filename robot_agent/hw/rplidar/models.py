"""What differs between RPLIDAR models for the host: serial speed and motor control.

Baud rates are those of Slamtec's rplidar_ros launch files (the A2M8 runs at 115200, the
A2M7/A2M12 at 256000); motor control follows the SDK's ``checkMotorCtrlSupport``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

__all__ = ["AUTO_BAUDS", "MODELS", "ModelSpec", "MotorControl", "model_spec"]


class MotorControl(Enum):
    DTR = "dtr"  # USB adapter DTR line: asserted = motor off (A1, A2/A3 without the board)
    PWM = "pwm"  # SET_MOTOR_PWM 0xF0 (A2/A3 with the accessory board; asked by ACC flag)
    RPM = "rpm"  # MOTOR_SPEED_CTRL 0xA8 (S series; the motor runs while scanning)


@dataclass(frozen=True)
class ModelSpec:
    name: str
    baud: int
    motor: MotorControl
    max_range_m: float
    ask_acc_board: bool  # query GET_ACC_BOARD_FLAG to choose PWM over DTR
    default_pwm: int = 600  # the SDK's fallback; rplidar_ros calls setMotorSpeed(600)
    default_rpm: int = 600  # 10 Hz


MODELS: dict[str, ModelSpec] = {
    "A1": ModelSpec("A1", 115200, MotorControl.DTR, 12.0, ask_acc_board=False),
    "A2": ModelSpec("A2", 115200, MotorControl.DTR, 12.0, ask_acc_board=True),  # A2M8
    "A2M7": ModelSpec("A2M7", 256000, MotorControl.DTR, 16.0, ask_acc_board=True),
    "A3": ModelSpec("A3", 256000, MotorControl.DTR, 25.0, ask_acc_board=True),
    "C1": ModelSpec("C1", 460800, MotorControl.RPM, 12.0, ask_acc_board=False),
    "S1": ModelSpec("S1", 256000, MotorControl.RPM, 40.0, ask_acc_board=False),
    "S2": ModelSpec("S2", 1000000, MotorControl.RPM, 30.0, ask_acc_board=False),
}

AUTO_BAUDS = (115200, 256000, 460800, 1000000)


def model_spec(name: str) -> ModelSpec:
    try:
        return MODELS[name.upper()]
    except KeyError:
        raise ValueError(f"unknown RPLIDAR model {name!r}; known: {', '.join(MODELS)}") from None
