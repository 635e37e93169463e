"""Hector-style scan-matching SLAM in numpy (+ OpenCV for rasterising): no I/O.

slam = HectorSlam(SlamConfig())
result = slam.update(Scan(angles, ranges, times, stamp), odometry=None)
data, resolution, origin_xy = slam.occupancy()
"""

from robot_agent.slam.config import SlamConfig
from robot_agent.slam.hector import HectorSlam
from robot_agent.slam.result import SlamResult
from robot_agent.slam.scan import Scan

__all__ = ["HectorSlam", "Scan", "SlamConfig", "SlamResult"]
