"""``merge-server --config server.toml``: the daemon on the laptop."""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import threading
from collections.abc import Sequence

from merge_server import __version__
from merge_server.config import ServerConfig, load_config
from merge_server.errors import MergeServerError
from merge_server.server import MergeServer
from merge_server.transport import ServerTransport
from protocol import tomlconfig
from protocol.daemon import configure_logging, stop_on_signals
from protocol.errors import ConfigError, ProtocolError
from protocol.keys import Keys
from protocol.session import init_zenoh_logging
from protocol.systemd import Notifier

log = logging.getLogger("merge_server")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="merge-server", description=__doc__)
    p.add_argument("--config", "-c", help="server.toml (default: built-in defaults)")
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="zenoh listen endpoint (overrides [zenoh] listen; repeatable)",
    )
    p.add_argument("--state-dir", help="overrides [server] state_dir")
    p.add_argument("--reference", help="overrides [server] reference")
    p.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING, ERROR")
    p.add_argument("--version", action="version", version=f"merge-server {__version__}")
    return p.parse_args(argv)


def build_config(args: argparse.Namespace) -> ServerConfig:
    return load_config(
        args.config,
        {
            "server": {"state_dir": args.state_dir, "reference": args.reference},
            "zenoh": {"listen": args.listen},
        },
    )


def main(argv: Sequence[str] | None = None, stop: threading.Event | None = None) -> int:
    """Run until SIGTERM/SIGINT (or ``stop`` is set: tests run main() in a thread)."""
    args = parse_args(argv)
    try:
        cfg = build_config(args)
    except ConfigError as e:
        sys.stderr.write(f"merge-server: {e}\n")
        return 2
    configure_logging(args.log_level)
    init_zenoh_logging()
    log.info("merge-server %s starting; config %s", __version__, tomlconfig.dump(cfg))
    stop = stop or threading.Event()
    notifier = Notifier()
    try:
        transport = ServerTransport.open(cfg.zenoh_settings, Keys(cfg.server.prefix))
    except (MergeServerError, ProtocolError, OSError) as e:  # SessionError is an OSError
        log.error("%s", e)
        return 1
    server = MergeServer(cfg, transport, notifier, stop=stop)
    with contextlib.ExitStack() as stack:
        stack.callback(transport.close)  # zenoh closes last
        stack.callback(notifier.close)
        stack.callback(server.shutdown)
        log.info("%s", server.restore())
        server.start_threads()
        notifier.ready("merging")
        listen = cfg.zenoh_settings.listen
        log.info("ready: %s", ", ".join(listen or ()) or "zenoh endpoints from the json5 file")
        try:
            with stop_on_signals(stop):
                server.run()
        finally:
            notifier.stopping("saving state")
    log.info("stopped")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
