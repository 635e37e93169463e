"""Express (0x82, 32 samples) and dense (0x85, 40 samples) capsules of 84 bytes.

Checked by sync nibbles and XOR in aligned blocks with numpy; a bad capsule falls back to a
hunt over every offset (prefix XOR), so an inserted or lost byte costs about two capsules.
A capsule's angles need the next capsule's start angle, so samples come out one capsule
late; pairs whose start-angle step is impossible for a spinning head (S bit mid-stream,
jumps, backward steps, duplicates) are dropped. Express angle offsets are read as the SDK
reads them: an unsigned Q3 value, subtracted. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from robot_agent.hw.rplidar.protocol import AnswerType
from robot_agent.hw.rplidar.samples import DecodeStats, Samples

__all__ = ["CapsuleDecoder"]

U8 = NDArray[np.uint8]
F64 = NDArray[np.float64]
CAPSULE = 84
SEED_HOLD = 64  # capsules held at most while the rotation estimate is not yet set


def _capsules_ok(block: U8) -> NDArray[np.bool_]:
    sync = ((block[:, 0] >> 4) == 0xA) & ((block[:, 1] >> 4) == 0x5)
    check = (block[:, 0] & 0xF) | ((block[:, 1] & 0xF) << 4)
    xor = np.bitwise_xor.reduce(block[:, 2:], axis=1)
    ok: NDArray[np.bool_] = sync & (xor == check)
    return ok


@dataclass
class CapsuleDecoder:
    """Express (0x82) or dense (0x85) capsules. A capsule's angles need the next capsule's
    start angle, so samples come out one capsule late. ``max_diff_deg`` is the largest
    start-angle step between consecutive capsules that a spinning head can make."""

    answer_type: int = AnswerType.CAPSULED
    max_diff_deg: float = 90.0
    stats: DecodeStats = field(default_factory=DecodeStats)
    _buf: bytearray = field(default_factory=bytearray)
    _aligned: bool = True
    # good capsules not yet decoded: the last one (waiting for its successor), or all of a
    # stream's first ones until three plausible steps set the rotation estimate
    _held: NDArray[np.uint8] = field(default_factory=lambda: np.zeros((0, CAPSULE), np.uint8))
    _prev_nominal: float | None = None
    _diff_ema: float | None = None

    packet_size = CAPSULE

    @property
    def buffered_bytes(self) -> int:
        """Bytes of an incomplete packet, received after the newest complete one."""
        return len(self._buf)

    @property
    def held_samples(self) -> int:
        """A capsule's samples come out when the next capsule arrives."""
        return self.samples_per_packet

    @property
    def samples_per_packet(self) -> int:
        return 32 if self.answer_type == AnswerType.CAPSULED else 40

    def feed(self, data: bytes) -> Samples:
        self._buf += data
        arr = np.frombuffer(bytes(self._buf), dtype=np.uint8)
        pos, parts = 0, []
        while arr.size - pos >= CAPSULE:
            if not self._aligned:
                found = self._hunt(arr, pos)
                if found is None:
                    keep = max(pos, arr.size - CAPSULE + 1)
                    self.stats.skipped_bytes += keep - pos
                    pos = keep
                    break
                self.stats.skipped_bytes += found - pos
                self.stats.resyncs += 1
                pos, self._aligned = found, True
            k = (arr.size - pos) // CAPSULE
            block = arr[pos : pos + CAPSULE * k].reshape(k, CAPSULE)
            bad = np.flatnonzero(~_capsules_ok(block))
            r = int(bad[0]) if bad.size else k
            if r:
                parts.append(self._decode(block[:r]))
            pos += CAPSULE * r
            if r < k:
                b = block[r]
                if (b[0] >> 4) == 0xA and (b[1] >> 4) == 0x5:
                    self.stats.checksum_failures += 1
                self._held = self._held[:0]  # the successor is lost: its angles are unknown
                self._aligned = False
                pos += 1
                self.stats.skipped_bytes += 1
        del self._buf[:pos]
        return Samples.concat([p for p in parts if len(p)])

    def _hunt(self, arr: U8, pos: int) -> int | None:
        """First offset >= pos of an 84-byte window with sync nibbles and a matching XOR."""
        a = arr[pos:]
        n = a.size - CAPSULE + 1
        if n <= 0:
            return None
        cand = np.flatnonzero(((a[:n] >> 4) == 0xA) & ((a[1 : n + 1] >> 4) == 0x5))
        if cand.size == 0:
            return None
        px = np.concatenate([[0], np.bitwise_xor.accumulate(a)]).astype(np.uint8)
        xor = px[cand + CAPSULE] ^ px[cand + 2]
        check = (a[cand] & 0xF) | ((a[cand + 1] & 0xF) << 4)
        hits = cand[xor == check]
        return pos + int(hits[0]) if hits.size else None

    def _decode(self, caps: U8) -> Samples:
        seq = np.concatenate([self._held, caps]) if self._held.size else caps
        raw = seq[:, 2].astype(np.int32) | (seq[:, 3].astype(np.int32) << 8)
        start_deg = (raw & 0x7FFF) / 64.0
        s_bit = (raw >> 15) == 1
        first, second = start_deg[:-1], start_deg[1:]
        diff = np.where(first <= second, second - first, 360.0 + second - first)
        if self._diff_ema is None:
            # the rotation estimate: the median of the first three plausible steps; until
            # then hold every capsule, so the outcome does not depend on the reads
            seeds = diff[(diff > 0) & (diff <= self.max_diff_deg)]
            if seeds.size < 3:
                self._held = seq[-SEED_HOLD:].copy()
                return Samples.empty()
            self._diff_ema = float(np.median(seeds[:3]))
        self._held = seq[-1:].copy()
        if seq.shape[0] < 2:
            return Samples.empty()
        usable = (diff > 0) & (diff <= self.max_diff_deg) & ~s_bit[1:] & (first < 360.0)
        usable &= self._speed_consistent(diff, s_bit[1:])
        # S after the first capsule of a stream: "rotation unstable", decoding restarts
        self.stats.capsule_anomalies += int(np.count_nonzero(~usable))
        restart_before = s_bit[:-1]
        idx = np.flatnonzero(usable)
        if idx.size == 0:
            return Samples.empty()
        n = self.samples_per_packet
        k = np.arange(n, dtype=np.float64) / n
        nominal = first[idx, None] + diff[idx, None] * k[None, :]
        if self.answer_type == AnswerType.CAPSULED:
            dist, offset = _express_cabins(seq[idx])
        else:
            dist = seq[idx, 4:].copy().view("<u2").astype(np.float64)
            offset = np.zeros_like(dist)
        nom = np.mod(nominal, 360.0).ravel()
        angle = np.mod(nominal - offset, 360.0).ravel()
        reset = np.zeros(nom.size, dtype=bool)
        reset[::n] = restart_before[idx]
        first_prev = self._prev_nominal if self._prev_nominal is not None else -1.0
        start = nom < np.concatenate([[first_prev], nom[:-1]])
        self._prev_nominal = float(nom[-1])
        dist = dist.ravel()
        quality = np.where(dist > 0, 47, 0).astype(np.uint8)
        self.stats.samples += int(angle.size)
        return Samples(angle, dist, quality, start, reset)

    def _speed_consistent(self, diff: F64, restart: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Compare each step with a running estimate of the rotation step (0.5x..2x), pair
        by pair (the estimate starts as the median of the stream's first three plausible
        steps, so a glitch right at the start cannot set it)."""
        ema = self._diff_ema
        assert ema is not None
        ok = np.ones(diff.size, dtype=bool)
        for i, d in enumerate(diff.tolist()):
            if not 0.5 * ema <= d <= 2.0 * ema:
                ok[i] = False
                ema = 0.95 * ema + 0.05 * min(max(d, 0.5 * ema), 2.0 * ema)  # adapt slowly
            else:
                ema = 0.8 * ema + 0.2 * d
        self._diff_ema = ema
        return ok


def _express_cabins(caps: U8) -> tuple[F64, F64]:
    """Distances (mm) and angle offsets (deg) of express capsules, 32 samples each."""
    cab = caps[:, 4:].reshape(-1, 16, 5)
    d1 = cab[:, :, 0].astype(np.int32) | (cab[:, :, 1].astype(np.int32) << 8)
    d2 = cab[:, :, 2].astype(np.int32) | (cab[:, :, 3].astype(np.int32) << 8)
    off = cab[:, :, 4].astype(np.int32)
    o1 = (off & 0xF) | ((d1 & 0x3) << 4)
    o2 = (off >> 4) | ((d2 & 0x3) << 4)
    dist = np.stack([d1 >> 2, d2 >> 2], axis=2).reshape(caps.shape[0], 32)
    offset = np.stack([o1, o2], axis=2).reshape(caps.shape[0], 32) / 8.0
    return dist.astype(np.float64), offset.astype(np.float64)
