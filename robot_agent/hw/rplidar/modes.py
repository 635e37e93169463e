"""Scan modes: what the device offers (asked as the SDK asks) and which one to use."""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass

from robot_agent.hw.rplidar.errors import LidarError, LidarNoAnswer, ProtocolViolation
from robot_agent.hw.rplidar.link import RPLidarLink
from robot_agent.hw.rplidar.protocol import STREAM_PACKET_SIZE, AnswerType, ConfKey, DeviceInfo

__all__ = ["ScanMode", "choose_mode", "query_scan_modes"]

log = logging.getLogger(__name__)
_KIND = {
    "standard": AnswerType.MEASUREMENT,
    "express": AnswerType.CAPSULED,
    "dense": AnswerType.DENSE_CAPSULED,
}


@dataclass(frozen=True)
class ScanMode:
    id: int
    name: str
    answer_type: int
    us_per_sample: float
    max_distance_m: float

    @property
    def decodable(self) -> bool:
        return self.answer_type in STREAM_PACKET_SIZE

    @property
    def samples_per_second(self) -> float:
        return 1e6 / self.us_per_sample if self.us_per_sample > 0 else 0.0


def query_scan_modes(
    link: RPLidarLink, info: DeviceInfo, max_range_m: float
) -> tuple[list[ScanMode], int]:
    """The device's scan modes and the typical one's id, as the SDK finds them: conf
    (new designs or fw >= 1.24), else GET_SAMPLERATE (fw >= 1.17), else legacy."""
    if info.major >= 4 or info.firmware >= (1, 24):
        try:
            return _conf_modes(link)
        except (LidarNoAnswer, ProtocolViolation, struct.error) as e:
            log.info("%s: GET_LIDAR_CONF unusable (%s); asking the sample rate", link.port, e)
    if info.firmware >= (1, 17):
        try:
            rate = link.sample_rate()
            return [
                ScanMode(0, "Standard", AnswerType.MEASUREMENT, rate.standard_us, max_range_m),
                ScanMode(0, "Express", AnswerType.CAPSULED, rate.express_us, max_range_m),
            ], 0
        except LidarNoAnswer:
            log.info("%s: GET_SAMPLERATE unanswered; legacy standard scan only", link.port)
    return [ScanMode(0, "Standard", AnswerType.MEASUREMENT, 476.0, max_range_m)], 0


def _conf_modes(link: RPLidarLink) -> tuple[list[ScanMode], int]:
    (count,) = struct.unpack("<H", link.conf(ConfKey.SCAN_MODE_COUNT)[:2])
    (typical,) = struct.unpack("<H", link.conf(ConfKey.SCAN_MODE_TYPICAL)[:2])
    modes = []
    for i in range(count):
        (us_q8,) = struct.unpack("<I", link.conf(ConfKey.SCAN_MODE_US_PER_SAMPLE, i)[:4])
        (dist_q8,) = struct.unpack("<I", link.conf(ConfKey.SCAN_MODE_MAX_DISTANCE, i)[:4])
        ans = link.conf(ConfKey.SCAN_MODE_ANS_TYPE, i)[0]
        name = link.conf(ConfKey.SCAN_MODE_NAME, i).split(b"\0")[0].decode("ascii", "replace")
        modes.append(ScanMode(i, name, ans, us_q8 / 256.0, dist_q8 / 256.0))
    return modes, typical


def choose_mode(modes: list[ScanMode], typical: int, wanted: str) -> ScanMode:
    """``auto``: the typical mode if this driver decodes it, else the fastest decodable one;
    ``standard`` / ``express`` / ``dense``: the first mode of that format; otherwise a mode
    name (``DenseBoost``) or id."""
    names = ", ".join(f"{m.id}:{m.name}(0x{m.answer_type:02X})" for m in modes)
    usable = [m for m in modes if m.decodable]
    if wanted == "auto":
        # (before GET_LIDAR_CONF, SCAN and EXPRESS_SCAN mode 0 both have id 0: the faster)
        typical_ones = [m for m in usable if m.id == typical] or usable
        best = min(typical_ones, key=lambda m: m.us_per_sample) if typical_ones else None
        if best is None:
            raise LidarError(f"no scan mode this driver decodes among {names}")
        return best
    kind = _KIND.get(wanted.lower())
    for m in usable:
        if (
            (kind is not None and m.answer_type == kind)
            or m.name.lower() == wanted.lower()
            or (wanted.isdigit() and m.id == int(wanted) and kind is None)
        ):
            return m
    raise LidarError(f"scan mode {wanted!r} is not available; the device offers {names}")
