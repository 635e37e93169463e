"""Replaying scan logs through the SLAM offline, and writing what a user looks at."""

from robot_agent.replay.outputs import write_outputs
from robot_agent.replay.runner import Replay, replay, slam_config_for

__all__ = ["Replay", "replay", "slam_config_for", "write_outputs"]
