"""Helpers shared by the test suite: bounded waiting and loopback zenoh sessions."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable
from typing import Any

import zenoh


def wait_until(predicate: Callable[[], object], timeout: float = 5.0, step: float = 0.01) -> bool:
    """Poll ``predicate`` until it is truthy or ``timeout`` seconds passed; never a bare sleep."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return bool(predicate())


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_config(
    mode: str = "peer",
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    **extra: Any,
) -> zenoh.Config:
    """A zenoh config for tests: loopback only, multicast and gossip off, no shared memory
    (so local tests see the same transport as robots across a network)."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen or []))
    c.insert_json5("connect/endpoints", json.dumps(connect or []))
    c.insert_json5("transport/shared_memory/enabled", "false")
    for key, value in extra.items():
        c.insert_json5(key, json.dumps(value))
    return c
