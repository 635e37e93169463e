"""The only zenoh import in :mod:`protocol`: build a config, open and close a session, and
declare publishers with the QoS of the stream table.

A zenoh config is a json5 file in zenoh's own format plus a few overrides from our TOML
(mode, listen/connect endpoints, multicast scouting). Errors are :class:`ConfigError`
naming the file and the key.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, Protocol, TypeVar

import zenoh

from protocol.daemon import RateLimitedLog
from protocol.errors import ConfigError
from protocol.keys import STREAMS, Keys, Stream

__all__ = [
    "Receiver",
    "SessionError",
    "SessionTransport",
    "ZenohSettings",
    "answer_query",
    "build_config",
    "close_quietly",
    "declare_publisher",
    "drain",
    "finish_query",
    "init_zenoh_logging",
    "open_session",
    "qos",
]

log = logging.getLogger(__name__)

_PRIORITY = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "data": zenoh.Priority.DATA,
    "data_low": zenoh.Priority.DATA_LOW,
    "background": zenoh.Priority.BACKGROUND,
}
_CONGESTION = {"drop": zenoh.CongestionControl.DROP, "block": zenoh.CongestionControl.BLOCK}


class SessionError(ConnectionError):
    """The zenoh session could not be opened (router unreachable, port in use, ...)."""


@dataclass(frozen=True)
class ZenohSettings:
    """The ``[zenoh]`` table of robot.toml / server.toml.

    ``config_file`` is a zenoh json5 file (deploy/zenoh/*.json5); the other fields, when set,
    override it. ``overrides`` are extra ``path = json value`` pairs for ``insert_json5``.
    """

    config_file: str | None = None  # a zenoh json5 file, e.g. /etc/fleetmap/zenoh/robot-tls.json5
    mode: Literal["peer", "client", "router"] | None = None  # robots: client; server: router
    connect: tuple[str, ...] | None = None  # e.g. ["tls/fleet-server.local:7447"]
    listen: tuple[str, ...] | None = None  # e.g. ["tcp/0.0.0.0:7447"] on the server
    multicast_scouting: bool | None = False  # never auto-mesh robots on one Wi-Fi
    shared_memory: bool | None = None  # unset: zenoh's default (on)
    overrides: Mapping[str, Any] = field(default_factory=dict)  # {"zenoh/json5/path" = value}

    def with_defaults(
        self,
        *,
        mode: Literal["peer", "client", "router"] | None = None,
        connect: tuple[str, ...] | None = None,
        listen: tuple[str, ...] | None = None,
        overrides: Mapping[str, Any] | None = None,
    ) -> ZenohSettings:
        """These settings with a daemon's defaults filled in where nothing was set: only
        without a json5 ``config_file`` (then the file decides what the TOML leaves unset,
        e.g. a TLS listen endpoint)."""
        if self.config_file:
            return self
        return replace(
            self,
            mode=self.mode if self.mode is not None else mode,
            connect=self.connect if self.connect is not None else connect,
            listen=self.listen if self.listen is not None else listen,
            overrides={**(overrides or {}), **self.overrides},
        )


def build_config(settings: ZenohSettings, *, source: str = "[zenoh]") -> zenoh.Config:
    """A :class:`zenoh.Config` from a json5 file plus overrides; ConfigError names the key."""
    if settings.config_file:
        path = Path(settings.config_file)
        if not path.is_file():
            raise ConfigError("zenoh config file not found", path=str(path))
        try:
            conf = zenoh.Config.from_file(str(path))
        except zenoh.ZError as e:
            raise ConfigError(f"invalid zenoh json5: {e}", path=str(path)) from e
        source = str(path)
    else:
        conf = zenoh.Config()
    pairs: list[tuple[str, Any]] = []
    if settings.mode is not None:
        pairs.append(("mode", settings.mode))
    if settings.connect is not None:
        pairs.append(("connect/endpoints", list(settings.connect)))
    if settings.listen is not None:
        pairs.append(("listen/endpoints", list(settings.listen)))
    if settings.multicast_scouting is not None:
        pairs.append(("scouting/multicast/enabled", settings.multicast_scouting))
    if settings.shared_memory is not None:
        pairs.append(("transport/shared_memory/enabled", settings.shared_memory))
    pairs.extend(settings.overrides.items())
    for key, value in pairs:
        try:
            conf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as e:
            raise ConfigError(f"zenoh rejects {value!r}: {e}", path=source, key=key) from e
    return conf


def init_zenoh_logging() -> None:
    """Let ``RUST_LOG`` reach zenoh's own logging (the only way to see ACL denials)."""
    with contextlib.suppress(Exception):
        zenoh.try_init_log_from_env()  # type: ignore[no-untyped-call]


def open_session(settings: ZenohSettings | zenoh.Config) -> zenoh.Session:
    """Open a session. It is also registered to close before interpreter exit joins
    threads: a session left open with callback subscribers would hang the exit."""
    conf = settings if isinstance(settings, zenoh.Config) else build_config(settings)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        raise SessionError(f"cannot open zenoh session: {e}") from e
    register = getattr(threading, "_register_atexit", None)
    if register is not None:
        with contextlib.suppress(RuntimeError):
            register(close_quietly, session)
    return session


def close_quietly(session: zenoh.Session) -> None:
    """Close a session, ignoring "already closed"."""
    with contextlib.suppress(zenoh.ZError):
        if not session.is_closed():
            session.close()  # type: ignore[no-untyped-call]


def finish_query(query: zenoh.Query) -> None:
    """Finalise a query (the querier's ``get`` ends now instead of at its timeout)."""
    query.drop()  # type: ignore[no-untyped-call]


class SessionTransport:
    """What both daemons' zenoh transports share: the session, the key table, counters
    (thread-safe; :meth:`snapshot_counters` for status) and rate-limited logging of what
    was dropped."""

    SENT_SUFFIX = ""  # counter names of what was published: <what><suffix>_msgs / _bytes

    def __init__(self, session: zenoh.Session, keys: Keys, logger: logging.Logger) -> None:
        self.session = session
        self.keys = keys
        self.counters: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._ratelog = RateLimitedLog(logger, interval=10.0)

    def close(self) -> None:
        close_quietly(self.session)

    def snapshot_counters(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counters)

    def _count_bytes(self, what: str, payload: bytes) -> None:
        with self._lock:
            self.counters[f"{what}_msgs"] += 1
            self.counters[f"{what}_bytes"] += len(payload)

    def _put(self, pub: zenoh.Publisher, payload: bytes, what: str) -> None:
        """Publish; a failure is counted and logged (rate-limited), a success counted as
        ``<what><SENT_SUFFIX>_msgs`` / ``_bytes``."""
        try:
            pub.put(payload)
        except zenoh.ZError as e:
            with self._lock:
                self.counters["publish_errors"] += 1
            self._ratelog(logging.WARNING, f"put-{what}", "publishing %s failed: %s", what, e)
            return
        self._count_bytes(what + self.SENT_SUFFIX, payload)

    def _bad(self, what: str, err: Exception) -> None:
        """A malformed message on a subscribed key: counted, logged (rate-limited), dropped."""
        with self._lock:
            self.counters[f"bad_{what}"] += 1
        self._ratelog(logging.WARNING, f"bad-{what}", "dropped malformed %s: %s", what, err)


_T_co = TypeVar("_T_co", covariant=True)


class Receiver(Protocol[_T_co]):
    """A subscriber's or queryable's channel, polled by the owning loop."""

    def try_recv(self) -> _T_co | None: ...


def drain(source: Receiver[_T_co]) -> list[_T_co]:
    """Everything waiting in ``source`` now, oldest first (never blocks)."""
    out = []
    while (item := source.try_recv()) is not None:
        out.append(item)
    return out


def answer_query(
    query: zenoh.Query,
    key: str,
    payload: bytes | None,
    missing: str,
    encoding: str = "application/msgpack",
) -> zenoh.ZError | None:
    """Reply ``payload`` on ``key`` (or an error reply saying ``missing`` when there is
    none) and finish the query; returns the zenoh error if the reply could not be sent
    (the caller logs it, rate-limited)."""
    try:
        if payload is None:
            query.reply_err(missing)
        else:
            query.reply(key, payload, encoding=encoding)
        return None
    except zenoh.ZError as e:
        return e
    finally:
        finish_query(query)


def qos(stream: Stream | str) -> dict[str, Any]:
    """Keyword arguments for ``put``/``declare_publisher`` from the stream table."""
    spec = STREAMS[stream] if isinstance(stream, str) else stream
    return {
        "encoding": zenoh.Encoding(spec.encoding),
        "priority": _PRIORITY[spec.priority],
        "congestion_control": _CONGESTION[spec.congestion],
        "express": spec.express,
    }


def declare_publisher(
    session: zenoh.Session,
    keys: Keys,
    stream: str,
    robot_id: str | None = None,
    encoding: str | None = None,
) -> zenoh.Publisher:
    """A publisher on ``stream``'s key with the table's QoS (``encoding`` overrides)."""
    kwargs = qos(stream)
    if encoding is not None:
        kwargs["encoding"] = zenoh.Encoding(encoding)
    return session.declare_publisher(keys.key(stream, robot_id), **kwargs)


def endpoints(values: Sequence[str] | None) -> tuple[str, ...] | None:
    return tuple(values) if values is not None else None
