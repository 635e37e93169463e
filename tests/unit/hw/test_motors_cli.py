"""``fleetmap motors`` on the fake chip: pins, spin, twist, off, and its errors."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fleetmap.cli import main

ROBOT_TOML = """
robot_id = "r1"          # other tables of robot.toml are ignored by this command

[drive]
wheel_signs = [1, -1, 1]

[motors]
backend = "gpio"

[motors.gpio]
pwm_pins = [12, 13, 18]
dir_pins = [5, 6, 26]
dir_inv_pins = [16, 20, 21]
enable_pin = 17

[slam]
resolution = 0.05
"""


@pytest.fixture
def robot_toml(tmp_path: Path) -> Path:
    p = tmp_path / "robot.toml"
    p.write_text(ROBOT_TOML)
    return p


def pin_lines(out: str) -> dict[int, tuple[float, float, str]]:
    rows = re.findall(r"GPIO(\d+)\s+duty ([\d.]+) \(peak ([\d.]+)\) (\w+)", out)
    return {int(g): (float(d), float(p), held) for g, d, p, held in rows}


def test_pins_claims_and_releases_everything(
    robot_toml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["motors", "--config", str(robot_toml), "--fake-gpio", "pins"]) == 0
    out = capsys.readouterr().out
    assert "wheel 2 at 120 deg, sign -1: pwm=13 dir=6 dir_inv=20" in out
    pins = pin_lines(out)
    assert set(pins) == {12, 13, 18, 5, 6, 26, 16, 20, 21, 17}
    assert all(duty == 0.0 and held == "released" for duty, _, held in pins.values())


def test_spin_turns_only_that_wheel_in_its_signed_direction(
    robot_toml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["motors", "--config", str(robot_toml), "--fake-gpio", "spin", "2", "--seconds", "0.1"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "duty -0.30" in out and "RIGHT" in out
    pins = pin_lines(out)
    assert pins[13][1] == pytest.approx(0.30)  # wheel 2's PWM ran ...
    assert pins[6][1] == 0.0 and pins[20][1] == 1.0  # ... in reverse (sign -1)
    assert pins[12][1] == 0.0 and pins[18][1] == 0.0  # the others never moved
    assert all(duty == 0.0 and held == "released" for duty, _, held in pins.values())


def test_twist_drives_through_the_controller_and_reports_odometry(
    robot_toml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["motors", "--config", str(robot_toml), "--fake-gpio", "twist", "0.2", "0", "0"]
    assert main([*args, "--seconds", "0.5"]) == 0
    out = capsys.readouterr().out
    x = float(re.search(r"x=([+-][\d.]+) m", out).group(1))  # type: ignore[union-attr]
    assert 0.02 < x < 0.2  # about 0.1 m, less the ramps; a wall clock is involved
    pins = pin_lines(out)
    assert pins[13][1] > 0 and pins[18][1] > 0  # wheels 2 and 3 drive forward motion
    assert all(duty == 0.0 for duty, _, _ in pins.values())


def test_off_leaves_every_pin_low(robot_toml: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["motors", "--config", str(robot_toml), "--fake-gpio", "off"]) == 0
    assert "driven low and released" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("extra", "edit", "match"),
    [
        (["spin", "4"], None, "wheel must be 1..3"),
        (["spin", "1", "--duty", "1.5"], None, r"--duty must be in \(0, 1\]"),
        (["twist", "0.9", "0", "0"], None, "beyond .* max_linear_speed = 0.5"),
        (["twist", "nan", "0", "0"], None, "beyond"),
        (["pins"], ('backend = "gpio"', 'backend = "sim"'), "backend is 'sim'"),
        (["pins"], ("pwm_pins = [12, 13, 18]", "pwm_pins = [12, 13, 99]"), "has only 54 lines"),
        (["pins"], ("[drive]", "[drive]\nbogus = 1"), r"\[drive\]: unknown key"),
    ],
)
def test_bad_input_exits_2_with_a_clear_message(
    robot_toml: Path,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    edit: tuple[str, str] | None,
    match: str,
) -> None:
    if edit is not None:
        robot_toml.write_text(ROBOT_TOML.replace(*edit))
        fake = [] if "sim" in edit[1] else ["--fake-gpio"]
    else:
        fake = ["--fake-gpio"]
    assert main(["motors", "--config", str(robot_toml), *fake, *extra]) == 2
    assert re.search(match, capsys.readouterr().err)


def test_a_missing_config_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["motors", "--config", str(tmp_path / "nope.toml"), "pins"]) == 2
    assert "not found" in capsys.readouterr().err


def test_off_is_a_quiet_no_op_on_a_sim_robot(
    robot_toml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # the unit's ExecStopPost runs `fleetmap motors ... off` on every robot, simulated too
    robot_toml.write_text(ROBOT_TOML.replace('backend = "gpio"', 'backend = "sim"'))
    assert main(["motors", "--config", str(robot_toml), "off"]) == 0
    assert capsys.readouterr() == ("", "")
    # the other actions still say there are no motors to drive
    assert main(["motors", "--config", str(robot_toml), "pins"]) == 2
    assert "no motors to drive" in capsys.readouterr().err
