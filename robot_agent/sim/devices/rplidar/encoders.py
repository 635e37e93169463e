"""Byte encoders of the device's measurement formats, the inverse of :mod:`hw.rplidar.decode`.

Built straight from the layouts of the protocol manual: standard 5-byte nodes (0x81),
express capsules (0x82) and dense capsules (0x85). Vectorised: one call encodes many packets.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["encode_dense", "encode_express", "encode_nodes", "framed_empty_packets"]

F64 = NDArray[np.float64]


def encode_nodes(
    angle_q6: NDArray[np.int64],
    dist_q2: NDArray[np.int64],
    quality: NDArray[np.int64],
    start: NDArray[np.bool_],
) -> bytes:
    """Standard nodes; ``angle_q6`` < 23040, ``dist_q2`` < 65536, ``quality`` < 64."""
    n = angle_q6.size
    out = np.empty((n, 5), dtype=np.uint8)
    s = start.astype(np.int64)
    out[:, 0] = (quality << 2) | ((1 - s) << 1) | s
    out[:, 1] = ((angle_q6 & 0x7F) << 1) | 1
    out[:, 2] = angle_q6 >> 7
    out[:, 3] = dist_q2 & 0xFF
    out[:, 4] = dist_q2 >> 8
    return out.tobytes()


def _capsule_header(
    start_q6: NDArray[np.int64], s_bit: NDArray[np.bool_], body: NDArray[np.uint8]
) -> NDArray[np.uint8]:
    k = start_q6.size
    caps = np.empty((k, 84), dtype=np.uint8)
    word = (start_q6 & 0x7FFF) | (s_bit.astype(np.int64) << 15)
    caps[:, 2] = word & 0xFF
    caps[:, 3] = word >> 8
    caps[:, 4:] = body
    check = np.bitwise_xor.reduce(caps[:, 2:], axis=1).astype(np.int64)
    caps[:, 0] = 0xA0 | (check & 0xF)
    caps[:, 1] = 0x50 | (check >> 4)
    return caps


def encode_express(
    start_q6: NDArray[np.int64],
    s_bit: NDArray[np.bool_],
    dist_mm: NDArray[np.int64],
    offset_q3: NDArray[np.int64],
) -> bytes:
    """Express capsules: ``dist_mm`` and ``offset_q3`` (0..63, subtracted by the host) are
    (k, 32); distances up to 16383 mm."""
    k = start_q6.size
    d = (dist_mm << 2) | (offset_q3 >> 4)
    d1, d2 = d[:, 0::2], d[:, 1::2]
    o1, o2 = offset_q3[:, 0::2] & 0xF, offset_q3[:, 1::2] & 0xF
    cab = np.empty((k, 16, 5), dtype=np.uint8)
    cab[:, :, 0] = d1 & 0xFF
    cab[:, :, 1] = d1 >> 8
    cab[:, :, 2] = d2 & 0xFF
    cab[:, :, 3] = d2 >> 8
    cab[:, :, 4] = o1 | (o2 << 4)
    return _capsule_header(start_q6, s_bit, cab.reshape(k, 80)).tobytes()


def encode_dense(
    start_q6: NDArray[np.int64], s_bit: NDArray[np.bool_], dist_mm: NDArray[np.int64]
) -> bytes:
    """Dense capsules: ``dist_mm`` is (k, 40), u16 little-endian each."""
    body = dist_mm.astype("<u2").view(np.uint8).reshape(start_q6.size, 80)
    return _capsule_header(start_q6, s_bit, body).tobytes()


def framed_empty_packets(start_q6: NDArray[np.int64], s_bit: NDArray[np.bool_], size: int) -> bytes:
    """Correctly framed packets of a format whose content the emulator does not model (ultra
    capsules 0x84/0x86): sync nibbles, start angle and XOR right, every measurement 0."""
    k = start_q6.size
    caps = np.zeros((k, size), dtype=np.uint8)
    word = (start_q6 & 0x7FFF) | (s_bit.astype(np.int64) << 15)
    caps[:, 2] = word & 0xFF
    caps[:, 3] = word >> 8
    check = np.bitwise_xor.reduce(caps[:, 2:], axis=1).astype(np.int64)
    caps[:, 0] = 0xA0 | (check & 0xF)
    caps[:, 1] = 0x50 | (check >> 4)
    return caps.tobytes()
