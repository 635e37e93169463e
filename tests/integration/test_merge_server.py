"""merge-server end to end on loopback: its real main() (the router) in a thread, stand-in
robots as zenoh clients publishing two views of a real map with a known transform."""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from fleetmap.devtools.loopback import free_port, wait_until
from merge_server.__main__ import main
from merge_server.merging.se2 import Rigid2
from protocol.grid import OccupancyGrid
from protocol.gridcodec import MapReceiver
from protocol.keys import Keys
from protocol.messages import (
    MapDelta,
    MapSnapshot,
    Pose,
    ServerStatus,
    Transform,
    decode_map_message,
)
from protocol.se2 import wrap
from tests.conftest import SessionFactory
from tests.fleet_support import FakeRobot
from tests.support import CallbackErrors
from tests.unit.merging.helpers import willow_pair

KEYS = Keys()
PAIR = willow_pair(0.7, 3)


class Server:
    def __init__(self, tmp: Path, endpoint: str) -> None:
        self.state = tmp / "state"
        cfg = tmp / "server.toml"
        cfg.write_text(
            "[server]\n"
            f'state_dir = "{self.state}"\nsave_interval_s = 0.5\nloop_hz = 50\nreference = "r1"\n'
            "[zenoh]\n"
            f'listen = ["{endpoint}"]\nshared_memory = false\n'
            "[merging]\ninterval_s = 0.2\nmin_new_cells = 0\n"
        )
        self.args = ["--config", str(cfg), "--log-level", "WARNING"]
        self.stop = threading.Event()
        self.rc: list[int] = []
        self.thread = threading.Thread(
            target=lambda: self.rc.append(main(self.args, stop=self.stop)), daemon=True
        )

    def start(self) -> Server:
        self.thread.start()
        return self

    def halt(self) -> int:
        self.stop.set()
        self.thread.join(30)
        assert not self.thread.is_alive(), "merge-server did not stop"
        return self.rc[0]


class Observer:
    """Follows the global map stream and collects transforms/status like a viewer would;
    its callbacks raise on anything unexpected, and ``errors`` turns that into a failure."""

    def __init__(self, session: zenoh.Session, errors: CallbackErrors) -> None:
        self.session = session
        self.transforms: dict[str, Transform] = {}
        self.status: ServerStatus | None = None
        self.global_rx = MapReceiver()
        self.poses: list[Pose] = []
        self.versions: list[OccupancyGrid] = []  # every global map seen, when recording
        self.recording = False
        self.lock = threading.Lock()
        session.declare_subscriber(KEYS.wildcard("global.transform"), errors.guard(self._tf))
        session.declare_subscriber(KEYS.key("global.status"), errors.guard(self._st))
        session.declare_subscriber(KEYS.key("global.map_delta"), errors.guard(self._map))
        session.declare_subscriber(KEYS.wildcard("global.pose"), errors.guard(self._pose))

    def _tf(self, s: zenoh.Sample) -> None:
        tf = Transform.decode(s.payload.to_bytes())
        with self.lock:
            self.transforms[tf.robot_id] = tf

    def _st(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.status = ServerStatus.decode(s.payload.to_bytes())

    def _pose(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.poses.append(Pose.decode(s.payload.to_bytes()))

    def _map(self, s: zenoh.Sample) -> None:
        raw = s.payload.to_bytes()
        msg = decode_map_message(raw)  # the server only publishes valid ones
        with self.lock:
            if isinstance(msg, MapDelta):
                self.global_rx.on_delta(msg)  # a gap raises: callback_errors fails the test
            else:
                self.global_rx.on_snapshot(msg)
            if self.recording and self.global_rx.grid is not None:
                self.versions.append(self.global_rx.grid)

    def placed(self, rid: str) -> Transform | None:
        with self.lock:
            tf = self.transforms.get(rid)
        return tf if tf is not None and tf.placed else None


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def robots(open_session: SessionFactory, endpoint: str) -> Iterator[dict[str, FakeRobot]]:
    made: dict[str, FakeRobot] = {}
    yield made
    for r in made.values():
        r.close()


def _client(open_session: SessionFactory, endpoint: str) -> zenoh.Session:
    s = None

    def try_open() -> bool:
        nonlocal s
        try:
            s = open_session(mode="client", connect=[endpoint])
        except zenoh.ZError:
            return False
        return True

    assert wait_until(try_open, timeout=10.0), f"no router at {endpoint}"
    assert s is not None
    return s


def _check_truth(tf: Transform) -> None:
    t = PAIR.truth
    assert math.degrees(abs(wrap(tf.theta - t.theta))) < 1.0
    assert math.hypot(tf.x - t.x, tf.y - t.y) < 0.15, (tf, t)


def test_two_robots_merge_to_the_true_transform_and_state_survives_a_restart(
    open_session: SessionFactory,
    endpoint: str,
    robots: dict[str, FakeRobot],
    tmp_path: Path,
    callback_errors: CallbackErrors,
    capsys: pytest.CaptureFixture[str],
) -> None:
    server = Server(tmp_path, endpoint).start()
    try:
        obs = Observer(_client(open_session, endpoint), callback_errors)
        for rid in ("r1", "r2"):
            robots[rid] = FakeRobot(_client(open_session, endpoint), KEYS, rid)
        robots["r1"].update(PAIR.a, send=False)
        robots["r2"].update(PAIR.b, send=False)
        robots["r1"].come_up()  # the server fetches both maps through the queryables
        robots["r2"].come_up()
        assert wait_until(lambda: obs.placed("r2") is not None, timeout=60.0)
        tf = obs.placed("r2")
        assert tf is not None and tf.reference_id == "r1"
        _check_truth(tf)
        assert robots["r1"].queries >= 1 and robots["r2"].queries >= 1
        assert wait_until(lambda: obs.global_rx.grid is not None, timeout=20.0)
        # poses come back in the fleet frame
        assert wait_until(
            lambda: (
                robots["r2"].pose(1.0, 0.0, 0.0) is None
                and any(p.robot_id == "r2" for p in obs.poses)
            ),
            timeout=10.0,
        )
        with obs.lock:
            p = next(p for p in obs.poses if p.robot_id == "r2")
        assert p.frame == "fleet"
        assert (
            math.hypot(p.x - (tf.x + math.cos(tf.theta)), p.y - (tf.y + math.sin(tf.theta))) < 1e-6
        )
        assert wait_until(
            lambda: (
                obs.status is not None
                and obs.status.robots
                and all(r.placed for r in obs.status.robots)
            ),
            timeout=10.0,
        )
        merged = obs.global_rx.grid
        assert merged is not None
        known = int((merged.data >= 0).sum())
        assert known > 0.9 * max(int((PAIR.a.data >= 0).sum()), int((PAIR.b.data >= 0).sum()))
        assert wait_until(lambda: (server.state / "merge-server.state").exists())
    finally:
        assert server.halt() == 0
    assert (server.state / "global_map.yaml").exists()
    assert (server.state / "global_map_paths.png").exists()
    for r in robots.values():
        r.go_away()

    # restart: the same global map and transforms come back before any robot says anything
    capsys.readouterr()
    server2 = Server(tmp_path, endpoint)
    server2.args[-1] = "INFO"  # --log-level: the log says which robot came back
    server2.start()
    try:
        viewer = _client(open_session, endpoint)
        tf2: list[Transform] = []
        viewer.declare_subscriber(
            KEYS.wildcard("global.transform"),
            callback_errors.guard(lambda s: tf2.append(Transform.decode(s.payload.to_bytes()))),
        )

        def fetched() -> MapSnapshot | None:
            for reply in viewer.get(KEYS.key("global.map"), timeout=2.0):
                if reply.ok is not None:
                    return MapSnapshot.decode(reply.ok.payload.to_bytes())
            return None

        snaps: list[MapSnapshot] = []
        assert wait_until(
            lambda: (s := fetched()) is not None and snaps.append(s) is None, timeout=15.0
        )
        assert snaps[0].map_id == obs.global_rx.map_id and snaps[0].seq == obs.global_rx.seq
        assert wait_until(lambda: any(t.robot_id == "r2" and t.placed for t in tf2))
        again = next(t for t in tf2 if t.robot_id == "r2" and t.placed)
        assert (again.x, again.y, again.theta) == (tf.x, tf.y, tf.theta)
        err: list[str] = []
        robots["r2"].come_up()
        back = "robot r2 is back (its map from the saved state, placed)"
        assert wait_until(
            lambda: err.append(capsys.readouterr().err) is None and back in "".join(err)
        )
        assert "robot r1 is back" not in "".join(err)  # r1 has not come back
    finally:
        assert server2.halt() == 0
    assert "state saved: " in "".join(err) + capsys.readouterr().err


def test_gap_leave_return_and_garbage(
    open_session: SessionFactory,
    endpoint: str,
    robots: dict[str, FakeRobot],
    tmp_path: Path,
    callback_errors: CallbackErrors,
) -> None:
    server = Server(tmp_path, endpoint).start()
    try:
        obs = Observer(_client(open_session, endpoint), callback_errors)
        r1 = robots["r1"] = FakeRobot(_client(open_session, endpoint), KEYS, "r1")
        r1.come_up()
        h = PAIR.a.height
        from protocol.grid import OccupancyGrid

        def part(rows: int) -> OccupancyGrid:
            d = PAIR.a.data.copy()
            d[rows:] = -1
            return OccupancyGrid(d, PAIR.a.resolution, PAIR.a.origin_x, PAIR.a.origin_y)

        r1.update(part(h // 4))
        assert wait_until(lambda: obs.global_rx.grid is not None, timeout=20.0)
        before = r1.queries
        # a delta is lost on the way: the next one shows a gap, the server fetches a snapshot
        r1.update(part(h // 2), send=False)
        r1.update(part(3 * h // 4))
        assert wait_until(lambda: r1.queries > before, timeout=10.0)

        # garbage on every key the server subscribes to (and its queryables) is survived
        junk = _client(open_session, endpoint)
        for key in (
            "fleet/robot/r1/map/delta",
            "fleet/robot/r9/map/delta",
            "fleet/robot/r1/pose",
            "fleet/robot/zz/pose",
        ):
            for payload in (
                b"",
                b"\xc1",
                b"{]",
                json.dumps({"v": 1, "type": "map_delta"}).encode(),
                b"\x00" * 1000,
            ):
                junk.put(key, payload)
        junk.liveliness().declare_token("fleet/robot/NOT_AN_ID/alive")
        list(junk.get("fleet/global/cmd/dance", timeout=2.0))
        r1.update(PAIR.a)

        def caught_up() -> bool:
            g = obs.global_rx.grid
            return g is not None and int((g.data >= 0).sum()) >= int((PAIR.a.data >= 0).sum())

        assert wait_until(caught_up, timeout=20.0)
        assert wait_until(
            lambda: (
                obs.status is not None
                and obs.status.counters.get("bad_map", 0) >= 5
                and obs.status.counters.get("bad_pose", 0) >= 5
            ),
            timeout=10.0,
        )

        # the robot leaves: stale, not forgotten; it comes back: resynchronised, not duplicated
        r1.go_away()
        assert wait_until(
            lambda: obs.status is not None and obs.status.robots and not obs.status.robots[0].alive,
            timeout=10.0,
        )
        queries = r1.queries
        r1.come_up()
        assert wait_until(lambda: r1.queries > queries, timeout=10.0)
        assert wait_until(
            lambda: (
                obs.status is not None
                and [e.robot_id for e in obs.status.robots] == ["r1"]
                and obs.status.robots[0].alive
            ),
            timeout=10.0,
        )
    finally:
        assert server.halt() == 0


def test_bad_config_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "server.toml"
    cfg.write_text("[merging]\ninterval_s = -1\n")
    assert main(["--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "server.toml" in err and "[merging]" in err and "interval_s" in err


def _origin(g: OccupancyGrid) -> Rigid2:
    return Rigid2(g.origin_x, g.origin_y, g.origin_yaw)


def _walls_hit(src: OccupancyGrid, tf: Rigid2, dst: OccupancyGrid) -> float:
    """The share of ``src``'s wall cells, put into the fleet frame by ``tf``, that land on a
    wall of ``dst`` (a global map): about 1 where ``src`` was fused at ``tf``."""
    rows, cols = np.nonzero(src.data >= 50)
    pts = np.stack([(cols + 0.5) * src.resolution, (rows + 0.5) * src.resolution], axis=1)
    fleet = (tf @ _origin(src)).apply(pts)
    local = _origin(dst).inverse().apply(fleet) / dst.resolution
    c, r = np.floor(local[:, 0]).astype(int), np.floor(local[:, 1]).astype(int)
    inside = (r >= 0) & (r < dst.data.shape[0]) & (c >= 0) & (c < dst.data.shape[1])
    hits = np.zeros(len(pts), dtype=bool)
    hits[inside] = dst.data[r[inside], c[inside]] >= 50
    return float(hits.mean())


def test_a_robot_restarted_without_resume_is_a_new_unplaced_map(
    open_session: SessionFactory,
    endpoint: str,
    robots: dict[str, FakeRobot],
    tmp_path: Path,
    callback_errors: CallbackErrors,
) -> None:
    """r2 restarts at another pose with resume = false: a new map id, a map in a new frame.
    The server reports it unplaced, never fuses the new map at r2's old transform, keeps the
    old map where it was, and places the new one on its own overlap."""
    server = Server(tmp_path, endpoint).start()
    try:
        obs = Observer(_client(open_session, endpoint), callback_errors)
        for rid in ("r1", "r2"):
            robots[rid] = FakeRobot(_client(open_session, endpoint), KEYS, rid)
        robots["r1"].update(PAIR.a, send=False)
        robots["r2"].update(PAIR.b, send=False)
        robots["r1"].come_up()
        robots["r2"].come_up()
        assert wait_until(lambda: obs.placed("r2") is not None, timeout=60.0)
        old = obs.placed("r2")
        assert old is not None
        old_tf = Rigid2(old.x, old.y, old.theta)
        assert wait_until(
            lambda: (g := obs.global_rx.grid) is not None and _walls_hit(PAIR.b, old_tf, g) > 0.8,
            timeout=20.0,
        )

        # the restart: a new process (session), a new map id, its map in a new frame
        robots["r2"].go_away()
        robots["r2"].close()
        start = Rigid2(2.0, -1.5, math.radians(70))  # where it restarted, in its old frame
        o = start.inverse() @ _origin(PAIR.b)
        new = OccupancyGrid(PAIR.b.data, PAIR.b.resolution, o.x, o.y, o.theta)
        r0 = int(np.argmax((new.data >= 50).any(axis=1)))  # the first row with a wall

        def first_scans(rows: int) -> OccupancyGrid:  # too little to place it
            band = (np.arange(new.height)[:, None] >= r0) & (
                np.arange(new.height)[:, None] < r0 + rows
            )
            return OccupancyGrid(
                np.where(band, new.data, -1).astype(np.int8), new.resolution, o.x, o.y, o.theta
            )

        with obs.lock:
            obs.recording = True
        r2 = robots["r2"] = FakeRobot(
            _client(open_session, endpoint), KEYS, "r2", map_id="00000000000000b2"
        )
        r2.update(first_scans(4), send=False)
        r2.come_up()

        def unplaced() -> bool:
            with obs.lock:
                st, tf = obs.status, obs.transforms.get("r2")
            entry = next((e for e in st.robots if e.robot_id == "r2"), None) if st else None
            return tf is not None and not tf.placed and entry is not None and not entry.placed

        def merges() -> int:
            with obs.lock:
                return obs.status.counters.get("merges", 0) if obs.status else 0

        assert wait_until(unplaced, timeout=20.0), "the restarted robot was not reported unplaced"
        assert wait_until(lambda: r2.queries >= 1, timeout=10.0)
        for rows in (6, 8, 10):  # merges of its first maps go by: still unplaced
            before = merges()
            r2.update(first_scans(rows))
            assert wait_until(lambda b=before: merges() > b, timeout=20.0)
            assert unplaced()
        r2.update(new)  # it explored: now its map overlaps r1's
        placed = lambda: (t := obs.placed("r2")) is not None and t.stamp > old.stamp  # noqa: E731
        assert wait_until(placed, timeout=60.0), "the new map was never placed"
        tf = obs.placed("r2")
        assert tf is not None
        want = old_tf @ start
        dt, dth = Rigid2(tf.x, tf.y, tf.theta).distance_to(want)
        assert dt < 0.15 and dth < math.radians(1.0), (tf, want)
        with obs.lock:  # every global map since the restart (none if nothing changed)
            versions = list(obs.versions)
            final = obs.global_rx.grid
        assert final is not None
        versions.append(final)
        # the old map stays at its old transform (positive control: the measure sees a map)
        assert _walls_hit(PAIR.b, old_tf, final) > 0.8
        worst = max(_walls_hit(new, old_tf, v) for v in versions)
        assert worst < 0.3, f"the new map was fused at the old transform ({worst:.2f})"
    finally:
        assert server.halt() == 0
