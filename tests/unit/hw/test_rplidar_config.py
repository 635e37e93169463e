"""Mode choice and constructor validation of the driver."""

from __future__ import annotations

import pytest

from robot_agent.hw.rplidar.driver import RPLidar
from robot_agent.hw.rplidar.errors import LidarError
from robot_agent.hw.rplidar.modes import ScanMode, choose_mode

A1 = [
    ScanMode(0, "Standard", 0x81, 500.0, 12.0),
    ScanMode(1, "Express", 0x82, 250.0, 12.0),
    ScanMode(2, "Boost", 0x84, 125.0, 12.0),
]
S2 = [ScanMode(0, "Standard", 0x85, 31.25, 30.0), ScanMode(1, "DenseBoost", 0x85, 31.25, 30.0)]


def test_auto_is_the_typical_mode_or_the_fastest_decodable() -> None:
    assert choose_mode(A1, 2, "auto").name == "Express"  # Boost is an ultra format
    assert choose_mode(S2, 1, "auto").name == "DenseBoost"
    assert choose_mode(A1, 0, "auto").name == "Standard"  # typical means typical
    legacy = [ScanMode(0, "Standard", 0x81, 476.0, 12.0), ScanMode(0, "Express", 0x82, 238, 12)]
    assert choose_mode(legacy, 0, "auto").name == "Express"  # both id 0 before conf


@pytest.mark.parametrize(
    ("wanted", "name"),
    [("standard", "Standard"), ("express", "Express"), ("Express", "Express"), ("0", "Standard")],
)
def test_modes_by_format_name_or_id(wanted: str, name: str) -> None:
    assert choose_mode(A1, 2, wanted).name == name


def test_unavailable_modes_say_what_the_device_offers() -> None:
    with pytest.raises(LidarError, match=r"'dense' is not available.*1:Express\(0x82\)"):
        choose_mode(A1, 2, "dense")
    with pytest.raises(LidarError, match="no scan mode this driver decodes"):
        choose_mode([A1[2]], 2, "auto")


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"model": "X9"}, "unknown RPLIDAR model"),
        ({"min_range": -1.0}, "min_range"),
        ({"max_range": 0.1}, "max_range"),
        ({"motor": "magic"}, "motor"),
        ({"motor_pwm": 2000}, "motor_pwm"),
        ({"watchdog_s": 0.0}, "watchdog_s"),
        ({"baud": -5}, "baud"),
    ],
)
def test_bad_settings_name_the_setting(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        RPLidar("/dev/rplidar", **kwargs)  # type: ignore[arg-type]


def test_autobaud_order_starts_with_the_models_rate() -> None:
    assert RPLidar("/dev/x", model="S2", autobaud=True).bauds == [1000000, 115200, 256000, 460800]
    assert RPLidar("/dev/x", model="A2M7").bauds == [256000]
