"""``fleetmap``: the user's umbrella command.

Each subcommand lives in the package that owns it and exposes
``add_arguments(parser)`` and ``run(args) -> int``; this table only names them, and a
subcommand's module is imported only when it runs (``fleetmap keys`` stays instant on a Pi
and never loads OpenCV or zenoh).

Exit codes: 0 success, 1 failure, 2 bad input or usage, 3 "done, but not everything could
be placed/merged" (``merge``), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from fleetmap import __version__

__all__ = ["COMMANDS", "main"]

# name -> ("module" or "module:object", one-line help). The module (or object) defines
# add_arguments(parser) and run(args) -> int.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("fleetmap.demo", "a simulated fleet maps a building; the merge server merges it"),
    "config": ("fleetmap.config_cmd", "example robot.toml/server.toml, or check a config file"),
    "keys": ("fleetmap.keys_cmd", "print the key expressions, encodings and QoS of every stream"),
    "inspect": ("fleetmap.tools:InspectCommand", "robots of a running fleet, status, placement"),
    "watch": ("fleetmap.tools:WatchCommand", "print the decoded samples of a key expression"),
    "get-map": ("fleetmap.tools:GetMapCommand", "fetch a robot's or the global map to YAML+PGM"),
    "drive": ("fleetmap.tools:DriveCommand", "teleop a robot (repeats while held, stops on exit)"),
    "explore": ("fleetmap.explore_cmd", "start/stop exploring, or send robots home (start pose)"),
    "view": ("fleetmap.view.command", "the fleet live in a browser: map, robots, steering"),
    "motors": ("robot_agent.cli.motors", "check motor pins, calibrate wheel polarity, motors off"),
    "merge": ("merge_server.cli.merge", "merge map_server maps into the first map's frame"),
    "acl": ("fleetmap.acl_cmd", "generate the router's zenoh access control for a fleet"),
    "ros2": ("fleetmap.ros2.commands:Ros2Command", "the fleet live in ROS 2 (RViz) via zenoh"),
    "record": ("fleetmap.ros2.commands:RecordCommand", "record the fleet to a rosbag2 (MCAP)"),
    "replay": ("fleetmap.ros2.commands:ReplayCommand", "publish a recording back into a fleet"),
    "lidar": ("robot_agent.cli.lidar", "ask an RPLIDAR for info/health/modes, or stream scans"),
    "slam": ("robot_agent.cli.slam", "replay a scan log through the SLAM: map, trajectory"),
    "sim-log": ("robot_agent.cli.sim_log", "record a simulated robot's run through a map"),
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fleetmap",
        description="fleetmap: multi-robot 2D mapping over zenoh, no ROS.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="commands:\n" + "\n".join(f"  {n:<10} {h}" for n, (_, h) in COMMANDS.items()),
    )
    p.add_argument("--version", action="version", version=f"fleetmap {__version__}")
    p.add_argument(
        "command",
        choices=sorted(COMMANDS),
        metavar="COMMAND",
        help="one of: " + ", ".join(COMMANDS),
    )
    p.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    top = _parser().parse_args(argv)
    target, help_text = COMMANDS[top.command]
    module_name, _, attr = target.partition(":")
    module = importlib.import_module(module_name)
    if attr:
        module = getattr(module, attr)
    sub = argparse.ArgumentParser(prog=f"fleetmap {top.command}", description=help_text)
    module.add_arguments(sub)
    args = sub.parse_args(top.args)
    try:
        return int(module.run(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
