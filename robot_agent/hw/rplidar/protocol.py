"""The RPLIDAR serial protocol: request packets, response descriptors, single-answer payloads.

Byte layouts follow Slamtec's SDK headers (``sl_lidar_cmd.h``, ``sl_lidar_protocol.h``) and
protocol manual; all multi-byte fields are little-endian. Pure: no I/O. The streaming formats
(standard nodes, express and dense capsules) are decoded in :mod:`~robot_agent.hw.rplidar.decode`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from robot_agent.hw.rplidar.errors import ProtocolViolation

__all__ = [
    "DESCRIPTOR_SIZE",
    "AnswerType",
    "Command",
    "ConfKey",
    "Descriptor",
    "DeviceHealth",
    "DeviceInfo",
    "SampleRate",
    "SendMode",
    "conf_request",
    "encode_descriptor",
    "express_scan_request",
    "parse_descriptor",
    "request",
]

SYNC = 0xA5
ANSWER_SYNC2 = 0x5A
DESCRIPTOR_SIZE = 7
HAS_PAYLOAD = 0x80


class Command(IntEnum):
    STOP = 0x25
    RESET = 0x40
    SCAN = 0x20
    FORCE_SCAN = 0x21
    EXPRESS_SCAN = 0x82
    GET_INFO = 0x50
    GET_HEALTH = 0x52
    GET_SAMPLERATE = 0x59
    GET_LIDAR_CONF = 0x84
    SET_MOTOR_PWM = 0xF0
    MOTOR_SPEED_CTRL = 0xA8
    GET_ACC_BOARD_FLAG = 0xFF


class AnswerType(IntEnum):
    DEVINFO = 0x04
    DEVHEALTH = 0x06
    SAMPLERATE = 0x15
    LIDAR_CONF = 0x20
    ACC_BOARD_FLAG = 0xFF
    MEASUREMENT = 0x81  # standard 5-byte node
    CAPSULED = 0x82  # legacy express capsule
    HQ = 0x83
    ULTRA_CAPSULED = 0x84
    DENSE_CAPSULED = 0x85
    ULTRA_DENSE_CAPSULED = 0x86


class SendMode(IntEnum):
    SINGLE = 0
    MULTIPLE = 1


class ConfKey(IntEnum):
    SCAN_MODE_COUNT = 0x70
    SCAN_MODE_US_PER_SAMPLE = 0x71
    SCAN_MODE_MAX_DISTANCE = 0x74
    SCAN_MODE_ANS_TYPE = 0x75
    SCAN_MODE_TYPICAL = 0x7C
    SCAN_MODE_NAME = 0x7F


# Answer type and payload length of each request that has an answer.
EXPECTED_ANSWER: dict[int, tuple[int, int | None, SendMode]] = {
    Command.GET_INFO: (AnswerType.DEVINFO, 20, SendMode.SINGLE),
    Command.GET_HEALTH: (AnswerType.DEVHEALTH, 3, SendMode.SINGLE),
    Command.GET_SAMPLERATE: (AnswerType.SAMPLERATE, 4, SendMode.SINGLE),
    Command.GET_LIDAR_CONF: (AnswerType.LIDAR_CONF, None, SendMode.SINGLE),
    Command.GET_ACC_BOARD_FLAG: (AnswerType.ACC_BOARD_FLAG, 4, SendMode.SINGLE),
}

# Packet size of each streaming answer type this driver decodes.
STREAM_PACKET_SIZE: dict[int, int] = {
    AnswerType.MEASUREMENT: 5,
    AnswerType.CAPSULED: 84,
    AnswerType.DENSE_CAPSULED: 84,
}
# Streaming types that exist but are not decoded (the SDK's optical model is needed).
UNSUPPORTED_STREAM_SIZE: dict[int, int] = {
    AnswerType.ULTRA_CAPSULED: 132,
    AnswerType.ULTRA_DENSE_CAPSULED: 170,
    AnswerType.HQ: 781,
}


def request(cmd: int, payload: bytes = b"") -> bytes:
    """A request packet: ``A5 cmd [len payload checksum]``; the checksum XORs every byte."""
    if not 0 <= cmd <= 0xFF:
        raise ValueError(f"command 0x{cmd:X} is not one byte")
    if not payload and not cmd & HAS_PAYLOAD:
        return bytes((SYNC, cmd))
    if len(payload) > 0xFF:
        raise ValueError(f"payload of {len(payload)} bytes does not fit the size byte")
    body = bytes((SYNC, cmd, len(payload))) + payload
    check = 0
    for b in body:
        check ^= b
    return body + bytes((check,))


def express_scan_request(mode_id: int, flags: int = 0, param: int = 0) -> bytes:
    """EXPRESS_SCAN for scan mode ``mode_id`` (every mode whose answer type is not 0x81)."""
    return request(Command.EXPRESS_SCAN, struct.pack("<BHH", mode_id, flags, param))


def conf_request(key: int, mode_id: int | None = None) -> bytes:
    """GET_LIDAR_CONF for ``key`` (``mode_id`` for the per-mode keys 0x71..0x7F)."""
    payload = struct.pack("<I", key) + (b"" if mode_id is None else struct.pack("<H", mode_id))
    return request(Command.GET_LIDAR_CONF, payload)


@dataclass(frozen=True)
class Descriptor:
    """A response descriptor: packet length (30 bits), send mode (2 bits), answer type."""

    length: int
    send_mode: int
    answer_type: int

    def describe(self) -> str:
        mode = {0: "single", 1: "multiple"}.get(self.send_mode, f"reserved({self.send_mode})")
        return f"type 0x{self.answer_type:02X}, {self.length} B, {mode}"


def encode_descriptor(length: int, send_mode: int, answer_type: int) -> bytes:
    if not 0 <= length < 1 << 30 or not 0 <= send_mode < 4:
        raise ValueError(f"descriptor length {length} / mode {send_mode} out of range")
    return bytes((SYNC, ANSWER_SYNC2)) + struct.pack("<IB", length | (send_mode << 30), answer_type)


def parse_descriptor(data: bytes) -> Descriptor:
    """Parse 7 bytes starting with ``A5 5A``; raises ProtocolViolation naming the offset."""
    if len(data) != DESCRIPTOR_SIZE:
        raise ProtocolViolation(f"descriptor is {len(data)} bytes, expected {DESCRIPTOR_SIZE}")
    if data[0] != SYNC or data[1] != ANSWER_SYNC2:
        raise ProtocolViolation(
            f"descriptor starts with {data[0]:02X} {data[1]:02X} at offset 0, expected A5 5A"
        )
    size_mode, answer_type = struct.unpack_from("<IB", data, 2)
    return Descriptor(size_mode & 0x3FFFFFFF, size_mode >> 30, answer_type)


@dataclass(frozen=True)
class DeviceInfo:
    model: int
    firmware: tuple[int, int]
    hardware: int
    serial: str

    @property
    def major(self) -> int:
        return self.model >> 4

    @classmethod
    def parse(cls, data: bytes) -> DeviceInfo:
        if len(data) != 20:
            raise ProtocolViolation(f"device info payload is {len(data)} bytes, expected 20")
        model, fw_minor, fw_major, hw = struct.unpack_from("<BBBB", data)
        return cls(model, (fw_major, fw_minor), hw, data[4:20].hex().upper())

    def encode(self) -> bytes:
        serial = bytes.fromhex(self.serial)
        if len(serial) != 16:
            raise ValueError("serial must be 16 bytes (32 hex digits)")
        return struct.pack(
            "<BBBB", self.model, self.firmware[1], self.firmware[0], self.hardware
        ) + (serial)


HEALTH_NAMES = {0: "Good", 1: "Warning", 2: "Error"}


@dataclass(frozen=True)
class DeviceHealth:
    status: int  # 0 Good, 1 Warning, 2 Error (protection stop)
    error_code: int  # little-endian u16, unlike every common Python driver reads it

    @property
    def name(self) -> str:
        return HEALTH_NAMES.get(self.status, f"Unknown({self.status})")

    @classmethod
    def parse(cls, data: bytes) -> DeviceHealth:
        if len(data) != 3:
            raise ProtocolViolation(f"health payload is {len(data)} bytes, expected 3")
        status, code = struct.unpack("<BH", data)
        return cls(status, code)

    def encode(self) -> bytes:
        return struct.pack("<BH", self.status, self.error_code)


@dataclass(frozen=True)
class SampleRate:
    standard_us: int
    express_us: int

    @classmethod
    def parse(cls, data: bytes) -> SampleRate:
        if len(data) != 4:
            raise ProtocolViolation(f"sample rate payload is {len(data)} bytes, expected 4")
        std, exp = struct.unpack("<HH", data)
        return cls(std, exp)

    def encode(self) -> bytes:
        return struct.pack("<HH", self.standard_us, self.express_us)


def parse_conf_answer(key: int, data: bytes) -> bytes:
    """Strip and check the u32 key echo of a GET_LIDAR_CONF answer."""
    if len(data) < 4:
        raise ProtocolViolation(f"lidar conf answer is {len(data)} bytes, expected >= 4")
    (echo,) = struct.unpack_from("<I", data)
    if echo != key:
        raise ProtocolViolation(
            f"lidar conf answer echoes key 0x{echo:X} at offset 0, asked 0x{key:X}"
        )
    return data[4:]
