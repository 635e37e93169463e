"""The gpio backend's real code path on the fake lgpio chip: wirings, exit state, errors."""

from __future__ import annotations

import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.hw.motors.config import GpioMotorConfig
from robot_agent.hw.motors.errors import MotorError, MotorSetupError
from robot_agent.hw.motors.gpio import GpioMotors, import_lgpio
from robot_agent.sim.devices.fake_gpio import FakeLgpio

DIR_PWM = GpioMotorConfig(
    pwm_pins=(12, 13, 18),
    dir_pins=(23, 24, 25),
    dir_inv_pins=(16, 20, 21),
    enable_pin=17,
    heartbeat_pin=27,
    pwm_frequency=800.0,
)
IN1_IN2 = GpioMotorConfig(wiring="in1_in2", in1_pins=(12, 13, 18), in2_pins=(16, 20, 21))
ALL_DIR_PWM = (12, 13, 18, 23, 24, 25, 16, 20, 21, 17, 27)


def test_dir_pwm_sets_direction_and_duty() -> None:
    chip = FakeLgpio()
    m = GpioMotors(DIR_PWM, 3, lib=chip)
    assert chip.claimed() == sorted(ALL_DIR_PWM)
    assert chip.duty(17) == 1.0  # enable raised once everything is claimed low
    m.set_duty((0.5, -0.25, 0.0))
    assert [chip.duty(p) for p in (12, 13, 18)] == [0.5, 0.25, 0.0]
    assert chip.lines[12].pwm_hz == 800.0
    assert [chip.duty(p) for p in (23, 24)] == [1.0, 0.0]  # DIR: high = forward
    assert [chip.duty(p) for p in (16, 20)] == [0.0, 1.0]  # IN2: always opposite
    m.set_duty((-1.0, 0.25, 0.0))
    assert [chip.duty(p) for p in (12, 13)] == [1.0, 0.25]
    assert [chip.duty(p) for p in (23, 16, 24, 20)] == [0.0, 1.0, 1.0, 0.0]
    m.close()


def test_dir_pwm_never_reverses_under_power() -> None:
    chip = FakeLgpio()
    m = GpioMotors(DIR_PWM, 3, lib=chip)
    m.set_duty((0.6, 0.0, 0.0))
    chip.calls.clear()
    m.set_duty((-0.6, 0.0, 0.0))
    pin12 = [(name, args[1:]) for name, args in chip.calls if args[1] in (12, 23, 16)]
    assert pin12[:4] == [
        ("tx_pwm", (12, 0, 0)),  # PWM off ...
        ("gpio_write", (12, 0)),  # ... and low
        ("gpio_write", (23, 0)),  # then the direction
        ("gpio_write", (16, 1)),
    ]
    assert pin12[4] == ("tx_pwm", (12, 800.0, 60.0))
    m.close()


def test_unchanged_duties_are_not_rewritten() -> None:
    chip = FakeLgpio()
    m = GpioMotors(DIR_PWM, 3, lib=chip)
    m.set_duty((0.3, 0.3, 0.3))
    chip.calls.clear()
    for _ in range(10):
        m.set_duty((0.3, 0.3, 0.3))
    assert not [c for c in chip.calls if c[0] == "tx_pwm"]
    m.close()


def test_heartbeat_toggles_on_every_write() -> None:
    chip = FakeLgpio()
    m = GpioMotors(DIR_PWM, 3, lib=chip)
    for _ in range(9):
        m.set_duty((0.0, 0.0, 0.0))
    assert chip.lines[27].toggles == 9
    m.close()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-1.0, 1.0)] * 3), min_size=1, max_size=30))
def test_in1_in2_drives_one_input_at_a_time(sequence: list[tuple[float, float, float]]) -> None:
    chip = FakeLgpio()
    m = GpioMotors(IN1_IN2, 3, lib=chip)
    for duties in sequence:
        m.set_duty(duties)
        for d, a, b in zip(duties, (12, 13, 18), (16, 20, 21), strict=True):
            assert chip.duty(a) * chip.duty(b) == 0.0
            mag = round(abs(d) * 100, 2) / 100
            assert (chip.duty(a), chip.duty(b)) == pytest.approx((mag, 0) if d > 0 else (0, mag))
    m.close()
    assert all(chip.duty(p) == 0.0 for p in (12, 13, 18, 16, 20, 21))


def test_stop_and_close_leave_every_pin_low_and_released() -> None:
    chip = FakeLgpio()
    m = GpioMotors(DIR_PWM, 3, lib=chip)
    m.set_duty((0.9, -0.9, 0.4))
    m.stop()
    assert [chip.duty(p) for p in (12, 13, 18)] == [0.0, 0.0, 0.0]
    assert chip.duty(17) == 1.0  # stop keeps the driver enabled (brakes), close does not
    m.set_duty((0.9, -0.9, 0.4))
    chip.calls.clear()
    m.close()
    assert all(chip.duty(p) == 0.0 for p in ALL_DIR_PWM)
    assert chip.claimed() == [] and chip.open_handles == 0
    assert chip.calls[0] == ("gpio_write", (chip.calls[0][1][0], 17, 0))  # enable drops first
    m.close()  # twice is fine
    m.stop()
    with pytest.raises(MotorError, match="closed"):
        m.set_duty((0.1, 0.1, 0.1))


def test_bad_duties_are_refused_before_any_pin_moves() -> None:
    chip = FakeLgpio()
    m = GpioMotors(DIR_PWM, 3, lib=chip)
    for bad in [(0.1, float("nan"), 0.1), (0.1, 1.5, 0.0), (0.1, 0.1)]:
        with pytest.raises(ValueError, match=r"wheel 2|expected 3 duties"):
            m.set_duty(bad)
        assert chip.duty(12) == 0.0
    m.close()


def test_a_gpio_failure_while_running_is_a_motor_error() -> None:
    chip = FakeLgpio()
    m = GpioMotors(DIR_PWM, 3, lib=chip)
    handle = next(iter(chip._handles))
    chip.gpiochip_close(handle)  # the chip went away under us
    with pytest.raises(MotorError, match="gpio write on gpiochip0 failed: unknown handle"):
        m.set_duty((0.2, 0.2, 0.2))
    m.close()  # logs, never raises


# -- start-up errors -----------------------------------------------------------------------


def test_missing_lgpio_is_a_clear_start_up_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "lgpio", None)  # import lgpio -> ImportError
    with pytest.raises(MotorSetupError, match=r"needs the lgpio module.*fleetmap\[pi\]"):
        GpioMotors(DIR_PWM, 3)


def test_lgpio_failing_on_import_is_a_clear_start_up_error() -> None:
    def no_writable_cwd(name: str) -> object:  # what lgpio does in a read-only directory
        raise FileNotFoundError(2, "No such file or directory", ".lgd-nfy-3")

    with pytest.raises(MotorSetupError, match=r"importing lgpio failed: .*\.lgd-nfy-3.*writable"):
        import_lgpio(no_writable_cwd)


@pytest.mark.parametrize(
    ("cfg", "chip", "match"),
    [
        (
            GpioMotorConfig(pwm_pins=(12, 13, 60), dir_pins=(23, 24, 25)),
            FakeLgpio(),
            r"pwm_pins\[2\] = 60: gpiochip0 has only 54 lines \(0..53\)",
        ),
        (
            GpioMotorConfig(pwm_pins=(12, 13, 18), dir_pins=(23, 12, 25)),
            FakeLgpio(),
            r"\[motors.gpio\] pin 12 is used twice: pwm_pins\[0\] and dir_pins\[1\]",
        ),
        (
            GpioMotorConfig(pwm_pins=(12, 13, 18), dir_pins=(23, 24, 25), enable_pin=18),
            FakeLgpio(),
            r"pin 18 is used twice: pwm_pins\[2\] and enable_pin",
        ),
        (
            GpioMotorConfig(pwm_pins=(12, 13, 18), dir_pins=(23, 24, 8)),
            FakeLgpio(busy={8: "spi0 CS0"}),
            r"dir_pins\[2\] = 8: cannot claim GPIO 8 as an output \(GPIO busy\); "
            r"it is held by 'spi0 CS0'",
        ),
        (
            GpioMotorConfig(chip=4, pwm_pins=(12, 13, 18), dir_pins=(23, 24, 25)),
            FakeLgpio(chip=0),
            r"chip = 4: cannot open /dev/gpiochip4 .*'gpio' group",
        ),
        (
            GpioMotorConfig(pwm_pins=(12, 13), dir_pins=(23, 24)),
            FakeLgpio(),
            r"pwm_pins has 2 pins but the base has 3 wheels",
        ),
        (
            GpioMotorConfig(pwm_pins=(12, 13, 18), dir_pins=(23, 24)),
            FakeLgpio(),
            r"dir_pins has 2 pins but pwm_pins has 3",
        ),
    ],
)
def test_wrong_pins_fail_at_start_up_and_release_what_was_claimed(
    cfg: GpioMotorConfig, chip: FakeLgpio, match: str
) -> None:
    with pytest.raises(MotorSetupError, match=match):
        GpioMotors(cfg, 3, lib=chip)
    assert chip.claimed() == [] and chip.open_handles == 0
    assert all(line.level == 0 for line in chip.lines.values())
