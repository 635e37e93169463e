from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from robot_agent.nav.follower import FollowerLimits, PathFollower
from robot_agent.sim.base import BaseSpec, OmniBase
from tests.unit.sim.worlds import room


def _drive(path: np.ndarray, limits: FollowerLimits, seconds: float = 40.0):  # type: ignore[no-untyped-def]
    base = OmniBase(
        room(block=False), (float(path[0][0]), float(path[0][1]), 0.0), BaseSpec().noiseless
    )
    f = PathFollower(limits)
    f.set_path(path)
    dt = 0.05
    cmds, poses = [], []
    t = 0.0
    while not f.done and t < seconds:
        tw = f.command(base.pose, dt)
        base.set_twist(tw)
        base.step(dt)
        cmds.append((base.pose[2], tw))
        poses.append(base.pose)
        t += dt
    return f, base, cmds, np.array(poses), t


def _deviation(path: np.ndarray, pts: np.ndarray) -> float:
    worst = 0.0
    for p in pts[:, :2]:
        best = math.inf
        for a, b in itertools.pairwise(path):
            ab = b - a
            f = min(max(float((p - a) @ ab) / float(ab @ ab), 0.0), 1.0)
            best = min(best, float(np.hypot(*(a + f * ab - p))))
        worst = max(worst, best)
    return worst


@pytest.mark.parametrize(
    "limits", [FollowerLimits(), FollowerLimits(max_speed=0.3, max_turn_rate=0.8, max_accel=0.3)]
)
def test_the_follower_reaches_the_waypoints_within_its_limits(limits: FollowerLimits) -> None:
    path = np.array([[1.0, 1.0], [4.5, 1.0], [4.5, 3.0], [1.5, 3.0], [1.5, 2.0]])
    f, base, cmds, poses, t = _drive(path, limits)
    assert f.done and t < 40.0
    assert math.dist(base.pose[:2], path[-1]) <= limits.goal_tolerance
    # it passed close to every waypoint (it does not cut corners)
    for wp in path:
        assert np.min(np.hypot(*(poses[:, :2] - wp).T)) < 0.1
    assert _deviation(path, poses) < 0.12
    v_world = []
    for th, tw in cmds:
        speed = math.hypot(tw.vx, tw.vy)
        assert speed <= limits.max_speed + 1e-9
        assert abs(tw.wz) <= limits.max_turn_rate + 1e-9
        c, s = math.cos(th), math.sin(th)
        v_world.append((c * tw.vx - s * tw.vy, s * tw.vx + c * tw.vy, tw.wz))
    vw = np.array(v_world)
    # acceleration limits (commanded; the pose used for the frame moves between commands,
    # hence a small tolerance)
    acc = np.hypot(*np.diff(vw[:, :2], axis=0).T) / 0.05
    assert acc.max() <= limits.max_accel * 1.15
    assert np.abs(np.diff(vw[:, 2])).max() / 0.05 <= limits.max_angular_accel + 1e-6
    # it turned to face its direction of travel at some point (not a crab-only robot)
    assert np.abs(vw[:, 2]).max() > 0.5 * limits.max_turn_rate


def test_a_single_point_path_and_bad_paths() -> None:
    f = PathFollower()
    f.set_path(np.array([[1.0, 2.0]]))
    tw = f.command((1.0, 2.0, 0.0), 0.05)
    assert f.done and (tw.vx, tw.vy) == (0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        f.set_path(np.array([[1.0, float("nan")]]))
    with pytest.raises(ValueError, match="max_speed"):
        FollowerLimits(max_speed=0.0)


def test_after_a_path_it_brakes_to_a_stop() -> None:
    path = np.array([[1.0, 2.0], [3.0, 2.0]])
    f, base, _cmds, _, _ = _drive(path, replace(FollowerLimits(), max_accel=1.0))
    assert f.done
    tw = f.command(base.pose, 0.05)
    speed_after = [math.hypot(tw.vx, tw.vy)]
    for _ in range(40):
        tw = f.command(base.pose, 0.05)
        speed_after.append(math.hypot(tw.vx, tw.vy))
    assert speed_after[-1] == 0.0
