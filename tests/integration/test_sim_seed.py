"""Simulated robots from one config: the default seed comes from the robot id, so two robots
started from the same file start at different poses; an explicit seed is kept."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

import pytest

from protocol.errors import ConfigError
from robot_agent.config import load_config
from robot_agent.hardware import build_hardware


def start_pose(cfg_path: Path, robot_id: str) -> tuple[float, float, float]:
    cfg = load_config(cfg_path, {"robot": {"id": robot_id}})
    with ExitStack() as stack:
        hw = build_hardware(cfg, stack)
        assert hw.sim is not None
        x, y, th = hw.sim.sim.start_pose
        return (x, y, th)


def test_robots_from_one_config_start_apart_unless_the_seed_is_set(tmp_path: Path) -> None:
    cfg = tmp_path / "sim.toml"
    base = '[lidar]\ndriver = "sim"\n[motors]\nbackend = "sim"\n[sim]\nlidar_link = "direct"\n'
    cfg.write_text(base)
    r1, r2 = start_pose(cfg, "r1"), start_pose(cfg, "r2")
    assert r1 != r2
    assert start_pose(cfg, "r1") == r1  # still reproducible per robot
    cfg.write_text(base + "seed = 7\n")
    assert start_pose(cfg, "r1") == start_pose(cfg, "r2")


def test_a_restarted_simulated_robot_starts_where_it_stood(tmp_path: Path) -> None:
    """[sim] pose_file: the world outlives the agent (a robot killed mid-run restarts at its
    last true pose, not back at ``start``); a missing or broken file falls back to start."""
    pose_file = tmp_path / "pose.txt"
    cfg = tmp_path / "sim.toml"
    cfg.write_text(
        '[lidar]\ndriver = "sim"\n[motors]\nbackend = "sim"\n[sim]\nlidar_link = "direct"\n'
        f'start = [1.5, 2.0, 0.5]\npose_file = "{pose_file}"\n'
    )
    assert start_pose(cfg, "r1") == (1.5, 2.0, 0.5)  # no file yet
    assert pose_file.read_text().split() == ["1.500000", "2.000000", "0.500000"]  # kept
    pose_file.write_text("2.25 1.75 -1.0\n")  # as if it had driven there before dying
    x, y, th = start_pose(cfg, "r1")
    assert (x, y, th) == (2.25, 1.75, -1.0)
    pose_file.write_text("not a pose\n")
    assert start_pose(cfg, "r1") == (1.5, 2.0, 0.5)


def test_a_scheduled_lidar_unplug_is_validated(tmp_path: Path) -> None:
    cfg = tmp_path / "sim.toml"
    base = '[lidar]\ndriver = "sim"\n[motors]\nbackend = "sim"\n[sim]\n'
    for bad, message in (
        ("lidar_unplug = [5.0]\n", "lidar_unplug must be"),
        ("lidar_unplug = [5.0, -1.0]\n", "lidar_unplug must be"),
        ('lidar_unplug = [5.0, 1.0]\nlidar_link = "direct"\n', "needs lidar_link"),
    ):
        cfg.write_text(base + bad)
        with pytest.raises(ConfigError, match=message):
            load_config(cfg)
