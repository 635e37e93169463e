"""The agent's saved state: one typed record; a file for another robot or a damaged one is
moved aside with a message, never used and never lost."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleetmap.devtools.synthetic.slam_world import OFFICE_TOUR, drive, office
from protocol.statefile import load_state, save_state
from robot_agent.agent import STATE_KIND, STATE_VERSION, AgentState
from robot_agent.config import load_config
from robot_agent.runtime import resume_slam
from robot_agent.slam.config import SlamConfig
from robot_agent.slam.hector import HectorSlam


def _slam() -> HectorSlam:
    slam = HectorSlam(SlamConfig())
    for scan, _ in drive(office(), OFFICE_TOUR[:2], max_scans=12):
        slam.update(scan)
    return slam


def test_the_state_round_trips_through_the_file(tmp_path: Path) -> None:
    cfg = load_config(None, {"robot": {"id": "r7", "state_dir": str(tmp_path)}})
    slam = _slam()
    state = AgentState("r7", slam.state(), 1234.5, "0123abcd", 41)
    save_state(cfg.state_path, STATE_KIND, STATE_VERSION, state.to_dict())
    # the file holds what the previous (untyped) agent wrote, robot_id, slam, saved_at, and
    # the map stream's id and sequence
    assert set(load_state(cfg.state_path, STATE_KIND, STATE_VERSION)) == {
        "robot_id",
        "slam",
        "saved_at",
        "map_id",
        "map_seq",
    }
    resumed, stream, message = resume_slam(cfg)
    assert "resumed" in message
    assert resumed.pose == slam.pose and resumed.scans == slam.scans
    assert stream is not None and stream[0] == "0123abcd" and stream[1] > 41


def test_a_state_from_before_map_ids_resumes_with_a_new_id(tmp_path: Path) -> None:
    cfg = load_config(None, {"robot": {"id": "r7", "state_dir": str(tmp_path)}})
    slam = _slam()
    old = {"robot_id": "r7", "slam": slam.state().to_dict(), "saved_at": 1.0}
    save_state(cfg.state_path, STATE_KIND, STATE_VERSION, old)
    resumed, stream, message = resume_slam(cfg)
    assert resumed.scans == slam.scans and stream is None and "new map id" in message


@pytest.mark.parametrize(
    ("data", "why"),
    [
        ({"robot_id": "r8", "slam": {}, "saved_at": 1.0}, "belongs to robot 'r8'"),
        ({"robot_id": "r7", "saved_at": 1.0}, "no 'slam'"),
        ({"robot_id": "r7", "slam": {"version": 99}, "saved_at": 1.0}, "version 99"),
    ],
)
def test_an_unusable_state_is_moved_aside(tmp_path: Path, data: dict, why: str) -> None:
    cfg = load_config(None, {"robot": {"id": "r7", "state_dir": str(tmp_path)}})
    save_state(cfg.state_path, STATE_KIND, STATE_VERSION, data)
    slam, stream, message = resume_slam(cfg)
    assert slam.scans == 0 and stream is None and why in message and "moved aside" in message
    assert not cfg.state_path.exists() and len(list(tmp_path.iterdir())) == 1
