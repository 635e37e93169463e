"""Loopback zenoh sessions for the tests (bounded waiting and free ports:
:mod:`fleetmap.devtools.loopback`)."""

from __future__ import annotations

import json
import threading
import traceback
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

T = TypeVar("T")


class CallbackErrors:
    """Exceptions raised inside zenoh callbacks. zenoh prints those and carries on, so they
    never fail a test by themselves: wrap every callback that does work in :meth:`guard`
    and the test fails on the first one (the ``callback_errors`` fixture checks at
    teardown; :meth:`check` checks now)."""

    def __init__(self) -> None:
        self.errors: list[str] = []
        self._lock = threading.Lock()

    def guard(self, callback: Callable[[T], object]) -> Callable[[T], None]:
        def guarded(arg: T) -> None:
            try:
                callback(arg)
            except Exception as e:
                where = getattr(callback, "__qualname__", repr(callback))
                tb = "".join(traceback.format_exception(e)[-3:])
                with self._lock:
                    self.errors.append(f"{where}: {e!r}\n{tb}")

        return guarded

    def check(self) -> None:
        with self._lock:
            errors = list(self.errors)
        assert not errors, f"{len(errors)} zenoh callback(s) raised:\n" + "\n".join(errors)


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
