"""A tiny robot process for the exit-path tests: gpio motors on a fake chip whose state is
written to a file on every change, driven by a DriveTrain, left in the way ``MODE`` says.

    python -m tests.unit.drive.drive_process STATE_FILE MODE

Modes: ``loop`` (the agent's pattern: stop_on_signals + ExitStack; exits on SIGTERM/SIGINT),
``hung`` (the main thread is stuck while commands keep arriving from another thread; only
the drive's shutdown event can stop the wheels), ``raise`` (the main loop raises while
driving), ``exit`` (sys.exit while driving, without closing anything: atexit must).
"""

from __future__ import annotations

import sys
import threading
from contextlib import ExitStack

from protocol.daemon import stop_on_signals
from robot_agent.drive.config import DriveConfig
from robot_agent.drive.controller import DriveController
from robot_agent.drive.kinematics import Twist
from robot_agent.drivetrain import DriveTrain
from robot_agent.hw.motors.config import GpioMotorConfig
from robot_agent.hw.motors.gpio import GpioMotors
from robot_agent.hw.motors.registry import motor_guard
from robot_agent.sim.devices.fake_gpio import FakeLgpio

PINS = GpioMotorConfig(pwm_pins=(12, 13, 18), dir_pins=(5, 6, 26), enable_pin=17, heartbeat_pin=27)
TWIST = Twist(0.3, 0.0, 0.8)


def main(state_file: str, mode: str) -> int:
    chip = FakeLgpio(state_path=state_file)
    stop = threading.Event()
    if mode == "exit":
        drive = DriveTrain(DriveController(DriveConfig()), GpioMotors(PINS, 3, lib=chip))
        drive.start()
        while not any(chip.duty(p) > 0.3 for p in PINS.pwm_pins):
            drive.command(TWIST)
            stop.wait(0.02)
        sys.exit(0)
    with stop_on_signals(stop), ExitStack() as stack:
        motors = stack.enter_context(motor_guard(GpioMotors(PINS, 3, lib=chip)))
        drive = stack.enter_context(
            DriveTrain(DriveController(DriveConfig()), motors, shutdown=stop)
        )
        drive.start()
        if mode == "hung":

            def commander() -> None:
                while True:
                    drive.command(TWIST)
                    threading.Event().wait(0.05)

            threading.Thread(target=commander, daemon=True).start()
            threading.Event().wait(60)  # stuck: signals only set `stop`
            return 3
        while not stop.is_set():
            drive.command(TWIST)
            if mode == "raise" and any(chip.duty(p) > 0.3 for p in PINS.pwm_pins):
                raise RuntimeError("the main loop failed while driving")
            stop.wait(0.05)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1], sys.argv[2]))
