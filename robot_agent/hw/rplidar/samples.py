"""What the stream decoders hand out: decoded samples and the counts of what they rejected."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

__all__ = ["DecodeStats", "Samples"]

U8 = NDArray[np.uint8]
F64 = NDArray[np.float64]


@dataclass
class DecodeStats:
    checksum_failures: int = 0  # capsules with good sync nibbles but a wrong XOR
    resyncs: int = 0  # times the packet alignment was lost and found again
    skipped_bytes: int = 0  # bytes thrown away while hunting for alignment
    samples: int = 0  # samples handed out (valid and no-return)
    check_bit_failures: int = 0  # standard-node windows failing S/S̄, C or angle < 360°
    suspects_dropped: int = 0  # standard nodes just before a misalignment
    angle_dropped: int = 0  # valid standard nodes off the angle sequence of valid neighbours
    start_flags_ignored: int = 0  # standard nodes' S flags far from the 0° mark (node kept)
    capsule_anomalies: int = 0  # S mid-stream, angle jumps, duplicates, impossible speed

    @property
    def invalid_nodes(self) -> int:
        """Standard nodes rejected by any check."""
        return self.check_bit_failures + self.suspects_dropped + self.angle_dropped

    def add(self, other: DecodeStats) -> None:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


@dataclass(frozen=True)
class Samples:
    """Decoded samples in measurement order. ``start[i]``: a new revolution begins at i;
    ``reset[i]``: the stream restarted before i, so a revolution in progress is incomplete."""

    angle: F64  # raw device degrees in [0, 360), clockwise
    dist: F64  # mm, 0 = no return
    quality: U8
    start: NDArray[np.bool_]
    reset: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.angle.size)

    @staticmethod
    def empty() -> Samples:
        z = np.zeros(0, dtype=np.float64)
        b = np.zeros(0, dtype=bool)
        return Samples(z, z, np.zeros(0, dtype=np.uint8), b, b)

    @staticmethod
    def concat(parts: list[Samples]) -> Samples:
        if not parts:
            return Samples.empty()
        if len(parts) == 1:
            return parts[0]
        return Samples(
            np.concatenate([p.angle for p in parts]),
            np.concatenate([p.dist for p in parts]),
            np.concatenate([p.quality for p in parts]),
            np.concatenate([p.start for p in parts]),
            np.concatenate([p.reset for p in parts]),
        )
