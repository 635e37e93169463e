"""Pick the decoder of a scan stream by the answer type of its descriptor.

Standard nodes (0x81): :mod:`.nodes`; express (0x82) and dense (0x85) capsules:
:mod:`.capsules`. A decoder is fed raw bytes in whatever chunks the serial port
returns and hands back :class:`Samples` (raw device angles: degrees, clockwise).
"""

from robot_agent.hw.rplidar.capsules import CapsuleDecoder
from robot_agent.hw.rplidar.nodes import StandardNodeDecoder
from robot_agent.hw.rplidar.protocol import AnswerType
from robot_agent.hw.rplidar.samples import DecodeStats, Samples

__all__ = ["CapsuleDecoder", "DecodeStats", "Samples", "StandardNodeDecoder", "make_decoder"]


def make_decoder(
    answer_type: int, max_step_deg: float = 12.0, max_diff_deg: float = 90.0
) -> StandardNodeDecoder | CapsuleDecoder:
    if answer_type == AnswerType.MEASUREMENT:
        return StandardNodeDecoder(max_step_deg=max_step_deg)
    if answer_type in (AnswerType.CAPSULED, AnswerType.DENSE_CAPSULED):
        return CapsuleDecoder(answer_type=answer_type, max_diff_deg=max_diff_deg)
    raise ValueError(f"answer type 0x{answer_type:02X} is not a decodable scan format")
