"""``robot-agent --config robot.toml``: the daemon on each robot.

Start-up: config (a bad one exits 2, naming file and key), zenoh session (retried with
backoff while the router is unreachable), hardware (lidar, motors; simulated ones when the
config says so), SLAM (resumed from the saved state when configured), then READY=1.
Shutdown on SIGTERM/SIGINT: motors first, then lidar, state saved, zenoh last.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from collections.abc import Sequence

from protocol import tomlconfig
from protocol.daemon import configure_logging, stop_on_signals
from protocol.errors import ConfigError, ProtocolError
from protocol.session import init_zenoh_logging
from protocol.systemd import Notifier
from robot_agent import __version__
from robot_agent.config import load_config
from robot_agent.errors import AgentError
from robot_agent.runtime import AgentRuntime

log = logging.getLogger("robot_agent")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="robot-agent", description=__doc__.splitlines()[0])
    p.add_argument("--config", "-c", help="robot.toml (default: built-in simulated robot)")
    p.add_argument("--robot-id", help="overrides [robot] id")
    p.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING, ERROR")
    p.add_argument("--version", action="version", version=f"robot-agent {__version__}")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None, stop: threading.Event | None = None) -> int:
    """Run until SIGTERM/SIGINT (or ``stop`` is set: tests run main() in a thread)."""
    args = parse_args(argv)
    try:
        cfg = load_config(args.config, {"robot": {"id": args.robot_id}})
    except ConfigError as e:
        sys.stderr.write(f"robot-agent: {e}\n")
        return 2
    configure_logging(args.log_level, robot_id=cfg.robot.id)
    init_zenoh_logging()
    log.info("robot-agent %s starting; config %s", __version__, tomlconfig.dump(cfg))
    stop = stop or threading.Event()
    notifier = Notifier()
    with stop_on_signals(stop):
        try:
            runtime = AgentRuntime.build(cfg, stop, notifier)
        except (AgentError, ProtocolError, OSError) as e:
            log.error("start-up failed: %s", e)
            return 1
        with runtime:
            if runtime.agent is None:
                return 0  # stopped while waiting for the router
            assert runtime.hw is not None
            notifier.ready(f"mapping: {runtime.hw.description}")
            log.info("ready")
            try:
                runtime.agent.run()
            finally:
                notifier.stopping("stopping")
    log.info("stopped")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
