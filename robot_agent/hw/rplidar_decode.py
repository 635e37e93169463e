"""Vectorised decoders of the RPLIDAR measurement streams, resynchronising on corrupt bytes.

Three formats (answer type of the scan descriptor): standard 5-byte nodes (0x81), express
capsules (0x82, 32 samples in 84 bytes) and dense capsules (0x85, 40 samples in 84 bytes).
A decoder is fed raw bytes in whatever chunks the serial port returns and hands back
:class:`Samples` (raw device angles: degrees, clockwise). Whole aligned blocks are checked
and decoded with numpy at once; only a corrupt spot falls back to a byte-wise hunt for the
next packet boundary, so an inserted or lost byte costs one node or about two capsules.

Standard nodes carry no checksum: besides the S/S̄ and C bits and angle < 360°, a node must
sit where its neighbours say it should (monotonic angle), which rejects misaligned windows.
Capsules are checked by sync nibbles and XOR; angle offsets of express samples are read as
the SDK reads them (unsigned Q3, subtracted). Pure numpy, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from robot_agent.hw.rplidar_protocol import AnswerType

__all__ = ["CapsuleDecoder", "DecodeStats", "Samples", "StandardNodeDecoder", "make_decoder"]

U8 = NDArray[np.uint8]
F64 = NDArray[np.float64]
CAPSULE = 84
NODE = 5
SUSPECTS = 2  # standard nodes held back: dropped if a misalignment shows up right after


@dataclass
class DecodeStats:
    checksum_failures: int = 0  # capsules with good sync nibbles but a wrong XOR
    resyncs: int = 0  # times the packet alignment was lost and found again
    skipped_bytes: int = 0  # bytes thrown away while hunting for alignment
    invalid_nodes: int = 0  # standard nodes rejected by check bits or plausibility
    capsule_anomalies: int = 0  # S mid-stream, angle jumps, duplicates, impossible speed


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


def _node_bits_ok(b0: U8, b1: U8, b2: U8) -> NDArray[np.bool_]:
    angle_q6 = (b1.astype(np.int32) >> 1) | (b2.astype(np.int32) << 7)
    ok: NDArray[np.bool_] = (((b0 ^ (b0 >> 1)) & 1) == 1) & ((b1 & 1) == 1) & (angle_q6 < 23040)
    return ok


@dataclass
class StandardNodeDecoder:
    """Standard 5-byte nodes. ``max_step_deg`` bounds the angle between neighbours."""

    max_step_deg: float = 12.0
    stats: DecodeStats = field(default_factory=DecodeStats)
    _buf: bytearray = field(default_factory=bytearray)
    _aligned: bool = True
    # the last nodes, emitted once their successors show they were aligned
    _tail: NDArray[np.uint8] = field(default_factory=lambda: np.zeros((0, NODE), np.uint8))
    _prev_angle: float | None = None
    _gap: bool = False

    packet_size = NODE
    samples_per_packet = 1
    held_samples = SUSPECTS  # decoded samples lag the newest node by this many

    @property
    def buffered_bytes(self) -> int:
        """Bytes of an incomplete packet, received after the newest complete one."""
        return len(self._buf)

    def feed(self, data: bytes) -> Samples:
        self._buf += data
        arr = np.frombuffer(bytes(self._buf), dtype=np.uint8)
        pos, blocks = 0, [self._tail]
        while arr.size - pos >= NODE:
            if not self._aligned:
                found = self._hunt(arr, pos)
                if found is None:
                    keep = max(pos, arr.size - 3 * NODE + 1)
                    self.stats.skipped_bytes += keep - pos
                    pos = keep
                    break
                self.stats.skipped_bytes += found - pos
                pos, self._aligned = found, True
            k = (arr.size - pos) // NODE
            block = arr[pos : pos + NODE * k].reshape(k, NODE)
            ok = _node_bits_ok(block[:, 0], block[:, 1], block[:, 2])
            bad = np.flatnonzero(~ok)
            if bad.size == 0:
                blocks.append(block)
                pos += NODE * k
                continue
            r = int(bad[0])
            # a lost or extra byte inside the last nodes' distance field passes every check:
            # the nodes just before a misalignment are suspects, drop them too
            good = np.concatenate([*blocks, block[:r]])
            suspects = min(SUSPECTS, good.shape[0])
            blocks = [good[: good.shape[0] - suspects]]
            self.stats.invalid_nodes += 1 + suspects
            self.stats.resyncs += 1
            self._aligned = False
            pos += NODE * r + 1
            self.stats.skipped_bytes += 1
        del self._buf[:pos]
        nodes = np.concatenate(blocks)
        if nodes.shape[0] <= SUSPECTS:
            self._tail = nodes
            return Samples.empty()
        self._tail = nodes[-SUSPECTS:].copy()
        return self._plausible(nodes)

    def _hunt(self, arr: U8, pos: int) -> int | None:
        """First offset >= pos where three consecutive nodes pass the bit checks."""
        n = arr.size - pos - 3 * NODE + 1
        if n <= 0:
            return None
        a = arr[pos:]
        ok = _node_bits_ok(a[:-2], a[1:-1], a[2:])
        run = ok[:n] & ok[NODE : NODE + n] & ok[2 * NODE : 2 * NODE + n]
        hits = np.flatnonzero(run)
        return pos + int(hits[0]) if hits.size else None

    def _plausible(self, nodes: U8) -> Samples:
        """Reject nodes off the monotonic angle sequence; mark revolution starts. The last
        SUSPECTS nodes only serve as successors (they are emitted by the next call)."""
        body = nodes[:-SUSPECTS]
        ang_all = ((nodes[:, 1].astype(np.int32) >> 1) | (nodes[:, 2].astype(np.int32) << 7)) / 64.0
        n = body.shape[0]
        prev = np.concatenate(
            [[self._prev_angle if self._prev_angle is not None else np.nan], ang_all[: n - 1]]
        )
        ang = ang_all[:n]
        nxt = ang_all[1 : n + 1]
        fwd = np.mod(ang - prev, 360.0)
        bwd = np.mod(nxt - ang, 360.0)
        lim = self.max_step_deg
        # a node is kept when it follows its predecessor or leads to its successor closely
        keep = (fwd <= lim) | (bwd <= lim) | np.isnan(prev)
        # an S flag is only plausible at the wrap of the angle
        s_flag = (body[:, 0] & 1) == 1
        wrap = ang < prev - 180.0
        near_zero = (ang < 5.0) | (ang > 355.0)
        keep &= ~s_flag | wrap | near_zero
        self.stats.invalid_nodes += int(np.count_nonzero(~keep))
        body, ang, prev = body[keep], ang[keep], prev[keep]
        if ang.size == 0:
            return Samples.empty()
        prev_kept = np.concatenate(
            [[self._prev_angle if self._prev_angle is not None else np.nan], ang[:-1]]
        )
        start = ((body[:, 0] & 1) == 1) | (ang < prev_kept - 180.0)
        self._prev_angle = float(ang[-1])
        dist = (body[:, 3].astype(np.float64) + 256.0 * body[:, 4]) / 4.0
        reset = np.zeros(ang.size, dtype=bool)
        return Samples(ang, dist, (body[:, 0] >> 2).astype(np.uint8), start, reset)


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
    _pending: NDArray[np.uint8] | None = None  # last good capsule, waiting for its successor
    _prev_nominal: float | None = None
    _diff_ema: float | None = None
    _seed: list[float] = field(default_factory=list)  # first steps, until the median is set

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
                self._pending = None  # its successor is lost: its angles are unknown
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
        if self._pending is not None:
            seq = np.concatenate([self._pending[None, :], caps])
        else:
            seq = caps
        self._pending = caps[-1].copy()
        if seq.shape[0] < 2:
            return Samples.empty()
        raw = seq[:, 2].astype(np.int32) | (seq[:, 3].astype(np.int32) << 8)
        start_deg = (raw & 0x7FFF) / 64.0
        s_bit = (raw >> 15) == 1
        first, second = start_deg[:-1], start_deg[1:]
        diff = np.where(first <= second, second - first, 360.0 + second - first)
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
        return Samples(angle, dist, quality, start, reset)

    def _speed_consistent(self, diff: F64, restart: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Compare each step with a running estimate of the rotation step (0.5x..2x). The
        estimate starts as the median of the first plausible steps, so a glitch right at
        the start of a stream cannot set it."""
        ema = self._diff_ema
        if ema is None:
            self._seed += diff[(diff > 0) & (diff <= self.max_diff_deg)].tolist()
            if len(self._seed) < 3:
                return np.zeros(diff.size, dtype=bool)
            ema = float(np.median(self._seed))
            self._seed.clear()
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


def make_decoder(
    answer_type: int, max_step_deg: float = 12.0, max_diff_deg: float = 90.0
) -> StandardNodeDecoder | CapsuleDecoder:
    if answer_type == AnswerType.MEASUREMENT:
        return StandardNodeDecoder(max_step_deg=max_step_deg)
    if answer_type in (AnswerType.CAPSULED, AnswerType.DENSE_CAPSULED):
        return CapsuleDecoder(answer_type=answer_type, max_diff_deg=max_diff_deg)
    raise ValueError(f"answer type 0x{answer_type:02X} is not a decodable scan format")
