"""Fixtures: in-process zenoh peers on 127.0.0.1 (free port, multicast scouting off)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
import zenoh

from fleetmap.devtools.loopback import free_port
from protocol.session import close_quietly
from tests.support import CallbackErrors, loopback_config

SessionFactory = Callable[..., zenoh.Session]


@pytest.fixture
def open_session() -> Iterator[SessionFactory]:
    """Open sessions with :func:`loopback_config`; all are closed after the test (an open
    session with callback subscribers would hang the interpreter at exit)."""
    opened: list[zenoh.Session] = []

    def _open(**kwargs: Any) -> zenoh.Session:
        s = zenoh.open(loopback_config(**kwargs))
        opened.append(s)
        return s

    yield _open
    for s in reversed(opened):
        close_quietly(s)


@pytest.fixture
def callback_errors() -> Iterator[CallbackErrors]:
    """Wrap zenoh callbacks with ``callback_errors.guard(fn)``: any exception raised in one
    fails the test at teardown (zenoh itself only prints it)."""
    errors = CallbackErrors()
    yield errors
    errors.check()


@pytest.fixture
def router_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def router(open_session: SessionFactory, router_endpoint: str) -> zenoh.Session:
    """A zenoh router session listening on ``router_endpoint`` (what the merge server is)."""
    return open_session(mode="router", listen=[router_endpoint])
