"""Stand-in robots for merge-server tests: real zenoh sessions speaking the real protocol
(liveliness token, map deltas, map queryable, poses), driven by the test."""

from __future__ import annotations

import threading
import time

import zenoh

from protocol.grid import OccupancyGrid
from protocol.gridcodec import MapStreamEncoder
from protocol.keys import Keys
from protocol.messages import MapDelta, MapSnapshot, Pose
from protocol.session import declare_publisher, finish_query


class FakeRobot:
    def __init__(
        self, session: zenoh.Session, keys: Keys, robot_id: str, map_id: str = "00000000000000a1"
    ) -> None:
        self.session = session
        self.keys = keys
        self.robot_id = robot_id
        self.enc = MapStreamEncoder(robot_id, map_id)
        self.lock = threading.Lock()
        self.queries = 0
        self.token: zenoh.LivelinessToken | None = None
        self.pub = declare_publisher(session, keys, "robot.map_delta", robot_id)
        self.pose_pub = declare_publisher(session, keys, "robot.pose", robot_id)
        self._q = session.declare_queryable(
            keys.key("robot.map", robot_id), zenoh.handlers.FifoChannel(8), complete=True
        )
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def come_up(self) -> None:
        self.token = self.session.liveliness().declare_token(
            self.keys.key("robot.alive", self.robot_id)
        )

    def go_away(self) -> None:
        if self.token is not None:
            self.token.undeclare()  # type: ignore[no-untyped-call]
            self.token = None

    def update(self, grid: OccupancyGrid, *, send: bool = True) -> MapDelta | MapSnapshot | None:
        with self.lock:
            msg = self.enc.update(grid, time.time())
        if msg is not None and send:
            self.pub.put(msg.encode())
        return msg

    def pose(self, x: float, y: float, theta: float) -> None:
        self.pose_pub.put(Pose(self.robot_id, time.time(), x, y, theta).to_json())

    def _serve(self) -> None:
        while not self._halt.wait(0.01):
            while (q := self._q.try_recv()) is not None:
                with self.lock:
                    snap = self.enc.snapshot(time.time())
                self.queries += 1
                q.reply(self.keys.key("robot.map", self.robot_id), snap.encode())
                finish_query(q)

    def close(self) -> None:
        self._halt.set()
        self._thread.join(2.0)
