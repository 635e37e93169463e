"""The fleet's access control, proven on real zenoh sessions (usrpwd identities).

Setup as deployed: the router is the shipped router-lan.json5 with the block that
``fleetmap acl --auth usrpwd --robots r1,r2`` writes, the merge server is the router session
itself, robots run the real :class:`robot_agent.transport.AgentTransport` on the shipped
robot-lan.json5, operators and viewers use operator-lan.json5 / viewer-lan.json5.

A denied put returns normally and is dropped silently, so each "not delivered" is shown
against a positive control in the same test: after the denied attempts, the sender is
flushed (the router has processed all it sent), then an authorised sender's message is
delivered on the same path; had the denied one passed, it would have arrived first.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from fleetmap.devtools.loopback import wait_until
from protocol.grid import OccupancyGrid
from protocol.gridcodec import MapStreamEncoder
from protocol.messages import MapSnapshot, Pose, RobotStatus, VelocityCommand
from protocol.session import SessionError, qos
from robot_agent.transport import AgentTransport
from tests.deploy.fleet import KEYS, SecureFleet, usrpwd_fleet

CMD_VEL = qos("robot.cmd_vel")


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[SecureFleet]:
    yield from usrpwd_fleet(tmp_path)


def agent(fleet: SecureFleet, rid: str) -> AgentTransport:
    return AgentTransport(fleet.client(rid), KEYS, rid)


def drive(session: zenoh.Session, rid: str, source: str, seq: int) -> None:
    cmd = VelocityCommand(0.1, 0.0, 0.0, 1.0, source, seq)
    session.put(KEYS.key("robot.cmd_vel", rid), cmd.encode(), **CMD_VEL)


def snapshot_of(rid: str) -> MapSnapshot:
    enc = MapStreamEncoder(rid, "0123456789abcdef")
    grid = OccupancyGrid.unknown(8, 6, 0.05)
    grid.data[2:4, 2:5] = 100
    enc.update(grid, 1.0)
    return enc.snapshot(1.0)


class MapServers:
    """What the agents' map threads do: answer pending map queries with a real snapshot."""

    def __init__(self, *agents: AgentTransport) -> None:
        self.agents = agents
        self.answered: set[str] = set()

    def __call__(self) -> bool:
        """Answer what is pending; True once every agent has answered (for wait_until)."""
        for a in self.agents:
            for q in a.pending_map_queries():
                a.answer_map_query(q, snapshot_of(a.robot_id))
                self.answered.add(a.robot_id)
        return self.answered == {a.robot_id for a in self.agents}


def test_only_the_server_and_operators_can_drive_a_robot(fleet: SecureFleet) -> None:
    r1 = agent(fleet, "r1")
    r2 = fleet.client("r2")
    viewer = fleet.client("viewer")
    operator = fleet.client("operator")
    server_client = fleet.client("merge-server")
    received: list[str] = []

    def delivered(n: int) -> bool:
        cmd = r1.latest_command()
        if cmd is not None:
            received.append(cmd.source)
        return r1.snapshot_counters().get("cmd_vel_received", 0) >= n

    probe = operator.declare_publisher(KEYS.key("robot.cmd_vel", "r1"), **CMD_VEL)
    assert wait_until(lambda: probe.matching_status.matching)
    allowed = [(operator, "operator"), (fleet.router, "merge-server"), (server_client, "server")]
    for n, (sender, name) in enumerate(allowed, 1):
        for intruder, who in ((viewer, "viewer"), (r2, "r2")):
            drive(intruder, "r1", who, n)
            fleet.flush(intruder)
        drive(sender, "r1", name, n)
        assert wait_until(lambda n=n: delivered(n)), f"{name}'s command did not arrive"
        assert received[-1] == name
    assert r1.snapshot_counters()["cmd_vel_received"] == len(allowed)
    assert "viewer" not in received and "r2" not in received


def test_a_robot_cannot_publish_serve_or_announce_as_another(fleet: SecureFleet) -> None:
    server = fleet.router
    everything = server.declare_subscriber(KEYS.everything(), zenoh.handlers.FifoChannel(64))
    r2_session = fleet.client("r2")
    # r2 impersonates r1 before r1 is even up: data, a map queryable, a presence token
    spoof_pose = r2_session.declare_publisher(KEYS.key("robot.pose", "r1"), **qos("robot.pose"))
    spoof_pose.put(Pose("r1", 1.0, 9.0, 9.0, 0.0).to_json())
    r2_session.put(
        KEYS.key("robot.status", "r1"),
        RobotStatus("r1", 1.0, "mapping", 1.0, "spoof").to_json(),
        **qos("robot.status"),
    )
    r2_session.put(KEYS.key("robot.map_delta", "r1"), b"spoof map", **qos("robot.map_delta"))
    r2_session.delete(KEYS.key("robot.status", "r1"))

    def spoof_map(q: zenoh.Query) -> None:
        q.reply(KEYS.key("robot.map", "r1"), b"spoof snapshot")

    r2_session.declare_queryable(KEYS.key("robot.map", "r1"), spoof_map)
    r2_session.liveliness().declare_token(KEYS.key("robot.alive", "r1"))
    fleet.flush(r2_session)

    # positive controls: r2 speaks for itself, and r1 (once up) for itself
    r2 = AgentTransport(r2_session, KEYS, "r2")
    r1 = agent(fleet, "r1")
    seen: list[tuple[str, str, str]] = []

    def got(key: str) -> bool:
        while (s := everything.try_recv()) is not None:
            seen.append((str(s.key_expr), str(s.kind), s.payload.to_bytes().decode()))
        return any(k == key for k, _, _ in seen)

    def published(rid: str) -> bool:
        a = r1 if rid == "r1" else r2
        a.publish_pose(Pose(rid, 2.0, 0.5, 0.5, 0.0))
        a.publish_status(RobotStatus(rid, 2.0, "mapping", 2.0, "0.1.0"))
        return got(KEYS.key("robot.pose", rid)) and got(KEYS.key("robot.status", rid))

    assert wait_until(lambda: published("r2"))
    assert wait_until(lambda: published("r1"))
    assert not any("9.0" in v or "spoof" in v or "DELETE" in kind for _, kind, v in seen), seen

    replies = server.get(KEYS.wildcard("robot.map"), timeout=5.0)
    assert wait_until(MapServers(r1, r2))
    payloads = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
    sources = sorted(MapSnapshot.decode(p).source for p in payloads if p != b"spoof snapshot")
    assert sources == ["r1", "r2"]
    assert b"spoof snapshot" not in payloads

    alive = server.liveliness().get(KEYS.wildcard("robot.alive"), timeout=2.0)
    tokens = sorted(str(r.ok.key_expr) for r in alive if r.ok is not None)
    assert tokens == [KEYS.key("robot.alive", "r1"), KEYS.key("robot.alive", "r2")]
    r1.close()
    # with r1 gone, r2's token for r1 must not keep r1 "alive"
    assert wait_until(
        lambda: (
            [
                str(r.ok.key_expr)
                for r in server.liveliness().get(KEYS.wildcard("robot.alive"), timeout=2.0)
                if r.ok is not None
            ]
            == [KEYS.key("robot.alive", "r2")]
        )
    )


def test_a_robot_cannot_read_another_robots_streams(fleet: SecureFleet) -> None:
    r1 = agent(fleet, "r1")
    r2_session = fleet.client("r2")
    spy = r2_session.declare_subscriber(
        KEYS.key("robot.pose", "r1"), zenoh.handlers.FifoChannel(16)
    )
    own = r2_session.declare_subscriber(KEYS.key("global.status"), zenoh.handlers.FifoChannel(16))
    fleet.flush(r2_session)
    server_pub = fleet.router.declare_publisher(KEYS.key("global.status"))
    assert wait_until(lambda: server_pub.matching_status.matching)
    r1.publish_pose(Pose("r1", 1.0, 1.0, 1.0, 0.0))
    fleet.flush(r1.session)
    # the router's global status (positive control) reaches r2 after r1's pose was routed
    server_pub.put(b'{"control": true}')
    assert wait_until(lambda: own.try_recv() is not None)
    assert spy.try_recv() is None


def test_the_viewer_reads_maps_status_and_presence(fleet: SecureFleet) -> None:
    r1 = agent(fleet, "r1")
    viewer = fleet.client("viewer")
    statuses = viewer.declare_subscriber(
        KEYS.wildcard("robot.status"), zenoh.handlers.FifoChannel(16)
    )

    def status_arrived() -> bool:
        r1.publish_status(RobotStatus("r1", 1.0, "mapping", 1.0, "0.1.0"))
        return statuses.try_recv() is not None

    assert wait_until(status_arrived)

    replies = viewer.get(KEYS.wildcard("robot.map"), timeout=5.0)
    assert wait_until(MapServers(r1))
    snaps = [MapSnapshot.decode(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
    assert [s.source for s in snaps] == ["r1"]

    alive = viewer.liveliness().get(KEYS.wildcard("robot.alive"), timeout=2.0)
    assert [str(r.ok.key_expr) for r in alive if r.ok is not None] == [
        KEYS.key("robot.alive", "r1")
    ]
    fleet.flush(viewer)  # the global map queryable answers the viewer too


def test_the_viewer_cannot_put_serve_or_command(fleet: SecureFleet) -> None:
    r1 = agent(fleet, "r1")
    viewer = fleet.client("viewer")
    operator = fleet.client("operator")
    everything = fleet.router.declare_subscriber(KEYS.everything(), zenoh.handlers.FifoChannel(64))
    viewer.put(KEYS.key("robot.status", "r1"), b"viewer spoof")
    viewer.put(KEYS.key("global.map_delta"), b"viewer spoof")
    viewer.delete(KEYS.key("robot.pose", "r1"))
    r1_map = KEYS.key("robot.map", "r1")
    viewer.declare_queryable(r1_map, lambda q: q.reply(r1_map, b"viewer spoof"))
    estop = KEYS.key("robot.cmd", "r1", verb="estop")
    denied = list(viewer.get(estop, timeout=1.0))
    fleet.flush(viewer)
    assert [r for r in denied if r.ok is not None] == []
    assert r1.pending_commands() == []
    maps = fleet.router.get(r1_map, timeout=5.0)
    assert wait_until(MapServers(r1))
    assert [MapSnapshot.decode(r.ok.payload.to_bytes()).source for r in maps if r.ok] == ["r1"]

    # positive control: the operator's command reaches r1 and its reply comes back
    replies = operator.get(estop, timeout=5.0)
    pending: list[object] = []
    assert wait_until(lambda: pending.extend(r1.pending_commands()) or pending)
    for req in pending:
        req.reply(True, "stopped")  # type: ignore[attr-defined]
    answers = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
    assert len(answers) == 1 and b"stopped" in answers[0]

    fleet.router.put(KEYS.key("global.status"), b"server control")  # local, so after the above
    seen: list[bytes] = []
    assert wait_until(
        lambda: (
            (s := everything.try_recv()) is not None
            and seen.append(s.payload.to_bytes()) is None
            and seen[-1] == b"server control"
        )
    )
    assert b"viewer spoof" not in seen and len(seen) == 1


def test_operators_read_the_admin_space_viewers_do_not(fleet: SecureFleet) -> None:
    operator = fleet.client("operator")
    viewer = fleet.client("viewer")
    router_key = f"@/{fleet.router.zid()}/router"
    assert [str(r.ok.key_expr) for r in operator.get("@/*/router", timeout=2.0) if r.ok] == [
        router_key
    ]
    assert [r.ok for r in viewer.get("@/*/router", timeout=1.0) if r.ok] == []
    fleet.flush(viewer)


@pytest.mark.parametrize(
    ("user", "password"),
    [("viewer", "wrong"), ("stranger", "anything"), (None, None)],
    ids=["wrong-password", "unknown-user", "no-credentials"],
)
def test_strangers_cannot_connect(
    fleet: SecureFleet, user: str | None, password: str | None
) -> None:
    extra = {"transport/auth/usrpwd/user": user, "transport/auth/usrpwd/password": password}
    with pytest.raises(SessionError):
        fleet.client("viewer", **extra)
    fleet.flush(fleet.client("viewer"))  # the same router accepts the real viewer


def test_only_operators_call_the_servers_commands(fleet: SecureFleet) -> None:
    calls: list[str] = []
    save = KEYS.key("global.cmd", verb="save")

    def on_command(q: zenoh.Query) -> None:
        calls.append(str(q.key_expr))
        q.reply(save, b'{"ok": true}')

    fleet.router.declare_queryable(save, on_command)
    for who in ("viewer", "r1"):
        s = fleet.client(who)
        assert [r.ok for r in s.get(save, timeout=1.0) if r.ok is not None] == []
        fleet.flush(s)
    assert calls == []
    operator = fleet.client("operator")
    replies = [r.ok.payload.to_bytes() for r in operator.get(save, timeout=5.0) if r.ok]
    assert replies == [b'{"ok": true}'] and calls == [save]


def test_a_viewer_cannot_start_exploration_an_operator_can(fleet: SecureFleet) -> None:
    r1 = agent(fleet, "r1")
    calls: list[str] = []
    server_explore = KEYS.key("global.cmd", verb="explore")

    def on_server_command(q: zenoh.Query) -> None:
        calls.append(str(q.key_expr))
        q.reply(server_explore, b'{"ok": true}')

    fleet.router.declare_queryable(server_explore, on_server_command)
    explore = KEYS.key("robot.cmd", "r1", verb="explore")
    viewer = fleet.client("viewer")
    start = b'{"action": "start"}'
    assert [r.ok for r in viewer.get(explore, payload=start, timeout=1.0) if r.ok] == []
    assert [r.ok for r in viewer.get(server_explore, payload=start, timeout=1.0) if r.ok] == []
    fleet.flush(viewer)
    assert r1.pending_commands() == [] and calls == []

    # positive control: the operator's start reaches r1 (with its body) and the server
    operator = fleet.client("operator")
    replies = operator.get(explore, payload=start, timeout=5.0)
    pending: list[object] = []
    assert wait_until(lambda: pending.extend(r1.pending_commands()) or pending)
    for req in pending:
        assert req.verb == "explore" and req.body == {"action": "start"}  # type: ignore[attr-defined]
        req.reply(True, "exploring")  # type: ignore[attr-defined]
    answers = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
    assert len(answers) == 1 and b"exploring" in answers[0]
    assert [r.ok for r in operator.get(server_explore, payload=start, timeout=5.0) if r.ok]
    assert calls == [server_explore]
