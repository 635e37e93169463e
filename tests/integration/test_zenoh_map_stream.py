"""Two in-process zenoh sessions on 127.0.0.1 exchange a snapshot and deltas through the
real keys: the robot publishes deltas and answers its map queryable; a receiver follows."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import zenoh

from fleetmap.devtools.loopback import wait_until
from protocol.errors import SequenceGap
from protocol.grid import OccupancyGrid
from protocol.gridcodec import MapReceiver, MapStreamEncoder
from protocol.keys import Keys
from protocol.mapfile import read_map
from protocol.messages import MapDelta, MapSnapshot
from protocol.session import declare_publisher
from tests.conftest import SessionFactory

DATA = Path(__file__).resolve().parents[1] / "data" / "maps"


def test_snapshot_and_deltas_over_zenoh(
    open_session: SessionFactory, router: zenoh.Session, router_endpoint: str
) -> None:
    keys = Keys("test-fleet")
    full = read_map(DATA / "aws_bookstore" / "map.yaml")
    robot = open_session(mode="client", connect=[router_endpoint])
    viewer = open_session(mode="client", connect=[router_endpoint])

    enc = MapStreamEncoder("r1", "0123456789abcdef")
    lock = threading.Lock()

    def on_query(q: zenoh.Query) -> None:
        with q:
            with lock:
                snap = enc.snapshot(0.0)
            q.reply(keys.key("robot.map", "r1"), snap.encode())

    robot.declare_queryable(keys.key("robot.map", "r1"), on_query, complete=True)
    pub = declare_publisher(robot, keys, "robot.map_delta", "r1")

    # first state before the viewer exists: the viewer must fetch it via the queryable
    h, w = full.data.shape
    data = np.full((h, w), -1, np.int8)
    data[: h // 3] = full.data[: h // 3]
    with lock:
        enc.update(OccupancyGrid(data.copy(), full.resolution, full.origin_x, full.origin_y), 0.0)

    received: list[bytes] = []
    sub = viewer.declare_subscriber(
        keys.wildcard("robot.map_delta"), zenoh.handlers.RingChannel(16)
    )
    assert wait_until(lambda: pub.matching_status.matching)

    rx = MapReceiver()
    replies = list(viewer.get(keys.key("robot.map", "r1"), timeout=5.0))
    assert len(replies) == 1 and replies[0].ok is not None
    rx.on_snapshot(MapSnapshot.decode(replies[0].ok.payload.to_bytes()))
    assert rx.seq == 1

    expected = []
    for k in (2, 3):
        data[: h * k // 3] = full.data[: h * k // 3]
        grid = OccupancyGrid(data.copy(), full.resolution, full.origin_x, full.origin_y)
        with lock:
            msg = enc.update(grid, float(k))
        assert isinstance(msg, MapDelta)
        pub.put(msg.encode())
        expected.append(grid)

    def drain() -> bool:
        while (s := sub.try_recv()) is not None:
            received.append(s.payload.to_bytes())
        return len(received) == 2

    assert wait_until(drain)
    for raw, grid in zip(received, expected, strict=True):
        assert rx.on_delta(MapDelta.decode(raw))
        assert rx.grid is not None and rx.grid.equals(grid)
    assert rx.grid is not None and rx.grid.equals(full)

    # a gap (a delta we never saw) is detected, never applied
    with lock:
        enc.update(
            OccupancyGrid(np.zeros_like(data), full.resolution, full.origin_x, full.origin_y), 5.0
        )
        skipped = enc.update(
            OccupancyGrid(np.full_like(data, 100), full.resolution, full.origin_x, full.origin_y),
            6.0,
        )
    assert isinstance(skipped, MapDelta)
    try:
        rx.on_delta(skipped)
        raise AssertionError("gap not detected")
    except SequenceGap:
        pass
