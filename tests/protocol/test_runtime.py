"""systemd notify over a real datagram socket, the config loader, and the loop pacer."""

from __future__ import annotations

import logging
import socket
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from protocol.daemon import Pacer, RateLimitedLog
from protocol.errors import ConfigError
from protocol.persist import atomic_write_bytes, move_aside
from protocol.systemd import Notifier
from protocol.tomlconfig import dump, load


def test_notifier_talks_to_a_real_notify_socket(tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    srv.settimeout(2.0)
    try:
        n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000"})
        assert n.enabled and n.watchdog_interval == 4.0
        assert n.ready("mapping")
        assert srv.recv(1024) == b"READY=1\nSTATUS=mapping"
        assert n.watchdog()
        assert srv.recv(1024) == b"WATCHDOG=1"
        assert n.stopping()
        assert srv.recv(1024) == b"STOPPING=1"
        n.close()
    finally:
        srv.close()


def test_notifier_without_socket_is_a_no_op() -> None:
    n = Notifier({})
    assert not n.enabled and n.watchdog_interval is None
    assert n.ready() is False


def test_notifier_ignores_watchdog_for_another_pid(tmp_path: Path) -> None:
    n = Notifier(
        {"NOTIFY_SOCKET": str(tmp_path / "x"), "WATCHDOG_USEC": "1000", "WATCHDOG_PID": "1"}
    )
    assert n.watchdog_interval is None
    assert n.ready() is False and n.errors == 1  # socket missing: counted, not raised
    n.close()


@dataclass(frozen=True)
class Motors:
    backend: Literal["sim", "gpio"] = "sim"
    pins: tuple[int, ...] = (12, 13, 18)
    max_speed: float = 1.0

    def validate(self) -> None:
        if self.max_speed <= 0:
            raise ValueError("max_speed must be > 0")


@dataclass(frozen=True)
class Root:
    robot_id: str = "r1"
    motors: Motors = field(default_factory=Motors)


def test_config_defaults_file_and_overrides(tmp_path: Path) -> None:
    p = tmp_path / "robot.toml"
    p.write_text('robot_id = "r9"\n[motors]\nbackend = "gpio"\nmax_speed = 2\n')
    cfg = load(Root, p)
    assert cfg == Root("r9", Motors("gpio", (12, 13, 18), 2.0))
    cfg = load(Root, p, {"motors": {"max_speed": 0.5, "backend": None}})
    assert cfg.motors == Motors("gpio", (12, 13, 18), 0.5)
    assert dump(cfg)["motors"]["pins"] == [12, 13, 18]
    assert load(Root, None) == Root()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[motors]\nbackend = 'pwm'\n", r"robot.toml: \[motors\] backend: 'pwm' is not one of"),
        ("[motors]\nmax_speed = 'fast'\n", r"\[motors\] max_speed: expected a number"),
        ("[motors]\nmax_speed = -1\n", r"\[motors\]: max_speed must be > 0"),
        ("[motors]\nturbo = true\n", r"\[motors\]: unknown key\(s\) \['turbo'\]"),
        ("[motors]\npins = [1, 'x']\n", r"\[motors\] pins\[1\]: expected an integer"),
        ("[motor]\n", r"top level: unknown key\(s\) \['motor'\]"),
        ("motors = 3\n", r"\[motors\]: expected a table"),
        ("[motors\n", r"robot.toml: invalid TOML"),
    ],
)
def test_config_errors_name_file_and_key(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "robot.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load(Root, p)


def test_config_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load(Root, tmp_path / "nope.toml")


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_pacer_counts_lag_and_does_not_catch_up() -> None:
    clock = FakeClock()
    pacer = Pacer(0.1, clock=clock)
    stop = threading.Event()
    stop.set()  # make waits return immediately; we only check the bookkeeping
    pacer.wait(stop)
    clock.t = 0.35  # the loop body took far too long
    pacer.wait(stop)
    assert pacer.lagged == 1
    clock.t = 0.36
    pacer.wait(stop)
    assert pacer.lagged == 1


def test_rate_limited_log(caplog: pytest.LogCaptureFixture) -> None:
    clock = FakeClock()
    rl = RateLimitedLog(logging.getLogger("t"), interval=10.0, clock=clock)
    with caplog.at_level(logging.WARNING):
        for _ in range(5):
            rl(logging.WARNING, "bad", "bad message on %s", "k")
        clock.t = 11.0
        rl(logging.WARNING, "bad", "bad message on %s", "k")
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["bad message on k", "bad message on k (4 similar suppressed)"]


def test_atomic_write_and_move_aside(tmp_path: Path) -> None:
    p = tmp_path / "sub" / "state.bin"
    atomic_write_bytes(p, b"one")
    atomic_write_bytes(p, b"two")
    assert p.read_bytes() == b"two"
    assert [q.name for q in p.parent.iterdir()] == ["state.bin"]  # no temp files left
    moved = move_aside(p)
    assert not p.exists() and moved.read_bytes() == b"two" and "corrupt" in moved.name


def test_mailbox_latest_wins_and_counts_drops() -> None:
    from protocol.daemon import Mailbox

    box: Mailbox[int] = Mailbox()
    assert box.get(timeout=0.0) is None
    box.put(1)
    box.put(2)
    assert box.pending() and box.dropped == 1
    assert box.get(timeout=0.0) == 2
    assert box.get(timeout=0.0) is None
    got: list[int | None] = []
    t = threading.Thread(target=lambda: got.append(box.get(timeout=5.0)))
    t.start()
    box.put(3)
    t.join(5.0)
    assert got == [3]


def test_zenoh_defaults_apply_only_without_a_json5_file(tmp_path: Path) -> None:
    from protocol.session import ZenohSettings, build_config

    bare = ZenohSettings().with_defaults(
        mode="router", listen=("tcp/127.0.0.1:7999",), overrides={"transport/link/tx/lease": 3000}
    )
    assert bare.mode == "router" and bare.listen == ("tcp/127.0.0.1:7999",)
    assert bare.overrides["transport/link/tx/lease"] == 3000
    mine = ZenohSettings(listen=("tcp/127.0.0.1:7001",)).with_defaults(
        mode="router", listen=("tcp/0.0.0.0:7447",)
    )
    assert mine.listen == ("tcp/127.0.0.1:7001",)
    f = tmp_path / "z.json5"
    f.write_text('{mode: "router", listen: {endpoints: ["tcp/127.0.0.1:7002"]}}')
    from_file = ZenohSettings(config_file=str(f)).with_defaults(
        mode="client", listen=("tcp/0.0.0.0:7447",)
    )
    assert from_file.listen is None and from_file.mode is None
    conf = build_config(from_file)
    assert "7002" in conf.get_json("listen/endpoints")
    with pytest.raises(ConfigError, match="mode"):
        build_config(ZenohSettings(overrides={"mode": "banana"}))


def test_keepalive_paces_watchdog_pings(tmp_path: Path) -> None:
    path = str(tmp_path / "n.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    srv.setblocking(False)
    try:
        n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
        sent = [n.keepalive(t / 100) for t in range(200)]  # 2 s of a 100 Hz loop
        assert sum(sent) == 4  # every 0.5 s = a quarter of the 2 s watchdog
        n.close()
    finally:
        srv.close()
