"""Standard 5-byte measurement nodes (answer 0x81), decoded in aligned blocks with numpy.

Nodes carry no checksum. Like Slamtec's SDK, a node must first pass the S/S̄ and C bits (and
angle < 360°); a corrupt spot falls back to a byte-wise hunt for three consecutive valid
nodes, so a lost or extra byte costs a few nodes, and the nodes just before a detected
misalignment are dropped too (a lost byte in their distance field passes every check).

Plausibility is then judged on the raw node sequence alone, so the same bytes decode the
same whatever the read sizes:

- Only valid nodes (distance > 0) are judged by their angle, and only against valid
  neighbours: real devices report no-return nodes at angles that run ahead of the valid ones
  around them (the SDK's ``ascendScanData`` re-spaces their angles for that reason), so an
  invalid node never decides whether a valid one is kept. A valid node is kept when it sits
  within ``max_step_deg`` per raw node ahead of the previous valid node (or up to
  ``max_step_deg`` behind it: the SDK sorts a revolution by angle, valid angles jitter), or
  likewise of the next valid node among the ``SUSPECTS`` nodes held back.
- The start flag (S) opens a revolution where the device puts it, as the SDK takes it: real
  units raise it on a node a little before the angle wraps through 0, so a flag on a node
  within an eighth of a turn of the 0° mark, about a turn after the previous start, is
  believed; any other is a corrupt node's, and is ignored and counted (the node is kept).
  An angle wrap of the valid nodes opens a revolution too (a flag lost to corruption), but
  not within half a turn of the last start, so an early flag and the wrap right after it
  make one revolution.

Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from robot_agent.hw.rplidar.samples import DecodeStats, Samples

__all__ = ["SUSPECTS", "StandardNodeDecoder"]

U8 = NDArray[np.uint8]
I64 = NDArray[np.int64]
NODE = 5
SUSPECTS = 2  # nodes held back: dropped if a misalignment shows up right after; lookahead
HALF_TURN = 180.0  # degrees of rotation between two revolution starts, at least
EIGHTH_TURN = 45.0  # an S flag is believed this close to the 0° mark and to a whole turn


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
    _valid_angle: float = math.nan  # the last valid node's angle (raw sequence)
    _valid_age: int = 0  # raw nodes from it to the next node to decide
    _kept_angle: float = math.nan  # the last kept valid node's angle
    _last_angle: float = math.nan  # the last kept node's angle
    _since_start: float = math.inf  # degrees turned since the last revolution start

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
            self.stats.check_bit_failures += 1
            self.stats.suspects_dropped += suspects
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
        """Keep the nodes of the body (all but the last SUSPECTS, which only serve as
        successors and are decided by the next call) that fit the angle sequence; mark
        revolution starts."""
        m = nodes.shape[0]
        n = m - SUSPECTS
        q6 = (nodes[:, 1].astype(np.int32) >> 1) | (nodes[:, 2].astype(np.int32) << 7)
        ang_all = q6 * (1.0 / 64.0)
        q2_all = nodes[:, 3].astype(np.int32) | (nodes[:, 4].astype(np.int32) << 8)
        valid_all = q2_all > 0
        lim = self.max_step_deg
        ang = ang_all[:n]
        if valid_all.all():  # every node is a valid neighbour: the same rules, fewer steps
            fwd = np.empty(n)
            fwd[0] = ang[0] - self._valid_angle
            np.subtract(ang[1:], ang_all[: n - 1], out=fwd[1:])
            bwd = ang_all[1 : n + 1] - ang
            fwd[fwd < 0] += 360.0
            bwd[bwd < 0] += 360.0
            back = 360.0 - lim  # a step back of up to the limit is jitter, not a misalignment
            keep = (fwd <= lim) | (bwd <= lim) | (fwd >= back) | (bwd >= back)
            first_lim = lim * self._valid_age
            keep[0] |= fwd[0] <= first_lim or first_lim >= HALF_TURN or math.isnan(fwd[0])
            self._valid_angle, self._valid_age = float(ang[n - 1]), 1
            valid = valid_all[:n]
        else:
            keep, valid = self._fits(ang_all, valid_all, n)
        dropped = int(n - np.count_nonzero(keep))
        body = nodes[:n]
        dist = q2_all[:n] * 0.25
        if dropped:
            self.stats.angle_dropped += dropped
            body, ang, valid, dist = body[keep], ang[keep], valid[keep], dist[keep]
        start = self._starts(body, ang, valid)
        self.stats.samples += int(ang.size)
        reset = np.zeros(ang.size, dtype=bool)
        quality = (body[:, 0] >> 2).astype(np.uint8)
        return Samples(ang, dist, quality, start, reset)

    def _fits(
        self, ang_all: NDArray[np.float64], valid_all: NDArray[np.bool_], n: int
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Which body nodes to keep when some are invalid: a valid node is judged against
        the previous valid node and the next one within the lookahead, with the limit
        scaled by the raw nodes between them; invalid nodes are kept (they carry no point)."""
        m = ang_all.size
        idx = np.arange(m, dtype=np.int64)
        # the previous valid node of each body node, in the raw sequence (-1: the carried one)
        last_valid = np.maximum.accumulate(np.where(valid_all, idx, -1))
        prev_i = np.concatenate([[-1], last_valid[: n - 1]])
        from_state = prev_i < 0
        prev_ang = np.where(from_state, self._valid_angle, ang_all[np.maximum(prev_i, 0)])
        gap = np.where(from_state, idx[:n] + self._valid_age, idx[:n] - prev_i)
        # the next valid node within the held-back lookahead
        nxt_all = np.minimum.accumulate(np.where(valid_all, idx, m)[::-1])[::-1]
        next_i = np.concatenate([nxt_all[1:], [m]])[:n]
        ahead = next_i - idx[:n]
        next_ang = ang_all[np.minimum(next_i, m - 1)]
        ang, valid = ang_all[:n], valid_all[:n]
        lim = self.max_step_deg
        fwd_lim = lim * gap
        fwd = np.mod(ang - prev_ang, 360.0)
        bwd = np.mod(next_ang - ang, 360.0)
        back = 360.0 - lim  # a step back of up to the limit is jitter, not a misalignment
        fits = (fwd <= fwd_lim) | (fwd >= back) | (fwd_lim >= HALF_TURN) | np.isnan(prev_ang)
        fits |= (ahead <= SUSPECTS) & ((bwd <= lim * ahead) | (bwd >= back))
        # carry the raw sequence's state to the next call
        lv = int(last_valid[n - 1])
        if lv >= 0:
            self._valid_angle, self._valid_age = float(ang_all[lv]), n - lv
        else:
            self._valid_age += n
        return ~valid | fits, valid

    def _starts(
        self, body: U8, ang: NDArray[np.float64], valid: NDArray[np.bool_]
    ) -> NDArray[np.bool_]:
        """Revolution starts among kept nodes: an S flag, or a wrap of the valid angles.
        Rotation is measured on every kept node as signed steps (-180°..180°), so the few
        degrees a no-return node runs ahead cancel out, and a turn without returns counts."""
        k = ang.size
        if k == 0:
            return np.zeros(0, dtype=bool)
        step = np.empty(k)
        step[0] = ang[0] - self._last_angle
        np.subtract(ang[1:], ang[:-1], out=step[1:])
        all_valid = bool(valid.all())
        if all_valid:  # the previous valid node is the previous node
            wrap = step < -HALF_TURN
            wrap[0] = ang[0] < self._kept_angle - HALF_TURN
        else:
            vi = np.flatnonzero(valid)
            va = ang[vi]
            prev_valid = np.concatenate([[self._kept_angle], va[:-1]])
            wrap = np.zeros(k, dtype=bool)
            wrap[vi] = va < prev_valid - HALF_TURN
        step[step >= HALF_TURN] -= 360.0
        step[step < -HALF_TURN] += 360.0
        if math.isnan(step[0]):
            step[0] = 0.0
        s_flag = (body[:, 0] & 1) == 1
        cand = np.flatnonzero(s_flag | wrap)
        start = np.zeros(k, dtype=bool)
        turned = np.cumsum(step)  # rotation up to each kept node, since this call began
        since0, base, ignored = self._since_start, 0.0, 0
        for c in cand.tolist():
            a = float(ang[c])
            flagged = bool(s_flag[c]) and (a < EIGHTH_TURN or a > 360.0 - EIGHTH_TURN)
            if not flagged and not wrap[c]:
                ignored += 1  # an S flag far from the 0° mark: a corrupt node's
                continue
            t = float(turned[c])
            since = since0 + t - base
            if since >= (360.0 - EIGHTH_TURN if not wrap[c] else HALF_TURN):
                start[c] = True
                since0, base = 0.0, t
            elif not wrap[c] and since >= HALF_TURN:
                ignored += 1
        self.stats.start_flags_ignored += ignored
        if all_valid:
            self._kept_angle = float(ang[-1])
        elif vi.size:
            self._kept_angle = float(va[-1])
        self._last_angle = float(ang[-1])
        self._since_start = since0 + float(turned[-1]) - base
        return start
