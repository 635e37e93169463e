"""The live link (``fleetmap ros2``) and the recorder (``fleetmap record``): a
:class:`~fleetmap.ros2.tap.FleetTap` on the fleet session, drained by one loop that
publishes ROS messages on the ROS side or writes them (and the raw samples) to a bag."""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from fleetmap.ros2.bag import BagWriter
from fleetmap.ros2.fleetview import GLOBAL
from fleetmap.ros2.rosside import RosPublisher
from fleetmap.ros2.tap import FleetTap, Tapped, stream_encoding
from protocol.keys import RosKeys
from protocol.mapfile import grid_to_image, write_png

__all__ = ["Gateway", "Recorder"]

log = logging.getLogger(__name__)
LOOP_S = 0.02


@dataclass
class Gateway:
    """Fleet -> ROS, live. :meth:`step` handles what arrived; :meth:`run` loops."""

    tap: FleetTap
    ros: RosPublisher
    counters: Counter[str] = field(default_factory=Counter)

    def step(self, now: float) -> int:
        n = 0
        for t in self.tap.poll() + self.tap.snapshots(now):
            for out in self.tap.to_ros(t):
                try:
                    self.ros.publish(out)
                except zenoh.ZError as e:
                    self.counters["publish_errors"] += 1
                    log.warning("publishing %s on the ROS side failed: %s", out.topic, e)
                    continue
                self.counters[out.topic] += 1
                n += 1
        return n

    def run(self, stop: threading.Event, duration: float = 0.0) -> None:
        end = time.monotonic() + duration if duration > 0 else float("inf")
        while not stop.is_set() and time.monotonic() < end:
            if self.step(time.monotonic()) == 0:
                stop.wait(LOOP_S)


@dataclass
class Recorder:
    """Fleet -> rosbag2 directory: every sample raw, plus its ROS view where it has one."""

    tap: FleetTap
    bag: BagWriter
    names: RosKeys = field(default_factory=RosKeys)

    def record(self, t: Tapped) -> None:
        enc = stream_encoding(self.tap.keys, t.key, t.encoding)
        self.bag.write_raw(t.key, enc, t.payload, t.kind, t.time_ns)
        for out in self.tap.to_ros(t):
            self.bag.write_ros(self.names.ros_name(out.topic), out.msg, t.time_ns)

    def step(self, now: float) -> int:
        got = self.tap.poll() + self.tap.snapshots(now)
        for t in got:
            self.record(t)
        return len(got)

    def run(self, stop: threading.Event, duration: float = 0.0) -> None:
        end = time.monotonic() + duration if duration > 0 else float("inf")
        while not stop.is_set() and time.monotonic() < end:
            if self.step(time.monotonic()) == 0:
                stop.wait(LOOP_S)
        self.step(time.monotonic())  # what is already queued still goes in

    def write_png(self, path: Path) -> bool:
        """The last global map recorded, as a PNG next to the bag (False: none seen)."""
        grid = self.tap.view.grid(GLOBAL)
        if grid is None or grid.width == 0:
            return False
        write_png(path, grid_to_image(grid))
        return True
