"""The daemon on each robot: lidar driver, scan-matching SLAM, omni drive, zenoh publishing."""

__version__ = "0.1.0"
