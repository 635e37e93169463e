"""The stamp guard: which gaps between scan stamps the motion model may believe."""

from __future__ import annotations

import math

import pytest

from fleetmap.devtools.synthetic.slam_world import lidar_scan, office
from robot_agent.slam.hector import HectorSlam
from robot_agent.slam.stamps import StampGuard


def steady(guard: StampGuard, n: int, period: float = 0.2, t0: float = 100.0) -> float:
    t = t0
    for _ in range(n):
        guard.check(t, 0.9 * period)
        t += period
    return t - period


def test_a_steady_stream_is_believed() -> None:
    g = StampGuard()
    assert g.check(5.0) is None  # the first scan has no gap
    for k in range(1, 40):
        iv = g.check(5.0 + 0.2 * k + (0.008 if k % 2 else -0.008), 0.18)
        assert iv is not None and iv.fault is None and iv.dt == pytest.approx(iv.gap)
    assert g.total_faults == 0
    assert g.period == pytest.approx(0.2, abs=0.017)


@pytest.mark.parametrize(
    ("step", "fault"),
    [(0.0, "non_positive"), (-0.7, "non_positive"), (0.03, "too_short"), (2.5, "off_median")],
)
def test_a_bad_gap_is_counted_and_replaced_by_the_period(step: float, fault: str) -> None:
    g = StampGuard()
    t = steady(g, 20)
    iv = g.check(t + step, 0.18)
    assert iv is not None and iv.fault == fault
    assert iv.dt == pytest.approx(0.2)
    assert g.faults[fault] == 1 and g.total_faults == 1
    # a stamp that says nothing about the time bounds nothing; a long one may be a pause
    assert iv.possible == (pytest.approx(2.5) if fault == "off_median" else math.inf)
    nxt = g.check(t + step + 0.2, 0.18)  # the stream goes on from the new stamp
    assert nxt is not None and nxt.fault is None


@pytest.mark.parametrize("dropped", [1, 2, 5, 15])
def test_dropped_scans_are_consistent_with_the_scan_rate(dropped: int) -> None:
    g = StampGuard()
    t = steady(g, 20)
    iv = g.check(t + 0.2 * (dropped + 1) + 0.02, 0.18)
    assert iv is not None and iv.fault is None
    assert iv.dt == pytest.approx(0.2 * (dropped + 1) + 0.02)
    half = g.check(iv.gap + t + 0.2 * 2.5, 0.18)  # two and a half periods: no rate
    assert half is not None and half.fault == "off_median"


def test_random_gaps_have_no_rate() -> None:
    g = StampGuard()
    t = 0.0
    faults = 0
    for k in range(60):
        t += (0.5, 1.9, 0.8, 1.4, 0.6)[k % 5]
        iv = g.check(t)
        faults += iv is not None and iv.fault == "unsteady"
    assert faults > 40
    assert g.faults["unsteady"] == faults


def test_the_guard_survives_a_state_round_trip() -> None:
    slam = HectorSlam()
    walls = office()
    for k in range(12):
        slam.update(lidar_scan(walls, (0.02 * k, 0.0, 0.0), stamp=0.2 * k if k != 6 else 0.0))
    assert slam.stamp_faults()["non_positive"] >= 1
    again = HectorSlam.from_state_dict(slam.state_dict())
    assert again.stamp_faults() == slam.stamp_faults()
    assert again._stamps.period == pytest.approx(slam._stamps.period)
    assert again._time == pytest.approx(slam._time)
    state = slam.state_dict()
    del state["stamps"]  # a state saved before the guard existed still loads
    assert HectorSlam.from_state_dict(state).stamp_faults()["non_positive"] == 0
