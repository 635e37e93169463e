"""Payloads of the emulated device's single answers, and which mode a scan request starts.

GET_LIDAR_CONF answers follow the SDK's decoding: u32 key echo, then Q8 fixed point for the
sample duration and range, a u8 answer type, ASCII names with a NUL.
"""

from __future__ import annotations

import struct

from robot_agent.hw.rplidar.protocol import AnswerType, ConfKey, DeviceInfo, SampleRate
from robot_agent.sim.devices.rplidar.profiles import DeviceProfile, ModeSpec

__all__ = ["device_info", "express_mode", "lidar_conf", "sample_rate", "standard_mode"]

LEGACY_STANDARD = ModeSpec(0, "Standard", AnswerType.MEASUREMENT, 476.0, 12.0)


def device_info(p: DeviceProfile) -> bytes:
    return DeviceInfo(p.model_byte, p.firmware, p.hardware, p.serial.hex().upper()).encode()


def _first(p: DeviceProfile, answer_type: int) -> ModeSpec | None:
    return next((m for m in p.modes if m.answer_type == answer_type), None)


def standard_mode(p: DeviceProfile) -> ModeSpec:
    """What SCAN / FORCE_SCAN stream: the 0x81 mode (the oldest units' 476 µs otherwise)."""
    return _first(p, AnswerType.MEASUREMENT) or LEGACY_STANDARD


def express_mode(p: DeviceProfile, mode_id: int) -> ModeSpec | None:
    """What EXPRESS_SCAN with ``mode_id`` streams; before GET_LIDAR_CONF existed, mode 0
    is the legacy express scan."""
    if p.has_conf:
        return p.mode(mode_id)
    return _first(p, AnswerType.CAPSULED) if mode_id == 0 else None


def sample_rate(p: DeviceProfile) -> bytes:
    # a dense-only lidar has no legacy scans: it reports its first mode for both
    std = _first(p, AnswerType.MEASUREMENT) or p.modes[0]
    exp = _first(p, AnswerType.CAPSULED) or p.modes[0]
    return SampleRate(int(std.us_per_sample), int(exp.us_per_sample)).encode()


def lidar_conf(p: DeviceProfile, payload: bytes) -> bytes | None:
    """The answer to GET_LIDAR_CONF, or None when the firmware has no such command. An
    unknown key or mode id gets the bare key echo."""
    if not p.has_conf or len(payload) < 4:
        return None
    (key,) = struct.unpack_from("<I", payload)
    mode = p.mode(struct.unpack_from("<H", payload, 4)[0]) if len(payload) >= 6 else None
    data = b""
    if key == ConfKey.SCAN_MODE_COUNT:
        data = struct.pack("<H", len(p.modes))
    elif key == ConfKey.SCAN_MODE_TYPICAL:
        data = struct.pack("<H", p.typical_mode)
    elif mode is not None and key == ConfKey.SCAN_MODE_US_PER_SAMPLE:
        data = struct.pack("<I", round(mode.us_per_sample * 256))
    elif mode is not None and key == ConfKey.SCAN_MODE_MAX_DISTANCE:
        data = struct.pack("<I", round(mode.max_distance_m * 256))
    elif mode is not None and key == ConfKey.SCAN_MODE_ANS_TYPE:
        data = bytes((mode.answer_type,))
    elif mode is not None and key == ConfKey.SCAN_MODE_NAME:
        data = mode.name.encode("ascii") + b"\0"
    return struct.pack("<I", key) + data
