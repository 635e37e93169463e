"""``fleetmap view``: serve the fleet's live view to browsers.

A zenoh client of the fleet's router (so the router's access control applies to it as to any
client) plus a small web server, by default on localhost only. It prints two addresses: the
view-only page, and the steering page with the token (from ``--token-file``, or a new one
each start). Started with ``--read-only`` (or with the viewer zenoh identity, where the
router refuses its commands anyway) no browser can steer.
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import logging
import secrets
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from fleetmap.client import add_connection_arguments, connect, keys_from
from fleetmap.view.feed import FleetFeed
from fleetmap.view.web import DEFAULT_LIMITS, Limits, ViewServer
from protocol.daemon import configure_logging, stop_on_signals
from protocol.keys import Keys
from protocol.session import SessionError, close_quietly
from protocol.systemd import Notifier

__all__ = ["RunningView", "add_arguments", "parse_listen", "run", "start_view"]

log = logging.getLogger(__name__)
DEFAULT_LISTEN = "127.0.0.1:8080"
MIN_TOKEN_CHARS = 16


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--listen",
        default=DEFAULT_LISTEN,
        metavar="HOST:PORT",
        help=f"where browsers connect (default {DEFAULT_LISTEN}; port 0 picks a free one)",
    )
    add_connection_arguments(p)
    p.add_argument(
        "--token-file",
        type=Path,
        help="file holding the steering token (default: a new token each start, printed)",
    )
    p.add_argument("--read-only", action="store_true", help="no browser may steer")
    p.add_argument("--max-speed", type=float, default=0.3, help="m/s a browser may drive")
    p.add_argument("--max-turn", type=float, default=1.0, help="rad/s a browser may turn")
    p.add_argument("--log-level", default="WARNING", help="logging level (default WARNING)")


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8080`` for IPv6) -> (host, port); ValueError names the input."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise ValueError(f"--listen {text!r}: expected HOST:PORT, e.g. {DEFAULT_LISTEN}")
    return host, int(port)


def read_token(path: Path) -> str:
    try:
        token = path.read_text().strip()
    except OSError as e:
        raise ValueError(f"--token-file {path}: {e.strerror or e}") from e
    if len(token) < MIN_TOKEN_CHARS or any(ch.isspace() for ch in token):
        raise ValueError(
            f"--token-file {path}: the token must be one word of at least "
            f"{MIN_TOKEN_CHARS} characters"
        )
    return token


@dataclass
class RunningView:
    """A view serving in its own thread (for ``fleetmap demo``, tests and benchmarks)."""

    host: str
    port: int
    token: str | None
    server: ViewServer
    feed: FleetFeed
    _loop: asyncio.AbstractEventLoop
    _stop: asyncio.Event
    _thread: threading.Thread

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    @property
    def operator_url(self) -> str | None:
        return f"{self.url}?token={self.token}" if self.server.can_steer else None

    def healthy(self) -> bool:
        """Both sides still run: the web server's thread and the feed's."""
        return self._thread.is_alive() and self.feed.running()

    def close(self) -> None:
        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(10.0)
        self.feed.close()


def start_view(
    session: zenoh.Session,
    keys: Keys,
    host: str,
    port: int,
    *,
    token: str | None,
    can_steer: bool = True,
    limits: Limits = DEFAULT_LIMITS,
) -> RunningView:
    """Start feed and web server on ``session`` (which the caller closes after ``close()``)."""
    loop = asyncio.new_event_loop()
    stop = asyncio.Event()
    started = threading.Event()
    box: dict[str, object] = {}
    holder: list[ViewServer] = []

    def sink(frame: str | bytes) -> None:
        if holder:
            holder[0].publish(frame)

    feed = FleetFeed(session, keys, sink)
    server = ViewServer(
        feed, token=token, can_steer=can_steer, limits=limits, local_only=_is_loopback(host)
    )
    holder.append(server)

    async def main() -> None:
        try:
            ws_server = await server.serve(host, port)
        except OSError as e:
            box["error"] = e
            started.set()
            return
        box["port"] = ws_server.sockets[0].getsockname()[1]
        started.set()
        await stop.wait()
        await server.aclose(ws_server)

    def target() -> None:
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(main())
        finally:
            loop.close()

    thread = threading.Thread(target=target, name="view-web", daemon=True)
    thread.start()
    started.wait(15.0)
    if "error" in box or "port" not in box:
        thread.join(5.0)
        err = box.get("error")
        raise OSError(f"cannot listen on {host}:{port}: {err or 'timed out'}")
    feed.start()
    return RunningView(host, int(str(box["port"])), token, server, feed, loop, stop, thread)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def run(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    try:
        host, port = parse_listen(args.listen)
        token = read_token(args.token_file) if args.token_file else secrets.token_urlsafe(18)
        if args.max_speed <= 0 or args.max_turn <= 0:
            raise ValueError("--max-speed and --max-turn must be > 0")
        limits = Limits(args.max_speed, args.max_turn)
        keys = keys_from(args)
    except ValueError as e:
        print(f"fleetmap view: {e}", file=sys.stderr)
        return 2
    try:
        session = connect(args)
    except SessionError as e:
        print(f"fleetmap view: {e}", file=sys.stderr)
        return 1
    stop = threading.Event()
    notifier = Notifier()
    code = 1
    try:
        try:
            view = start_view(
                session, keys, host, port, token=token, can_steer=not args.read_only, limits=limits
            )
        except OSError as e:
            print(f"fleetmap view: {e}", file=sys.stderr)
            return 1
        try:
            print(f"fleetmap view: {view.url}  (view only)", flush=True)
            if view.operator_url:
                print(f"fleetmap view: {view.operator_url}  (steering)", flush=True)
            notifier.ready(f"serving {view.url}")
            code = 0
            with stop_on_signals(stop):
                while not stop.wait(1.0):
                    if not view.healthy():
                        log.error("the view's web or zenoh side stopped; exiting")
                        code = 1
                        break
                    notifier.keepalive(time.monotonic())
            notifier.stopping()
        finally:
            view.close()
    finally:
        close_quietly(session)
        notifier.close()
    return code
