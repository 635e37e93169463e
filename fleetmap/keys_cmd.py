"""``fleetmap keys``: the stream table, as a user of generic zenoh tools needs it."""

from __future__ import annotations

import argparse
import json
import sys

from protocol.errors import ProtocolError
from protocol.keys import COMMAND_VERBS, STREAMS, Keys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--prefix", default="fleet", help="key prefix of the fleet (default: fleet)")
    p.add_argument("--robot", help="show concrete keys of this robot id instead of wildcards")
    p.add_argument("--json", action="store_true", help="one JSON object per stream")


def run(args: argparse.Namespace) -> int:
    try:
        keys = Keys(args.prefix)
        rows = []
        for s in STREAMS.values():
            if s.per_robot and args.robot:
                key = keys.key(s.name, args.robot, verb="estop" if "{verb}" in s.pattern else None)
                if "{verb}" in s.pattern:
                    key = key.rsplit("/", 1)[0] + "/{" + ",".join(COMMAND_VERBS) + "}"
            else:
                key = keys.wildcard(s.name)
            rate = (
                f"{s.rate_hz:g} Hz"
                if s.rate_hz
                else (f"<= {s.max_rate_hz:g} Hz on change" if s.max_rate_hz else "on demand")
            )
            rows.append(
                {
                    "stream": s.name,
                    "key": key,
                    "kind": s.kind,
                    "encoding": s.encoding or "-",
                    "rate": rate,
                    "priority": s.priority,
                    "congestion": s.congestion,
                    "express": s.express,
                    "description": s.description,
                }
            )
    except ProtocolError as e:
        print(f"fleetmap keys: {e}", file=sys.stderr)
        return 2
    if args.json:
        for r in rows:
            print(json.dumps(r))
        return 0
    width = max(len(str(r["key"])) for r in rows)
    for r in rows:
        print(
            f"{r['key']:<{width}}  {r['kind']:<10} {r['encoding']:<19} {r['rate']:<20} "
            f"{r['priority']}/{r['congestion']}{'/express' if r['express'] else ''}"
        )
    return 0
