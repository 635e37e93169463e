"""The view's zenoh side against a stand-in fleet, read through a scripted WebSocket client:
garbage on every key it follows is counted and survived, a lost map update turns into a
snapshot fetch, and what a browser receives rebuilds the global map exactly."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Origin

from fleetmap.devtools.loopback import wait_until
from fleetmap.devtools.synthetic.view_fleet import KEYS, StandInFleet, sample_grid
from fleetmap.view.command import RunningView, start_view
from fleetmap.view.frames import decode_map_frame
from protocol.grid import OccupancyGrid
from protocol.session import close_quietly
from tests.conftest import SessionFactory


@pytest.fixture
def fleet(open_session: SessionFactory, router_endpoint: str) -> Iterator[StandInFleet]:
    open_session(mode="router", listen=[router_endpoint])
    f = StandInFleet(open_session(mode="client", connect=[router_endpoint]))
    f.publish_global(sample_grid())
    f.start()
    yield f
    f.close()


@pytest.fixture
def view(
    open_session: SessionFactory, router_endpoint: str, fleet: StandInFleet
) -> Iterator[RunningView]:
    session = open_session(mode="client", connect=[router_endpoint])
    v = start_view(session, KEYS, "127.0.0.1", 0, token=None)
    yield v
    v.close()
    close_quietly(session)


class Browser:
    """What a page holds: the global map rebuilt from the frames, and the last JSON ones."""

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        self.grid: np.ndarray | None = None
        self.seq = -1
        self.json: dict[str, dict[str, Any]] = {}

    def pump(self, until: Any, timeout: float = 10.0) -> bool:
        def step() -> bool:
            try:
                msg = self.ws.recv(timeout=0.05)
            except TimeoutError:
                return bool(until(self))
            if isinstance(msg, str):
                m = json.loads(msg)
                self.json[m["t"]] = m
            else:
                head, rects = decode_map_frame(msg)
                if head["src"] == "global":
                    if head["full"]:
                        self.grid = np.full((head["h"], head["w"]), -2, np.int8)
                    assert self.grid is not None
                    for (c, r, w, h), cells in zip(head["rects"], rects, strict=True):
                        self.grid[r : r + h, c : c + w] = cells
                    self.seq = head["seq"]
            return bool(until(self))

        return wait_until(step, timeout, step=0.0)


@contextmanager
def open_browser(view: RunningView) -> Iterator[Browser]:
    with connect(f"ws://127.0.0.1:{view.port}/ws", max_size=None) as ws:
        ws.send(json.dumps({"t": "hello"}))
        yield Browser(ws)


def changed(grid: OccupancyGrid, rows: slice, cols: slice, value: int) -> OccupancyGrid:
    data = grid.data.copy()
    data[rows, cols] = value
    return OccupancyGrid(data, grid.resolution, grid.origin_x, grid.origin_y)


def test_what_a_browser_receives_rebuilds_the_global_map(
    view: RunningView, fleet: StandInFleet
) -> None:
    with open_browser(view) as b:
        assert b.pump(lambda b: b.seq == fleet.enc.seq)
        assert fleet.grid is not None and np.array_equal(b.grid, fleet.grid.data)
        for i in range(3):
            fleet.publish_global(changed(fleet.grid, slice(30 + i, 40), slice(50, 90), 100))
            assert b.pump(lambda b: b.seq == fleet.enc.seq)
            assert np.array_equal(b.grid, fleet.grid.data)
        hello = b.json["hello"]
        assert hello["role"] == "viewer" and hello["can_steer"] is False
        assert b.pump(lambda b: "status" in b.json)
        assert [r["id"] for r in b.json["status"]["robots"]] == ["r1", "r2"]


def test_a_lost_update_is_recovered_from_a_snapshot(view: RunningView, fleet: StandInFleet) -> None:
    with open_browser(view) as b:
        assert b.pump(lambda b: b.seq == fleet.enc.seq)
        assert fleet.grid is not None
        requests = view.feed.snapshot_counters()["snapshot_requests"]
        fleet.publish_global(changed(fleet.grid, slice(10, 20), slice(10, 20), 100), send=False)
        fleet.publish_global(changed(fleet.grid, slice(100, 110), slice(200, 220), 100))
        assert b.pump(lambda b: b.seq == fleet.enc.seq)
        assert np.array_equal(b.grid, fleet.grid.data)
        assert view.feed.snapshot_counters()["snapshot_requests"] > requests


def test_garbage_on_every_followed_key_is_counted_and_survived(
    view: RunningView, fleet: StandInFleet
) -> None:
    with open_browser(view) as b:
        assert b.pump(lambda b: b.seq == fleet.enc.seq)
        s = fleet.session
        garbage = [b"", b"\xff" * 40, b'{"t": "pose"}', json.dumps({"robot_id": "r2"}).encode()]
        keys = [
            KEYS.key("global.map_delta"),
            KEYS.key("robot.map_delta", "r1"),
            KEYS.key("robot.pose", "r1"),
            KEYS.key("global.pose", "r1"),
            KEYS.key("robot.status", "r1"),
            KEYS.key("global.transform", "r1"),
            KEYS.key("global.status"),
        ]
        for key in keys:
            for g in garbage:
                s.put(key, g)

        def bad() -> int:
            return sum(v for k, v in view.feed.snapshot_counters().items() if k.startswith("bad_"))

        assert wait_until(lambda: bad() >= 20)
        assert fleet.grid is not None
        fleet.publish_global(changed(fleet.grid, slice(50, 60), slice(60, 70), 100))
        assert b.pump(lambda b: b.seq == fleet.enc.seq)
        assert np.array_equal(b.grid, fleet.grid.data)
        assert view.healthy()


def test_other_hosts_and_origins_are_refused(view: RunningView, fleet: StandInFleet) -> None:
    url = f"http://127.0.0.1:{view.port}/"
    req = urllib.request.Request(url, headers={"Host": f"rebound.example:{view.port}"})
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=5)
    assert e.value.code == 403
    e.value.close()
    with (
        pytest.raises(InvalidStatus) as refused,
        connect(f"ws://127.0.0.1:{view.port}/ws", origin=Origin("http://elsewhere.example")),
    ):
        pass
    assert refused.value.response.status_code == 403
    assert view.server.counters["refused_host"] == 1
    assert view.server.counters["refused_origin"] == 1
    with urllib.request.urlopen(f"http://localhost:{view.port}/", timeout=5) as r:
        assert r.status == 200
