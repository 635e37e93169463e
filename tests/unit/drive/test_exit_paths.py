"""Every way the drive can end leaves the (fake) motor pins at zero duty.

In-process: normal return, an exception, the shutdown event, a failing motor driver, a
crashing control thread, the e-stop. In a subprocess, with the fake chip writing its state
to a file on every change (so the file shows the pins as the process left them): SIGTERM,
SIGINT, SIGTERM while the main loop is stuck, an unhandled exception, sys.exit without
closing anything. And SIGKILL, to show what no software can do (deploy/wiring.md).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from fleetmap.devtools.loopback import wait_until
from robot_agent.drive.config import DriveConfig
from robot_agent.drive.controller import DriveController
from robot_agent.drive.kinematics import Twist
from robot_agent.drivetrain import DriveTrain
from robot_agent.hw.motors.errors import MotorError
from robot_agent.hw.motors.gpio import GpioMotors
from robot_agent.hw.motors.registry import motor_guard
from robot_agent.sim.devices.fake_gpio import FakeLgpio, read_state
from tests.unit.drive.clock import FakeClock
from tests.unit.drive.drive_process import PINS

ROOT = Path(__file__).resolve().parents[3]
PWM = PINS.pwm_pins
MOTOR_PINS = (*PWM, *PINS.dir_pins, 17)


def pins_zero(chip: FakeLgpio) -> bool:
    return all(chip.duty(p) == 0.0 for p in PWM)


def driving(chip: FakeLgpio) -> bool:
    return any(chip.duty(p) > 0.0 for p in PWM)


def drive_on(chip: FakeLgpio, **kw: Any) -> DriveTrain:
    return DriveTrain(DriveController(DriveConfig()), GpioMotors(PINS, 3, lib=chip), **kw)


# -- in-process ----------------------------------------------------------------------------


def test_normal_return_zeroes_and_releases() -> None:
    chip = FakeLgpio()
    with motor_guard(GpioMotors(PINS, 3, lib=chip)) as motors:
        with DriveTrain(DriveController(DriveConfig()), motors) as drive:
            drive.start()
            assert wait_until(lambda: drive.command(Twist(0.3, 0, 0)) and driving(chip))
        assert pins_zero(chip)  # the drive train zeroed them ...
        assert drive.status().state == "off"
    assert chip.claimed() == [] and all(chip.duty(p) == 0.0 for p in MOTOR_PINS)  # ... guard too


def test_an_exception_zeroes_and_releases() -> None:
    chip = FakeLgpio()
    with (
        pytest.raises(ZeroDivisionError),
        motor_guard(GpioMotors(PINS, 3, lib=chip)) as motors,
        DriveTrain(DriveController(DriveConfig()), motors) as drive,
    ):
        drive.start()
        assert wait_until(lambda: drive.command(Twist(0, 0.3, 0)) and driving(chip))
        _ = 1 / 0
    assert chip.claimed() == [] and all(chip.duty(p) == 0.0 for p in MOTOR_PINS)


def test_the_shutdown_event_zeroes_even_while_commands_arrive() -> None:
    import threading

    chip = FakeLgpio()
    stop = threading.Event()
    with drive_on(chip, shutdown=stop) as drive:
        drive.start()
        assert wait_until(lambda: drive.command(Twist(0.3, 0, 0)) and driving(chip))
        stop.set()
        assert wait_until(lambda: drive.command(Twist(0.3, 0, 0)) and pins_zero(chip))
        assert drive.status().state == "off"


def test_after_shutdown_the_heartbeat_stops_so_a_gated_enable_drops() -> None:
    import threading

    clock = FakeClock()
    chip = FakeLgpio()
    stop = threading.Event()
    drive = DriveTrain(
        DriveController(DriveConfig(), clock), GpioMotors(PINS, 3, lib=chip), shutdown=stop
    )
    for _ in range(10):
        drive.command(Twist(0.3, 0.0, 0.0))
        clock.advance(0.02)
        drive.tick()
    assert driving(chip) and chip.lines[27].toggles == 10
    stop.set()
    for _ in range(10):
        drive.command(Twist(0.3, 0.0, 0.0))
        clock.advance(0.02)
        assert drive.tick() == (0.0, 0.0, 0.0)
    assert pins_zero(chip) and chip.lines[27].toggles == 10
    drive.close()


def test_the_estop_zeroes_at_once_without_waiting_for_a_tick() -> None:
    clock = FakeClock()
    chip = FakeLgpio()
    drive = DriveTrain(DriveController(DriveConfig(), clock), GpioMotors(PINS, 3, lib=chip))
    drive.tick()
    for _ in range(10):
        drive.command(Twist(0.3, 0.0, 0.0))
        clock.advance(0.02)
        drive.tick()
    assert driving(chip)
    assert drive.estop("operator")
    assert pins_zero(chip)  # no tick in between
    assert drive.status().state == "estop" and drive.status().counters["estops"] == 1
    assert drive.rearm()
    for _ in range(10):
        drive.command(Twist(0.3, 0.0, 0.0))
        clock.advance(0.02)
        drive.tick()
    assert driving(chip)
    drive.hold("lidar disconnected")  # the agent's safe mode: also at once
    assert pins_zero(chip) and drive.status().reason == "held: lidar disconnected"
    drive.close()


def test_a_failing_motor_driver_latches_a_fault_and_keeps_running() -> None:
    clock = FakeClock()
    chip = FakeLgpio()
    drive = DriveTrain(DriveController(DriveConfig(), clock), GpioMotors(PINS, 3, lib=chip))
    drive.tick()
    drive.command(Twist(0.3, 0.0, 0.0))
    clock.advance(0.02)
    drive.tick()
    chip.gpiochip_close(next(iter(chip._handles)))  # unplugged, in effect
    for _ in range(5):
        clock.advance(0.02)
        drive.tick()  # never raises
    s = drive.status()
    assert s.state == "fault" and "unknown handle" in s.reason
    assert s.counters["faults"] == 1
    drive.close()


class Exploding:
    """A motor driver whose set_duty hits a bug (not a MotorError) on its third call."""

    def __init__(self) -> None:
        self.calls = 0
        self.stops = 0

    def set_duty(self, duties: tuple[float, ...]) -> None:
        self.calls += 1
        if self.calls == 3:
            raise KeyError("bug")

    def stop(self) -> None:
        self.stops += 1

    def close(self) -> None: ...


def test_a_crashing_control_thread_stops_the_motors_and_reports_fault() -> None:
    motors = Exploding()
    drive = DriveTrain(DriveController(DriveConfig()), motors)
    drive.start()
    assert wait_until(lambda: motors.stops > 0)
    assert drive.status().state == "fault"
    assert "control thread crashed" in drive.status().reason
    drive.close()


def test_a_closed_drive_train_cannot_start() -> None:
    drive = drive_on(FakeLgpio())
    drive.close()
    with pytest.raises(MotorError, match="closed"):
        drive.start()
    assert drive.tick() == (0.0, 0.0, 0.0)


# -- a real process ------------------------------------------------------------------------


def spawn(tmp_path: Path, mode: str) -> tuple[subprocess.Popen[bytes], Path]:
    state = tmp_path / "pins.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.unit.drive.drive_process", str(state), mode],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    return proc, state


def state_of(path: Path) -> dict[str, Any]:
    try:
        return read_state(path)
    except (FileNotFoundError, json.JSONDecodeError):
        return {"lines": {}}


def duty_of(state: dict[str, Any], pin: int) -> float:
    line = state["lines"].get(str(pin))
    return float(line["duty"]) if line else 0.0


def was_driving(path: Path) -> bool:
    return any(duty_of(state_of(path), p) > 0.3 for p in PWM)


def all_zero(path: Path) -> bool:
    return all(duty_of(state_of(path), p) == 0.0 for p in PWM)


def finish(proc: subprocess.Popen[bytes]) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err.decode(errors="replace")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_stops_the_process_with_every_pin_low(tmp_path: Path, sig: int) -> None:
    proc, state = spawn(tmp_path, "loop")
    assert wait_until(lambda: was_driving(state) or proc.poll() is not None, timeout=20)
    assert proc.poll() is None, finish(proc)
    proc.send_signal(sig)
    rc, err = finish(proc)
    assert rc == 0, err
    final = state_of(state)
    assert final["open_handles"] == 0
    assert all(duty_of(final, p) == 0.0 for p in MOTOR_PINS), final
    assert all(not line["owner"] for line in final["lines"].values())


def test_sigterm_while_the_main_loop_is_stuck(tmp_path: Path) -> None:
    proc, state = spawn(tmp_path, "hung")
    try:
        assert wait_until(lambda: was_driving(state) or proc.poll() is not None, timeout=20)
        assert proc.poll() is None, finish(proc)
        proc.send_signal(signal.SIGTERM)
        # commands keep arriving and the main loop never returns: the control thread stops
        assert wait_until(lambda: all_zero(state), timeout=5), state_of(state)
        assert proc.poll() is None  # still stuck, as promised
    finally:
        proc.kill()
        finish(proc)
    assert all_zero(state)


@pytest.mark.parametrize("mode", ["raise", "exit"])
def test_a_crash_or_exit_while_driving_leaves_every_pin_low(tmp_path: Path, mode: str) -> None:
    proc, state = spawn(tmp_path, mode)
    rc, err = finish(proc)
    assert rc == (1 if mode == "raise" else 0), err
    if mode == "raise":
        assert "the main loop failed while driving" in err
    final = state_of(state)
    assert any(line["pwm_duty"] == 0 and line["writes"] > 1 for line in final["lines"].values())
    assert all(duty_of(final, p) == 0.0 for p in PWM), final


def test_sigkill_is_what_software_cannot_handle(tmp_path: Path) -> None:
    """The reason for a heartbeat-gated enable: after SIGKILL the pins stay as they were."""
    proc, state = spawn(tmp_path, "loop")
    assert wait_until(lambda: was_driving(state) or proc.poll() is not None, timeout=20)
    assert proc.poll() is None, finish(proc)
    proc.kill()
    finish(proc)
    assert not all_zero(state)
    assert duty_of(state_of(state), 17) == 1.0  # the enable is still high
