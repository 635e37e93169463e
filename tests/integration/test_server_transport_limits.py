"""The merge server's map intake under a rogue's payloads, on real zenoh sessions: a map
message larger than the map limit is dropped before it is copied or decoded, counted and
named; the robot's real maps still get through."""

from __future__ import annotations

import zenoh

from fleetmap.devtools.loopback import wait_until
from merge_server.transport import MapUpdate, ServerTransport
from protocol.grid import OccupancyGrid
from protocol.gridcodec import MapStreamEncoder
from protocol.keys import Keys
from protocol.wire import MAX_MAP_MESSAGE_BYTES
from tests.conftest import SessionFactory

KEYS = Keys("t")


def test_an_oversized_map_put_is_dropped_undecoded_and_counted(
    open_session: SessionFactory, router: zenoh.Session, router_endpoint: str
) -> None:
    server = ServerTransport(router, KEYS)
    rogue = open_session(mode="client", connect=[router_endpoint])
    key = KEYS.key("robot.map_delta", "r1")
    probe = rogue.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_until(lambda: probe.matching_status.matching)
    enc = MapStreamEncoder("r1", "00000000000000ff")
    real = enc.update(OccupancyGrid.unknown(40, 30, 0.05), 1.0)
    assert real is not None
    probe.put(b"\x00" * (MAX_MAP_MESSAGE_BYTES + 1))  # 16 MiB and a byte: not a map
    probe.put(real.encode())  # the robot's map, right behind it
    got: list[MapUpdate] = []
    assert wait_until(lambda: got.extend(server.map_updates()) is None and got, timeout=20.0)
    assert [(u.robot_id, u.msg.width) for u in got] == [("r1", 40)]
    counters = server.snapshot_counters()
    assert counters["map_oversize"] == 1 and counters["bad_map"] == 1
    assert counters["map_msgs"] == 1  # only the real map counted as received
