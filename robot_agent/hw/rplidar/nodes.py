"""Standard 5-byte measurement nodes (answer 0x81), decoded in aligned blocks with numpy.

Nodes carry no checksum: besides the S/S̄ and C bits and angle < 360°, a node must sit where
its neighbours say it should (monotonic angle), which rejects misaligned windows; the nodes
just before a detected misalignment are dropped too (a lost byte in their distance field
passes every check). A corrupt spot falls back to a byte-wise hunt for three consecutive
valid nodes, so a lost or extra byte costs a few nodes. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from robot_agent.hw.rplidar.samples import DecodeStats, Samples

__all__ = ["SUSPECTS", "StandardNodeDecoder"]

U8 = NDArray[np.uint8]
NODE = 5
SUSPECTS = 2  # standard nodes held back: dropped if a misalignment shows up right after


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
