"""The stream decoders against the device's ground truth, with real-device habits: every
valid sample comes out, exactly, once; the same bytes decode the same whatever the reads."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleetmap.devtools.synthetic.lidar_streams import Stream, device_stream
from robot_agent.hw.rplidar.decode import CapsuleDecoder, StandardNodeDecoder, make_decoder
from robot_agent.hw.rplidar.protocol import AnswerType
from robot_agent.hw.rplidar.revolutions import RevolutionAssembler
from robot_agent.hw.rplidar.samples import Samples
from robot_agent.sim.devices.rplidar import Faults, profile
from robot_agent.sim.devices.rplidar.encoders import encode_nodes
from robot_agent.sim.devices.rplidar.profiles import Habits

# every format each model's emulator speaks and the driver decodes (ultra capsules, the A
# series' Boost/Sensitivity/Stability modes, are not decoded: see README)
MODES = [
    ("A1", 0),
    ("A1", 1),
    ("A2", 0),
    ("A2", 1),
    ("A3", 0),
    ("A3", 1),
    ("C1", 0),
    ("S1", 0),
    ("S2", 0),
    ("S2", 1),
]
# habits well beyond the models' own: the rules must not hinge on their numbers
WILD = Habits(start_lead=(0, 30), invalid_lead_deg=(0.0, 25.0), speed_jitter=0.02)


def decoder_for(model: str, mode_id: int) -> StandardNodeDecoder | CapsuleDecoder:
    """The decoder the driver builds for this mode (the driver's limits)."""
    mode = profile(model).mode(mode_id)
    assert mode is not None
    step = 360.0 * 20.0 * mode.us_per_sample * 1e-6
    return make_decoder(
        mode.answer_type,
        max_step_deg=max(4.0, 4 * step),
        max_diff_deg=min(120.0, max(20.0, 2 * 40 * step)),
    )


def check_against_truth(s: Stream, dec: StandardNodeDecoder | CapsuleDecoder, out: Samples) -> int:
    """Decoded samples are a contiguous run of the measured ones, each exact; the run ends
    where the received bytes do (less what the decoder holds back) and starts at most at
    the capsule decoder's first usable pair. Returns the revolution starts decoded."""
    per, size = dec.samples_per_packet, dec.packet_size
    complete = len(s.data) // size * per
    n = len(out)
    first = complete - dec.held_samples - n
    assert 0 <= first <= (0 if s.answer_type == AnswerType.MEASUREMENT else 4 * per), first
    t_ang, t_dist = s.angle[first : first + n], s.dist[first : first + n]
    valid = t_dist > 0
    assert np.array_equal(out.dist > 0, valid)  # no valid sample lost, none invented
    mm = np.round(t_dist * (4000.0 if s.answer_type == AnswerType.MEASUREMENT else 1000.0))
    got = np.round(out.dist * (4.0 if s.answer_type == AnswerType.MEASUREMENT else 1.0))
    assert np.array_equal(got[valid], mm[valid])
    err = np.abs(np.mod(out.angle[valid] - t_ang[valid] + 180.0, 360.0) - 180.0)
    assert float(err.max(initial=0.0)) < 1e-6
    return int(np.count_nonzero(out.start))


@pytest.mark.parametrize(("model", "mode_id"), MODES)
def test_every_valid_sample_once_and_exact_with_the_models_habits(model: str, mode_id: int) -> None:
    s = device_stream(model, mode_id, seconds=2.0)
    dec = decoder_for(model, mode_id)
    out = dec.feed(s.data)
    starts = check_against_truth(s, dec, out)
    assert abs(starts - s.starts) <= 1, (starts, s.starts)
    st = dec.stats
    assert (st.angle_dropped, st.suspects_dropped, st.check_bit_failures) == (0, 0, 0)
    assert (st.checksum_failures, st.resyncs, st.start_flags_ignored) == (0, 0, 0)


@pytest.mark.parametrize("model", ["A1", "A3"])
def test_standard_nodes_with_habits_far_beyond_the_models(model: str) -> None:
    s = device_stream(model, 0, seconds=3.0, habits=WILD)
    dec = decoder_for(model, 0)
    out = dec.feed(s.data)
    starts = check_against_truth(s, dec, out)
    assert abs(starts - s.starts) <= 1, (starts, s.starts)
    assert dec.stats.angle_dropped == 0


def test_revolutions_open_at_the_early_flag_and_hold_a_whole_turn() -> None:
    s = device_stream("A3", 0, seconds=2.0)
    out = StandardNodeDecoder(max_step_deg=14.4).feed(s.data)
    flagged = out.angle[out.start]
    assert flagged.size >= 5
    # the A3 flags a node before the wrap: every revolution starts there, not at 0°
    assert np.all(flagged > 300.0), flagged
    edges = np.flatnonzero(out.start)
    for a, b in itertools.pairwise(edges):
        valid = out.dist[a:b] > 0
        turn = np.degrees(np.unwrap(np.radians(out.angle[a:b][valid])))
        # one turn, give or take the flag's lead changing from one revolution to the next
        assert np.all(np.diff(turn) > 0) and 350.0 < turn[-1] - turn[0] < 370.0


def nodes(angles: list[float], dist_mm: list[float], s: list[int]) -> bytes:
    q6 = np.round(np.asarray(angles) * 64).astype(np.int64) % 23040
    q2 = np.round(np.asarray(dist_mm) * 4).astype(np.int64)
    return encode_nodes(q6, q2, np.where(q2 > 0, 30, 0), np.asarray(s, dtype=bool))


def test_invalid_nodes_never_decide_a_valid_neighbour() -> None:
    # valid nodes 1° apart; no-return nodes between them report angles 30° ahead
    ang, dist, flag = [], [], []
    for i in range(60):
        ang += [100.0 + i, 100.0 + i + 30.0]
        dist += [1500.0, 0.0]
        flag += [0, 0]
    dec = StandardNodeDecoder(max_step_deg=4.0)
    out = dec.feed(nodes(ang, dist, flag))
    assert np.count_nonzero(out.dist > 0) == 60 - 1  # all valid nodes (one held back)
    assert dec.stats.angle_dropped == 0


def test_a_valid_node_off_the_sequence_is_dropped() -> None:
    ang = [100.0 + i for i in range(30)]
    ang[12] = 250.0  # a misaligned window that passed the bit checks
    dec = StandardNodeDecoder(max_step_deg=4.0)
    out = dec.feed(nodes(ang, [1500.0] * 30, [0] * 30))
    assert dec.stats.angle_dropped == 1 and 250.0 not in out.angle.tolist()


def test_a_flag_far_from_the_mark_is_ignored_and_counted() -> None:
    ang = [float(a % 360) for a in range(0, 900, 2)]
    flag = [1 if a % 360 == 350 or a == 180 + 360 else 0 for a in range(0, 900, 2)]
    dec = StandardNodeDecoder(max_step_deg=4.0)
    out = dec.feed(nodes(ang, [1500.0] * len(ang), flag))
    assert out.angle[out.start].tolist() == [350.0, 350.0]
    assert dec.stats.start_flags_ignored == 1


def split_feed(dec: StandardNodeDecoder | CapsuleDecoder, data: bytes, cuts: list[int]) -> Samples:
    edges = [0, *sorted(set(cuts)), len(data)]
    return Samples.concat([dec.feed(data[a:b]) for a, b in itertools.pairwise(edges)])


def same(a: Samples, b: Samples) -> bool:
    return all(
        np.array_equal(getattr(a, f), getattr(b, f))
        for f in ("angle", "dist", "quality", "start", "reset")
    )


def revolutions(s: Samples) -> list[tuple[float, ...]]:
    asm = RevolutionAssembler(min_points=1)
    revs = asm.push(s, np.arange(len(s), dtype=np.float64) * 1e-3)
    return [tuple(r.angles.tolist() + r.ranges.tolist()) for r in revs]


NOISY = Faults(insert_rate=2e-3, delete_rate=2e-3, seed=11)
STREAMS = {
    name: device_stream(model, mode_id, seconds=0.8, faults=NOISY, habits=habits)
    for name, model, mode_id, habits in [
        ("standard", "A3", 0, WILD),
        ("express", "A2", 1, None),
        ("dense", "S1", 0, None),
    ]
}
DECODER = {"standard": ("A3", 0), "express": ("A2", 1), "dense": ("S1", 0)}


@pytest.mark.parametrize("name", sorted(STREAMS))
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_same_bytes_any_reads_same_revolutions(name: str, data: st.DataObject) -> None:
    s = STREAMS[name]
    whole = decoder_for(*DECODER[name]).feed(s.data)
    cuts = data.draw(st.lists(st.integers(0, len(s.data)), max_size=40))
    parts = split_feed(decoder_for(*DECODER[name]), s.data, cuts)
    assert same(whole, parts)
    assert revolutions(whole) == revolutions(parts)


@pytest.mark.parametrize("name", ["standard", "express"])
def test_same_bytes_split_at_every_boundary(name: str) -> None:
    s = STREAMS[name]
    data = s.data[: 3000 if name == "standard" else 84 * 40]
    whole = decoder_for(*DECODER[name]).feed(data)
    assert len(whole) > 100
    for cut in range(1, len(data)):
        assert same(whole, split_feed(decoder_for(*DECODER[name]), data, [cut])), cut


def test_byte_by_byte_equals_one_read() -> None:
    s = STREAMS["standard"]
    whole = decoder_for("A3", 0).feed(s.data)
    dec = decoder_for("A3", 0)
    one = Samples.concat([dec.feed(s.data[i : i + 1]) for i in range(len(s.data))])
    assert same(whole, one) and not math.isnan(float(one.angle.sum()))


def test_a_small_step_back_is_jitter_and_kept() -> None:
    ang = [100.0 + i for i in range(30)]
    ang[10], ang[11] = 108.5, 108.2  # each a little behind its predecessor
    dec = StandardNodeDecoder(max_step_deg=4.0)
    out = dec.feed(nodes(ang, [1500.0] * 30, [0] * 30))
    assert dec.stats.angle_dropped == 0 and len(out) == 30 - 2
