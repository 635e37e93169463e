"""The measuring head of the emulated device: samples the scene as the head turns, encodes
packets of the scan mode's format, and injects the stream faults.

Samples are taken every ``us_per_sample`` once the motor has spun up; the raw device angle
turns clockwise at the motor's rate, drifting as a real motor does (the model's
``speed_jitter``). Express samples get the device's per-sample angle offset (dθ, growing at
short range as on the real optics), so the host must subtract it. Standard nodes keep the
model's habits: the S flag a few nodes before the angle wraps, no-return nodes reported at
angles ahead of the head (:class:`~.profiles.Habits`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from robot_agent.hw.rplidar.protocol import AnswerType
from robot_agent.sim.devices.rplidar.encoders import (
    encode_dense,
    encode_express,
    encode_nodes,
    framed_empty_packets,
)
from robot_agent.sim.devices.rplidar.faults import Faults
from robot_agent.sim.devices.rplidar.line import Line
from robot_agent.sim.devices.rplidar.profiles import DeviceProfile, ModeSpec


class ScanHost(Protocol):
    """What a scan needs of the device it runs in (the :class:`DeviceModel`)."""

    profile: DeviceProfile
    scene: Callable[[NDArray[np.float64], float], NDArray[np.float64]]
    scene_span: float
    faults: Faults
    rng: np.random.Generator
    line: Line
    injected: dict[str, int]


__all__ = ["Scanner", "TruthChunk"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
BATCH_S = 0.01  # the longest span of samples evaluated with one scene call
_SAMPLES: dict[int, int] = {
    AnswerType.MEASUREMENT: 1,
    AnswerType.CAPSULED: 32,
    AnswerType.DENSE_CAPSULED: 40,
    AnswerType.ULTRA_CAPSULED: 96,
    AnswerType.ULTRA_DENSE_CAPSULED: 64,
}
_SIZE: dict[int, int] = {AnswerType.ULTRA_CAPSULED: 132, AnswerType.ULTRA_DENSE_CAPSULED: 170}

TruthChunk = tuple[F64, F64, F64]  # sample times, true raw angles (deg), distances (m)


class Scanner:
    def __init__(self, dev: ScanHost, mode: ModeSpec, force: bool, t_start: float) -> None:
        self.dev = dev
        self.mode = mode
        self.force = force
        self.kind = mode.answer_type
        self.n = _SAMPLES.get(self.kind, 32)
        self.dt = mode.us_per_sample * 1e-6
        self.next_t = t_start
        self.hz = 0.0
        self.base_hz = 0.0
        self.drift = 0.0  # relative deviation of the rotation rate (random walk)
        self.habits = dev.profile.habits
        self.lead = self._draw_lead()
        self.ready: float | None = None
        self.phase = float(dev.rng.uniform(0.0, 360.0))
        self.phase_t = t_start
        self.first = True
        self.prev_angle: float | None = None
        self.revolution = 0
        self.packets = 0
        self.nodes = 0
        self._last_nominal: float | None = None
        self.truth: deque[TruthChunk] = deque(maxlen=4000)

    def set_motion(self, t: float, hz: float, ready: float | None) -> None:
        self.phase = float(self.angle_at(np.array([t]))[0])
        self.phase_t = t
        self.base_hz = hz
        self.hz = hz * (1.0 + self.drift)
        self.ready = ready

    def _draw_lead(self) -> int:
        lo, hi = self.habits.start_lead
        return int(self.dev.rng.integers(lo, hi + 1)) if hi > 0 else 0

    def _wander(self, t: float) -> None:
        """The motor's rate drifts: an AR(1) walk per batch, re-phased so angles stay
        continuous."""
        sigma = self.habits.speed_jitter
        if sigma <= 0 or self.base_hz <= 0:
            return
        self.drift = 0.9 * self.drift + 0.436 * sigma * float(self.dev.rng.standard_normal())
        self.phase = float(self.angle_at(np.array([t]))[0])
        self.phase_t = t
        self.hz = self.base_hz * (1.0 + self.drift)

    def angle_at(self, ts: F64) -> F64:
        return np.mod(self.phase + 360.0 * self.hz * (ts - self.phase_t), 360.0)

    def _start_time(self) -> float | None:
        if self.force:
            return self.next_t
        if self.ready is None or self.hz <= 0:
            return None
        return max(self.next_t, self.ready)

    def next_packet_time(self) -> float | None:
        t0 = self._start_time()
        return None if t0 is None else t0 + (self.n - 1) * self.dt

    def run_to(self, t: float) -> None:
        while True:
            t0 = self._start_time()
            if t0 is None:
                self.next_t = max(self.next_t, t)
                return
            if t0 > self.next_t:
                self.next_t, self.first = t0, True  # data (re)starts after spin-up
            span = self.n * self.dt
            m = int((t - self.next_t - (self.n - 1) * self.dt) / span + 1e-9) + 1
            if t < self.next_t + (self.n - 1) * self.dt or m <= 0:
                return
            span_s = max(BATCH_S, self.dev.scene_span)
            if self.dev.scene_span > 0 and t - self.next_t < span_s:
                return  # gather a whole span: one scene call per span (latency <= span)
            batch = min(m, max(1, int(span_s / span)))
            self._wander(self.next_t)
            self._emit(self.next_t, batch)
            self.next_t += batch * span

    # ---- packets ------------------------------------------------------------------------
    def _distances(self, raw_deg: F64, t: float, ts: F64 | None = None) -> F64:
        """Scene distances at raw device angles; a scene that declares
        ``per_sample_times = True`` gets each sample's own time (then long spans stay exact
        for a moving robot), others the span's middle time ``t``."""
        when: F64 | float = t
        per_sample = getattr(self.dev.scene, "per_sample_times", False)
        if per_sample and ts is not None and ts.size == raw_deg.size:
            when = ts.reshape(raw_deg.shape)
        scene: Callable[..., F64] = self.dev.scene  # per-sample scenes also take arrays
        d = np.asarray(scene(-np.radians(raw_deg), when), dtype=np.float64)
        d = np.where(np.isfinite(d) & (d > 0) & (d <= self.mode.max_distance_m), d, 0.0)
        return d.reshape(raw_deg.shape)

    def _emit(self, t0: float, batch: int) -> None:
        n, dt = self.n, self.dt
        ts = t0 + dt * np.arange(batch * n, dtype=np.float64)
        t_mid = float(ts[ts.size // 2])
        if self.kind == AnswerType.MEASUREMENT:
            self._emit_nodes(ts, t_mid)
            return
        starts = t0 + n * dt * np.arange(batch + 1, dtype=np.float64)
        q6 = np.round(self.angle_at(starts) * 64).astype(np.int64) % 23040
        omega, nxt = q6[:-1].copy(), q6[1:]
        diff = np.where(omega <= nxt, nxt - omega, 23040 + nxt - omega) / 64.0
        nominal = omega[:, None] / 64.0 + diff[:, None] * (np.arange(n) / n)[None, :]
        s_bit = np.zeros(batch, dtype=bool)
        numbers = self.packets + np.arange(batch)
        if self.first:
            s_bit[0], self.first = True, False
        f = self.dev.faults
        if f.capsule_s_every:
            s_bit |= numbers % f.capsule_s_every == f.capsule_s_every - 1
        if f.angle_jump_every:
            jump = numbers % f.angle_jump_every == f.angle_jump_every - 1
            omega[jump] = (omega[jump] + 30 * 64) % 23040
        if f.angle_back_every:
            back = numbers % f.angle_back_every == f.angle_back_every - 1
            omega[back] = (omega[back] - round(diff.mean() * 64) - 5 * 64) % 23040
        self.packets += batch
        offset = np.zeros((batch, n), dtype=np.int64)
        if self.kind == AnswerType.CAPSULED:
            d_nom = self._distances(nominal, t_mid, ts)
            off_deg = np.degrees(np.arctan(0.025 / np.maximum(d_nom, 0.1)))
            offset = np.where(d_nom > 0, np.clip(np.round(off_deg * 8), 0, 63), 0).astype(np.int64)
        true = np.mod(nominal - offset / 8.0, 360.0)
        dist = self._distances(true, t_mid, ts)
        dist = self._zero_revolutions(np.mod(nominal, 360.0).ravel(), dist.ravel()).reshape(
            batch, n
        )
        if self.kind == AnswerType.CAPSULED:
            mm = np.minimum(np.round(dist * 1000), 16383).astype(np.int64)
            data = encode_express(omega, s_bit, mm, offset)
        elif self.kind == AnswerType.DENSE_CAPSULED:
            mm = np.minimum(np.round(dist * 1000), 65535).astype(np.int64)
            data = encode_dense(omega, s_bit, mm)
        else:
            data = framed_empty_packets(omega, s_bit, _SIZE.get(self.kind, 132))
            mm = np.zeros((batch, n), dtype=np.int64)
        self.truth.append((ts, true.ravel(), (mm / 1000.0).ravel()))
        size = len(data) // batch
        for j in range(batch):
            packet = data[j * size : (j + 1) * size]
            if f.duplicate_every and (self.packets - batch + j) % f.duplicate_every == (
                f.duplicate_every - 1
            ):
                packet = packet + packet
            self._send(float(ts[(j + 1) * n - 1]), packet)

    def _emit_nodes(self, ts: F64, t_mid: float) -> None:
        raw = self.angle_at(ts)
        q6 = np.round(raw * 64).astype(np.int64) % 23040
        angle = q6 / 64.0
        prev = np.concatenate(
            [[self.prev_angle if self.prev_angle is not None else angle[0]], angle[:-1]]
        )
        wrapped = angle < prev
        start = wrapped
        # the S flag: on the node ``lead`` nodes before the one where the angle wraps
        if self.lead:
            ahead = np.round(self.angle_at(ts + self.lead * self.dt) * 64) % 23040
            behind = np.round(self.angle_at(ts + (self.lead - 1) * self.dt) * 64) % 23040
            start = ahead < behind
        if self.first:
            start[0] = self.first = False
        self.prev_angle = float(angle[-1])
        f = self.dev.faults
        if f.extra_start_every:
            numbers = self.nodes + np.arange(ts.size)
            start |= numbers % f.extra_start_every == f.extra_start_every - 1
        self.nodes += ts.size
        dist = self._zero_revolutions(angle, self._distances(raw, t_mid, ts))
        q2 = np.minimum(np.round(dist * 4000), 65535).astype(np.int64)
        quality = np.where(q2 > 0, np.clip(60 - 3 * dist, 10, 63), 0).astype(np.int64)
        self.truth.append((ts, angle, q2 / 4000.0))
        lo, hi = self.habits.invalid_lead_deg
        if hi > 0:  # no-return nodes: reported at an angle ahead of the head's
            lead = self.dev.rng.uniform(lo, hi, ts.size)
            q6 = np.where(q2 > 0, q6, np.round((angle + lead) * 64).astype(np.int64) % 23040)
        if wrapped.any() and self.habits.start_lead[1] > 0:
            self.lead = self._draw_lead()  # the next revolution's (its wrap is a turn away)
        data = encode_nodes(q6, q2, quality, start)
        for j in range(ts.size):
            self._send(float(ts[j]), data[5 * j : 5 * j + 5])

    def _zero_revolutions(self, nominal: F64, dist: F64) -> F64:
        """Count revolutions at the angle wrap; blank every Nth one if asked to."""
        wraps = np.concatenate([[False], nominal[1:] < nominal[:-1]])
        prev_last = self._last_nominal
        if prev_last is not None and nominal.size and nominal[0] < prev_last:
            wraps[0] = True
        self._last_nominal = float(nominal[-1]) if nominal.size else prev_last
        rev = self.revolution + np.cumsum(wraps)
        self.revolution = int(rev[-1]) if rev.size else self.revolution
        every = self.dev.faults.zero_revolution_every
        if every:
            dist = np.where(rev % every == every - 1, 0.0, dist)
        return dist

    def _send(self, t: float, packet: bytes) -> None:
        f = self.dev.faults
        if f.insert_rate or f.delete_rate or f.flip_rate:
            packet = _corrupt(packet, self.dev)
        self.dev.line.send(t, packet)


def _corrupt(packet: bytes, dev: ScanHost) -> bytes:
    f, rng = dev.faults, dev.rng
    buf = bytearray(packet)
    if f.flip_rate:
        bits = [b for b in range(8) if f.flip_mask >> b & 1]
        hit = rng.random(len(buf)) < f.flip_rate
        if f.flip_offsets:
            allowed = np.zeros(len(buf), dtype=bool)
            allowed[[o for o in f.flip_offsets if o < len(buf)]] = True
            hit &= allowed
        for i in np.flatnonzero(hit).tolist():
            buf[i] ^= 1 << int(bits[int(rng.integers(len(bits)))])
            dev.injected["flips"] = dev.injected.get("flips", 0) + 1
    if f.delete_rate:
        keep = rng.random(len(buf)) >= f.delete_rate
        dev.injected["deletions"] = dev.injected.get("deletions", 0) + int(np.count_nonzero(~keep))
        buf = bytearray(np.frombuffer(bytes(buf), dtype=np.uint8)[keep].tobytes())
    if f.insert_rate:
        where = np.flatnonzero(rng.random(len(buf)) < f.insert_rate)
        if where.size:
            noise = rng.integers(0, 256, where.size, dtype=np.uint8)
            arr = np.insert(np.frombuffer(bytes(buf), dtype=np.uint8), where, noise)
            buf = bytearray(arr.tobytes())
            dev.injected["insertions"] = dev.injected.get("insertions", 0) + int(where.size)
    return bytes(buf)
