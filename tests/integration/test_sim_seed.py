"""Simulated robots from one config: the default seed comes from the robot id, so two robots
started from the same file start at different poses; an explicit seed is kept."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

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
