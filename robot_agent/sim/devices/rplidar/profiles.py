"""What each emulated RPLIDAR model says about itself: info, scan modes, speeds, quirks.

Mode tables follow what Slamtec devices report over GET_LIDAR_CONF (e.g. an A-series unit
at 115200: Standard 2K, Express 4K, Boost 8K; S/C lidars scan in dense capsules).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from robot_agent.hw.rplidar.models import MotorControl, model_spec
from robot_agent.hw.rplidar.protocol import AnswerType

__all__ = ["MANUAL", "PROFILES", "DeviceProfile", "Habits", "ModeSpec", "profile"]


@dataclass(frozen=True)
class ModeSpec:
    id: int
    name: str
    answer_type: int
    us_per_sample: float
    max_distance_m: float


@dataclass(frozen=True)
class Habits:
    """How a real unit's stream departs from the protocol manual (standard nodes; the motor
    jitter applies to every mode). ``start_lead``: the S flag sits on a node this many nodes
    (inclusive range) before the angle wraps through 0; ``invalid_lead_deg``: no-return
    nodes carry an angle this much ahead of where the head was; ``speed_jitter``: relative
    standard deviation of the rotation rate, a slow random walk as a real motor drifts."""

    start_lead: tuple[int, int] = (0, 0)
    invalid_lead_deg: tuple[float, float] = (0.0, 0.0)
    speed_jitter: float = 0.0


MANUAL = Habits()  # the device as the protocol manual reads


@dataclass(frozen=True)
class DeviceProfile:
    model: str
    model_byte: int
    firmware: tuple[int, int]
    hardware: int
    baud: int
    motor: MotorControl
    modes: tuple[ModeSpec, ...]
    typical_mode: int
    rotation_hz: float = 10.0  # at the default PWM/rpm or with DTR cleared
    acc_board_flag: int | None = None  # None: GET_ACC_BOARD_FLAG is not answered
    force_scan: bool = True  # FORCE_SCAN is gone from the S/C protocol (v2.8)
    reset_s: float = 0.05  # deaf time after RESET (the banner comes first)
    banner: bytes = b""
    spin_up_s: float = 0.3
    serial: bytes = field(default=bytes(range(16)))
    habits: Habits = MANUAL

    @property
    def has_conf(self) -> bool:
        """The SDK's rule: new designs (major >= 4) or firmware >= 1.24."""
        return (self.model_byte >> 4) >= 4 or self.firmware >= (1, 24)

    @property
    def has_samplerate(self) -> bool:
        return (self.model_byte >> 4) >= 4 or self.firmware >= (1, 17)

    def mode(self, mode_id: int) -> ModeSpec | None:
        return next((m for m in self.modes if m.id == mode_id), None)


def _banner(fw: tuple[int, int], model: int) -> bytes:
    return b"RP LIDAR System.\r\nFirmware Ver %d.%02d - rc0, HW Ver %d\r\nModel: %d\r\n" % (
        fw[0],
        fw[1],
        7,
        model,
    )


def _a_modes(max_m: float, boost_us: float) -> tuple[ModeSpec, ...]:
    return (
        ModeSpec(0, "Standard", AnswerType.MEASUREMENT, 500.0, max_m),
        ModeSpec(1, "Express", AnswerType.CAPSULED, 250.0, max_m),
        ModeSpec(2, "Boost", AnswerType.ULTRA_CAPSULED, boost_us, max_m),
    )


PROFILES: dict[str, DeviceProfile] = {
    "A1": DeviceProfile(
        "A1",
        0x18,
        (1, 29),
        7,
        115200,
        MotorControl.DTR,
        _a_modes(12.0, 125.0),
        2,
        rotation_hz=5.5,
        banner=_banner((1, 29), 24),
        habits=Habits(start_lead=(0, 2), invalid_lead_deg=(3.0, 7.0), speed_jitter=0.005),
    ),
    "A2": DeviceProfile(
        "A2",
        0x28,
        (1, 27),
        5,
        115200,
        MotorControl.PWM,
        _a_modes(12.0, 125.0),
        2,
        acc_board_flag=1,
        banner=_banner((1, 27), 40),
        habits=Habits(start_lead=(2, 6), invalid_lead_deg=(3.0, 7.0), speed_jitter=0.005),
    ),
    "A3": DeviceProfile(
        "A3",
        0x31,
        (1, 29),
        6,
        256000,
        MotorControl.PWM,
        (
            *_a_modes(25.0, 62.5)[:2],
            ModeSpec(2, "Boost", AnswerType.ULTRA_CAPSULED, 62.5, 25.0),
            ModeSpec(3, "Sensitivity", AnswerType.ULTRA_CAPSULED, 62.5, 25.0),
            ModeSpec(4, "Stability", AnswerType.ULTRA_CAPSULED, 100.0, 25.0),
        ),
        3,
        acc_board_flag=1,
        banner=_banner((1, 29), 49),
        habits=Habits(start_lead=(8, 11), invalid_lead_deg=(5.0, 8.0), speed_jitter=0.005),
    ),
    "C1": DeviceProfile(
        "C1",
        0x41,
        (1, 2),
        18,
        460800,
        MotorControl.RPM,
        (ModeSpec(0, "Standard", AnswerType.DENSE_CAPSULED, 200.0, 12.0),),
        0,
        acc_board_flag=0,
        force_scan=False,
        habits=Habits(speed_jitter=0.005),
    ),
    "S1": DeviceProfile(
        "S1",
        0x61,
        (1, 2),
        18,
        256000,
        MotorControl.RPM,
        (ModeSpec(0, "Standard", AnswerType.DENSE_CAPSULED, 108.0, 40.0),),
        0,
        force_scan=False,
        reset_s=1.0,
        habits=Habits(speed_jitter=0.005),
    ),
    "S2": DeviceProfile(
        "S2",
        0x71,
        (1, 2),
        18,
        1000000,
        MotorControl.RPM,
        (
            ModeSpec(0, "Standard", AnswerType.DENSE_CAPSULED, 31.25, 30.0),
            ModeSpec(1, "DenseBoost", AnswerType.DENSE_CAPSULED, 31.25, 30.0),
        ),
        1,
        force_scan=False,
        reset_s=1.0,
        habits=Habits(speed_jitter=0.005),
    ),
}


def profile(model: str, **overrides: object) -> DeviceProfile:
    """The profile of ``model`` (A1, A2, A3, C1, S1, S2), with fields replaced by overrides
    (e.g. ``firmware=(1, 20)`` for a unit that predates GET_LIDAR_CONF)."""
    spec = model_spec(model)
    base = PROFILES.get(spec.name)
    if base is None:
        raise ValueError(f"no emulator profile for model {model!r}; known: {', '.join(PROFILES)}")
    return replace(base, **overrides) if overrides else base  # type: ignore[arg-type]
