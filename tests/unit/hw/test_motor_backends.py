"""The backend registry, the sim backend, the motor guard, and the TOML tables."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from protocol.errors import ConfigError
from protocol.tomlconfig import load
from robot_agent.drive.config import DriveConfig
from robot_agent.hw.interfaces import MotorDriver, WheelBase
from robot_agent.hw.motors.config import MOTOR_BACKENDS, GpioMotorConfig, MotorsConfig
from robot_agent.hw.motors.errors import MotorError, MotorSetupError
from robot_agent.hw.motors.gpio import GpioMotors
from robot_agent.hw.motors.registry import BACKENDS, make_motors, motor_guard
from robot_agent.hw.motors.sim import SimMotors
from robot_agent.sim.devices.fake_gpio import FakeLgpio


class Base:
    """Stands where robot_agent.sim's omni base will: records what it was told."""

    def __init__(self) -> None:
        self.rates: list[np.ndarray] = []

    def set_wheel_rates(self, rates: np.ndarray) -> None:
        self.rates.append(np.array(rates, dtype=np.float64))


def test_registry_names_match_the_config_choices() -> None:
    hint = typing.get_type_hints(MotorsConfig)["backend"]
    assert set(typing.get_args(hint)) == set(MOTOR_BACKENDS) == set(BACKENDS)


def test_sim_backend_forwards_duty_times_max_rate() -> None:
    base = Base()
    assert isinstance(base, WheelBase)
    m = make_motors(MotorsConfig("sim"), n_wheels=3, max_wheel_rate=25.0, sim_base=base)
    assert isinstance(m, SimMotors) and isinstance(m, MotorDriver)
    m.set_duty((0.5, -1.0, 0.1))
    assert base.rates[-1] == pytest.approx([12.5, -25.0, 2.5])
    m.close()
    assert base.rates[-1] == pytest.approx([0.0, 0.0, 0.0])
    with pytest.raises(MotorError, match="closed"):
        m.set_duty((0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="wheel 1"):
        SimMotors(Base(), 3, 25.0).set_duty((float("inf"), 0.0, 0.0))


def test_sim_backend_needs_a_base() -> None:
    with pytest.raises(MotorSetupError, match="none was given"):
        make_motors(MotorsConfig("sim"), n_wheels=3, max_wheel_rate=25.0)
    with pytest.raises(MotorSetupError, match="set_wheel_rates"):
        SimMotors(object(), 3, 25.0)  # type: ignore[arg-type]


def test_gpio_backend_through_the_registry() -> None:
    chip = FakeLgpio()
    cfg = MotorsConfig("gpio", GpioMotorConfig(pwm_pins=(12, 13, 18), dir_pins=(5, 6, 26)))
    m = make_motors(cfg, n_wheels=3, max_wheel_rate=25.0, gpio_lib=chip)
    assert isinstance(m, GpioMotors) and isinstance(m, MotorDriver)
    m.close()


def test_motor_guard_zeroes_on_return_and_on_exception() -> None:
    chip = FakeLgpio()
    cfg = GpioMotorConfig(pwm_pins=(12, 13, 18), dir_pins=(5, 6, 26))
    with motor_guard(GpioMotors(cfg, 3, lib=chip)) as m:
        m.set_duty((0.5, 0.5, 0.5))
    assert chip.claimed() == [] and chip.duty(12) == 0.0
    with pytest.raises(RuntimeError, match="boom"), motor_guard(GpioMotors(cfg, 3, lib=chip)) as m:
        m.set_duty((0.5, -0.5, 0.5))
        raise RuntimeError("boom")
    assert chip.claimed() == [] and all(chip.duty(p) == 0.0 for p in (12, 13, 18, 5, 6, 26))


class Broken:
    """A driver whose stop() fails: the guard must still close it and not hide the error."""

    def __init__(self) -> None:
        self.closed = False

    def set_duty(self, duties: tuple[float, ...]) -> None: ...

    def stop(self) -> None:
        raise MotorError("stop failed")

    def close(self) -> None:
        self.closed = True


def test_motor_guard_closes_even_when_stop_fails(caplog: pytest.LogCaptureFixture) -> None:
    b = Broken()
    with motor_guard(b):
        pass
    assert b.closed
    assert "stopping the motors failed" in caplog.text


# -- the TOML tables -----------------------------------------------------------------------


@dataclass(frozen=True)
class Root:
    drive: DriveConfig = field(default_factory=DriveConfig)
    motors: MotorsConfig = field(default_factory=MotorsConfig)


TB6612 = """
[drive]
wheel_signs = [1, -1, 1]
deadband = [0.12, 0.1, 0.15]

[motors]
backend = "gpio"

[motors.gpio]
wiring = "dir_pwm"
pwm_frequency = 1000
pwm_pins = [12, 13, 18]
dir_pins = [5, 6, 26]
dir_inv_pins = [16, 20, 21]
enable_pin = 17
"""


def test_a_full_robot_toml_loads(tmp_path: Path) -> None:
    p = tmp_path / "robot.toml"
    p.write_text(TB6612)
    cfg = load(Root, p)
    assert cfg.drive.wheel_signs == (1, -1, 1) and cfg.drive.deadband == (0.12, 0.1, 0.15)
    assert cfg.motors.backend == "gpio"
    assert cfg.motors.gpio.dir_inv_pins == (16, 20, 21) and cfg.motors.gpio.enable_pin == 17
    assert cfg.motors.gpio.heartbeat_pin is None
    chip = FakeLgpio()
    make_motors(cfg.motors, n_wheels=3, max_wheel_rate=25.0, gpio_lib=chip).close()
    assert load(Root, None) == Root()  # defaults: sim backend, valid drive


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (
            "[motors]\nbackend = 'gpio'\n",
            r"robot.toml: \[motors\]: backend 'gpio': \[motors.gpio\] wiring 'dir_pwm' needs "
            r"pwm_pins and dir_pins",
        ),
        ("[motors]\nbackend = 'pwm'\n", r"\[motors\] backend: 'pwm' is not one of"),
        (
            "[motors.gpio]\nwiring = 'dir_pwm'\npwm_pins = [1,2,3]\ndir_pins = [4,5,6]\n"
            "in1_pins = [7,8,9]\n",
            r"\[motors.gpio\]: in1_pins is only used with wiring = 'in1_in2'",
        ),
        (
            "[motors.gpio]\nwiring = 'in1_in2'\nin1_pins = [12,13,18]\nin2_pins = [16,20,12]\n",
            r"\[motors.gpio\]: pin 12 is used twice: in1_pins\[0\] and in2_pins\[2\]",
        ),
        ("[motors.gpio]\nwiring = 'h_bridge'\n", r"\[motors.gpio\] wiring: 'h_bridge' is not"),
        ("[motors.gpio]\npwm_pins = [12, 'x']\n", r"\[motors.gpio\] pwm_pins\[1\]: expected"),
        (
            "[motors.gpio]\npwm_pins = [12,13,18]\ndir_pins = [5,6,26]\npwm_frequency = 20000\n",
            r"pwm_frequency must be in \[100, 10000\] Hz",
        ),
        (
            "[motors.gpio]\npwm_pins = [12,13,-1]\ndir_pins = [5,6,26]\n",
            r"pwm_pins\[2\] = -1 is not a GPIO line number",
        ),
        ("[drive]\ndeadband = [0.1, 0.1]\n", r"\[drive\]: deadband has 2 values for 3 wheels"),
        ("[drive]\nwheel_signs = [1, 0, 1]\n", r"\[drive\]: signs must be 3 values of \+1 or -1"),
        ("[drive]\ncommand_timeout = 0.01\n", r"\[drive\]: command_timeout 0.01 s must be at"),
        ("[drive]\nmax_wheel_rate = 0\n", r"\[drive\]: max_wheel_rate must be a number > 0"),
        ("[drive]\ndeadband = [0.1, 0.95, 0]\n", r"deadband values must be in \[0, 0.9\)"),
        ("[drive]\nwheel_angles_deg = [0, 0, 0]\n", r"\[drive\]: wheel angles .* cannot produce"),
        ("[drive]\ncontrol_rate_hz = 5000\n", r"control_rate_hz must be in \[1, 1000\]"),
        ("[drive]\nmax_speed = 1\n", r"\[drive\]: unknown key\(s\) \['max_speed'\]"),
    ],
)
def test_config_errors_name_the_table_and_key(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "robot.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load(Root, p)
