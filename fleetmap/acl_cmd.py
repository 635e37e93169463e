"""``fleetmap acl``: generate the fleet's zenoh access control (and usrpwd credentials).

    fleetmap acl --robots r1,r2                      # print a json5 document
    fleetmap acl --robots r1,r2 --config /etc/fleetmap/zenoh/router-tls.json5
    fleetmap acl --auth usrpwd --robots r1,r2 --config router-lan.json5 --users users.txt
    fleetmap acl --robots r1,r2 --config router-tls.json5 --check   # exit 1 if stale

With ``--config`` the block between the ``// >>> fleetmap acl`` and ``// <<< fleetmap acl``
lines of that router config is replaced in place (everything else is kept) and the file is
checked by zenoh before it is written. With ``--users`` every identity gets a random
password in the usrpwd dictionary unless it already has one.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from fleetmap.acl import AclError, FleetIdentities, access_control
from fleetmap.acl_file import AclFileError, render_block, render_document, replace_block
from fleetmap.files import replace_file
from fleetmap.user_dictionary import UserDictionaryError, ensure_users
from protocol.errors import ProtocolError
from protocol.keys import DEFAULT_PREFIX


def _names(value: str) -> list[str]:
    return [n.strip() for n in value.split(",") if n.strip()]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--robots",
        action="append",
        required=True,
        metavar="ID[,ID...]",
        help="robot ids (comma-separated, repeatable); each may publish only under its own id",
    )
    p.add_argument(
        "--auth",
        choices=("tls", "usrpwd"),
        default="tls",
        help="identify clients by mTLS certificate common name (tls, default) or usrpwd user",
    )
    p.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix of the fleet")
    for role, default, what in (
        ("operators", "operator", "may drive robots and call their commands"),
        ("viewers", "viewer", "may only read"),
        ("servers", "merge-server", "may do anything (a merge server that is not the router)"),
        ("ros2", "", "ROS 2 gateways: fleetmap ros2 and record, read-only"),
    ):
        p.add_argument(
            f"--{role}",
            action="append",
            metavar="NAME[,NAME...]",
            help=f"{role} identities ({what}; default: {default or 'none'}; '' for none)",
        )
    p.add_argument("--config", type=Path, help="router json5 whose marked block is replaced")
    p.add_argument(
        "--check",
        action="store_true",
        help="with --config: change nothing, exit 1 if the block is not what would be written",
    )
    p.add_argument(
        "--users",
        type=Path,
        help="usrpwd dictionary file to create or extend with every identity (mode 0600)",
    )


def _role(values: list[str] | None, default: str) -> tuple[str, ...]:
    if values is None:
        return (default,) if default else ()
    return tuple(n for v in values for n in _names(v))


def _command(args: argparse.Namespace, ids: FleetIdentities) -> str:
    parts = ["fleetmap", "acl", "--auth", args.auth]
    if args.prefix != DEFAULT_PREFIX:
        parts += ["--prefix", args.prefix]
    parts += ["--robots", ",".join(ids.robots)]
    for flag, names, default in (
        ("--operators", ids.operators, ("operator",)),
        ("--viewers", ids.viewers, ("viewer",)),
        ("--servers", ids.servers, ("merge-server",)),
        ("--ros2", ids.ros2, ()),
    ):
        if names != default:
            parts += [flag, ",".join(names)]
    return shlex.join(parts)


def _comments(ids: FleetIdentities, prefix: str) -> dict[str, str]:
    notes = {
        "deliver": "what the router forwards to a known client (bounded by what it may "
        "subscribe to, query or serve)",
        "robots-never-drive": "deny wins over allow: no robot publishes velocity commands "
        "or calls commands, not even its own",
        "admin-read": "the router's admin space (sessions, links): what `zenoh network` reads",
    }
    for name in ids.robots:
        notes[f"robot-{name}-own"] = (
            f"robot {name} publishes and serves only under {prefix}/robot/{name}/**"
        )
    return notes


def run(args: argparse.Namespace) -> int:
    try:
        ids = FleetIdentities(
            robots=tuple(n for v in args.robots for n in _names(v)),
            servers=_role(args.servers, "merge-server"),
            operators=_role(args.operators, "operator"),
            viewers=_role(args.viewers, "viewer"),
            ros2=_role(args.ros2, ""),
        )
        if not ids.robots:
            raise AclError("--robots names no robot")
        acl = access_control(ids, auth=args.auth, prefix=args.prefix)
        command = _command(args, ids)
        comments = _comments(ids, args.prefix)
        if args.check and args.config is None:
            raise AclError("--check needs --config")
        if args.config is None:
            sys.stdout.write(render_document(acl, command=command, comments=comments))
        else:
            path: Path = args.config
            try:
                old = path.read_text(encoding="utf-8")
            except OSError as e:
                raise AclFileError(f"{path}: cannot read: {e}") from e
            block = render_block(acl, command=command, comments=comments)
            new = replace_block(old, block, path=str(path))
            if args.check:
                if new != old:
                    print(
                        f"{path}: access_control block is out of date; run: {command} "
                        f"--config {shlex.quote(str(path))}",
                        file=sys.stderr,
                    )
                    return 1
                print(f"{path}: access_control block is up to date", file=sys.stderr)
            elif new != old:
                replace_file(path, new.encode("utf-8"))
                print(f"{path}: access_control block written", file=sys.stderr)
            else:
                print(f"{path}: access_control block already up to date", file=sys.stderr)
        if args.users is not None and not args.check:
            if args.auth != "usrpwd":
                print("fleetmap acl: note: --users is for --auth usrpwd", file=sys.stderr)
            added = ensure_users(args.users, [name for name, _ in ids.all()])
            for name in added:
                print(f"{args.users}: added {name} with a random password", file=sys.stderr)
    except (AclError, AclFileError, UserDictionaryError, ProtocolError) as e:
        print(f"fleetmap acl: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"fleetmap acl: {e}", file=sys.stderr)
        return 1
    return 0
