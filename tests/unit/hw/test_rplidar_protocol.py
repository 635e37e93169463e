"""Request packets, descriptors and payloads byte for byte; decoders against encoders."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.hw.rplidar.decode import CapsuleDecoder, Samples, StandardNodeDecoder
from robot_agent.hw.rplidar.errors import ProtocolViolation
from robot_agent.hw.rplidar.protocol import (
    AnswerType,
    Command,
    ConfKey,
    DeviceHealth,
    DeviceInfo,
    conf_request,
    encode_descriptor,
    express_scan_request,
    parse_conf_answer,
    parse_descriptor,
    request,
)
from robot_agent.sim.devices.rplidar.encoders import encode_dense, encode_express, encode_nodes


@pytest.mark.parametrize(
    ("packet", "hex_"),
    [
        (request(Command.STOP), "A5 25"),
        (request(Command.GET_INFO), "A5 50"),
        (express_scan_request(0), "A5 82 05 00 00 00 00 00 22"),
        (express_scan_request(3), "A5 82 05 03 00 00 00 00 21"),
        (request(Command.SET_MOTOR_PWM, (660).to_bytes(2, "little")), "A5 F0 02 94 02 C1"),
        (request(Command.SET_MOTOR_PWM, b"\0\0"), "A5 F0 02 00 00 57"),
        (request(Command.MOTOR_SPEED_CTRL, (600).to_bytes(2, "little")), "A5 A8 02 58 02 55"),
        (conf_request(ConfKey.SCAN_MODE_COUNT), "A5 84 04 70 00 00 00 55"),
        (conf_request(ConfKey.SCAN_MODE_TYPICAL), "A5 84 04 7C 00 00 00 59"),
        (conf_request(ConfKey.SCAN_MODE_US_PER_SAMPLE, 1), "A5 84 06 71 00 00 00 01 00 57"),
        (request(Command.GET_ACC_BOARD_FLAG, b"\0" * 4), "A5 FF 04 00 00 00 00 5E"),
    ],
)
def test_requests_match_the_manual_examples(packet: bytes, hex_: str) -> None:
    assert packet == bytes.fromhex(hex_)


@pytest.mark.parametrize(
    ("hex_", "length", "mode", "kind"),
    [
        ("A5 5A 14 00 00 00 04", 20, 0, 0x04),
        ("A5 5A 05 00 00 40 81", 5, 1, 0x81),
        ("A5 5A 54 00 00 40 85", 84, 1, 0x85),
        ("A5 5A AA 00 00 40 86", 170, 1, 0x86),
    ],
)
def test_descriptors_round_trip(hex_: str, length: int, mode: int, kind: int) -> None:
    d = parse_descriptor(bytes.fromhex(hex_))
    assert (d.length, d.send_mode, d.answer_type) == (length, mode, kind)
    assert encode_descriptor(length, mode, kind) == bytes.fromhex(hex_)


def test_bad_descriptor_names_the_offset() -> None:
    with pytest.raises(ProtocolViolation, match="offset 0"):
        parse_descriptor(bytes.fromhex("A5 5B 05 00 00 40 81"))
    with pytest.raises(ProtocolViolation, match="7"):
        parse_descriptor(b"\xa5\x5a\x05")


def test_health_error_code_is_little_endian() -> None:
    h = DeviceHealth.parse(bytes.fromhex("02 34 12"))
    assert (h.status, h.name, h.error_code) == (2, "Error", 0x1234)


def test_device_info_and_conf_echo() -> None:
    raw = bytes([0x18, 29, 1, 7]) + bytes(range(16))
    info = DeviceInfo.parse(raw)
    assert (info.major, info.firmware, info.hardware) == (1, (1, 29), 7)
    assert info.encode() == raw
    assert parse_conf_answer(0x70, bytes.fromhex("70 00 00 00 03 00")) == b"\x03\x00"
    with pytest.raises(ProtocolViolation, match="0x7C"):
        parse_conf_answer(0x7C, bytes.fromhex("70 00 00 00 03 00"))


def _standard_stream(n: int = 3000, step: float = 0.9) -> tuple[bytes, np.ndarray]:
    angle = np.round(np.mod(np.arange(n) * step, 360.0) * 64).astype(np.int64) % 23040
    start = np.concatenate([[True], np.diff(angle) < 0])
    dist = (400 + np.arange(n) % 3000).astype(np.int64) * 4
    return encode_nodes(angle, dist, np.full(n, 20), start), angle / 64.0


def test_standard_nodes_decode_in_any_chunking() -> None:
    data, truth = _standard_stream()
    dec = StandardNodeDecoder()
    out = Samples.concat([dec.feed(data[i : i + 7]) for i in range(0, len(data), 7)])
    assert len(out) == truth.size - 2  # the last two nodes wait for their successors
    np.testing.assert_array_equal(out.angle, truth[:-2])
    assert int(out.start.sum()) == int(np.sum(np.diff(truth) < 0)) + 1
    assert dec.stats.resyncs == 0


def test_standard_nodes_resync_after_inserted_and_lost_bytes() -> None:
    data, truth = _standard_stream()
    corrupt = bytearray(data)
    for pos in (5003, 2001, 777):  # insert, delete, insert (from the back: offsets stay)
        if pos == 2001:
            del corrupt[pos]
        else:
            corrupt.insert(pos, 0x5D)
    dec = StandardNodeDecoder()
    out = dec.feed(bytes(corrupt))
    assert dec.stats.resyncs >= 2
    assert len(out) >= truth.size - 10  # a couple of nodes per fault, no more
    assert np.isin(out.angle, truth).all()  # nothing bogus came out


def _capsules(k: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    start = np.round(np.mod(np.arange(k) * 25.0, 360.0) * 64).astype(np.int64)
    dist = np.tile(np.arange(n) * 10 + 300, (k, 1)).astype(np.int64)
    return start, dist


def test_express_offsets_are_unsigned_and_subtracted_as_the_sdk_reads_them() -> None:
    start, dist = _capsules(4, 32)
    offset = np.full((4, 32), 40, dtype=np.int64)  # 5°; top bit set: not a sign bit
    s_bit = np.array([True, False, False, False])
    dec = CapsuleDecoder(AnswerType.CAPSULED)
    out = dec.feed(encode_express(start, s_bit, dist, offset))
    assert len(out) == 3 * 32
    nominal = start[0] / 64.0 + 25.0 * np.arange(32) / 32
    np.testing.assert_allclose(out.angle[:32], np.mod(nominal - 5.0, 360.0))
    np.testing.assert_array_equal(out.dist[:32], dist[0])
    assert out.reset[0]


def test_dense_capsules_and_checksum_rejection() -> None:
    start, dist = _capsules(20, 40)
    s_bit = np.zeros(20, dtype=bool)
    data = bytearray(encode_dense(start, s_bit, dist))
    data[84 * 7 + 30] ^= 0x10  # one flipped bit in capsule 7
    dec = CapsuleDecoder(AnswerType.DENSE_CAPSULED)
    out = dec.feed(bytes(data))
    assert dec.stats.checksum_failures == 1
    assert len(out) == (19 - 2) * 40  # capsules 6 and 7 are lost, the last one waits
    assert np.all(np.isin(out.dist, dist[0]))


@pytest.mark.parametrize("fault", ["insert", "delete"])
def test_capsules_resync_losing_at_most_two(fault: str) -> None:
    start, _ = _capsules(30, 32)
    dist = np.tile(np.arange(32) * 10 + 300, (30, 1)).astype(np.int64)
    clean = encode_express(start, np.zeros(30, dtype=bool), dist, np.zeros((30, 32), np.int64))
    data = bytearray(clean)
    if fault == "insert":
        data.insert(84 * 12 + 40, 0xA5)
    else:
        del data[84 * 12 + 40]

    def decode(b: bytes) -> tuple[Samples, CapsuleDecoder]:
        dec = CapsuleDecoder(AnswerType.CAPSULED)
        return Samples.concat([dec.feed(b[i : i + 100]) for i in range(0, len(b), 100)]), dec

    reference, _ = decode(clean)
    out, dec = decode(bytes(data))
    assert len(reference) - 2 * 32 <= len(out) < len(reference)
    assert dec.stats.resyncs == 1
    assert np.all(np.isin(out.dist, dist[0]))
