"""``fleetmap explore start|stop|home [ROBOT|all]``: exploration on or off, or back home.

Asks each robot (``robot/<id>/cmd/explore``, or ``robot/*/cmd/explore`` for all) and the
merge server (``global/cmd/explore``: it then coordinates the placed robots' goals); prints
one JSON line per reply. A robot answers even without a server (it then explores its own
frontiers); exit status 1 when no robot answered (not running, or this identity may not
command robots: the ACL allows it to operators only).
"""

from __future__ import annotations

import argparse
import json
import sys

from fleetmap.client import add_connection_arguments, connect, keys_from
from protocol.errors import ProtocolError
from protocol.keys import validate_robot_id
from protocol.session import SessionError, close_quietly

__all__ = ["add_arguments", "run"]

ACTIONS = ("start", "stop", "home")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=ACTIONS, help="start, stop, or home (the start pose)")
    p.add_argument("robot", nargs="?", default="all", help="robot id, or all (default)")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for replies")
    add_connection_arguments(p)


def run(args: argparse.Namespace) -> int:
    keys = keys_from(args)
    try:
        robot = "*" if args.robot == "all" else validate_robot_id(args.robot)
    except ProtocolError as e:
        print(f"fleetmap explore: {e}", file=sys.stderr)
        return 2
    if robot == "*":  # every robot's explore verb (not every verb of every robot)
        robot_key = keys.wildcard("robot.cmd").rsplit("/", 1)[0] + "/explore"
    else:
        robot_key = keys.key("robot.cmd", robot, verb="explore")
    server_key = keys.key("global.cmd", verb="explore")
    try:
        session = connect(args)
    except SessionError as e:
        print(f"fleetmap explore: {e}", file=sys.stderr)
        return 1
    answered = 0
    try:
        body = json.dumps({"action": args.action})
        for reply in session.get(robot_key, payload=body, timeout=args.timeout):
            if reply.ok is not None:
                answered += 1
                print(reply.ok.payload.to_bytes().decode(errors="replace"))
            elif reply.err is not None:
                err = reply.err.payload.to_bytes().decode(errors="replace")
                print(json.dumps({"ok": False, "error": err}))
        robots = "all" if robot == "*" else [robot]
        server_body = json.dumps({"action": args.action, "robots": robots})
        for reply in session.get(server_key, payload=server_body, timeout=args.timeout):
            if reply.ok is not None:
                print(reply.ok.payload.to_bytes().decode(errors="replace"))
    finally:
        close_quietly(session)
    if answered == 0:
        print(
            f"fleetmap explore: no robot answered on {robot_key} (not running, or this "
            "identity may not command robots)",
            file=sys.stderr,
        )
        return 1
    return 0
