"""Loopback zenoh sessions for the tests (bounded waiting and free ports:
:mod:`fleetmap.devtools.loopback`)."""

from __future__ import annotations

import json
from typing import Any

import zenoh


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
