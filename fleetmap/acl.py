"""Who may do what on a fleet's zenoh network: the router's ``access_control`` table.

The merge server's session is the zenoh router and every robot, operator console and viewer
is a client of it, so the router is where the fleet is policed. Each client is known by an
identity: the common name of its mTLS certificate (``auth="tls"``) or its ``usrpwd`` user
name (``auth="usrpwd"``). Roles, with ``P`` the key prefix (``fleet``):

- **server** (the merge server when it runs as a client of a separate router): everything
  under ``P/**``, and the admin space.
- **operator**: reads everything, publishes velocity commands (``P/robot/*/cmd_vel``),
  calls commands (the key table's ``{verb}`` queryables: ``P/robot/*/cmd/*``,
  ``P/global/cmd/*``) and reads the router's admin space (``@/*/router/**``: sessions,
  links, metrics; what ``zenoh network`` shows).
- **viewer**: subscribes to anything under ``P/**`` and queries the data queryables (the
  maps: ``P/robot/*/map``, ``P/global/map``); may not put, serve, reply or call a command.
- **ros2** (``fleetmap ros2`` / ``fleetmap record``, the ROS 2 gateway on a laptop): what a
  viewer may do, under its own identity so it can be granted or revoked on its own.
- **robot <id>**: publishes, serves and declares liveliness only under ``P/robot/<id>/**``
  (and never a velocity command, not even its own), subscribes to ``P/global/**`` and
  queries the global data queryables; it cannot read other robots or call any command.

Queryables come from protocol.keys.STREAMS, so a new command or data queryable in the key
table lands on the right side after regenerating.

Anything else, and any client whose identity is not listed, is denied
(``default_permission: "deny"``). zenoh evaluates ingress rules on what a client sends to
the router and egress rules on what the router forwards to it; a deny rule that covers a
key wins over an allow rule. Everything the router forwards to a known client is allowed
(rule ``deliver``): what actually reaches a client is bounded by what its ingress rules let
it subscribe to, query or serve, and the declarations it receives are what lets its own
publishers find their subscribers.

A denied message is dropped silently (the sender's ``put()`` returns normally), so every rule
here is proven by tests/integration/test_acl*.py with a positive control.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from protocol.keys import DEFAULT_PREFIX, STREAMS, Keys, validate_prefix

__all__ = [
    "MESSAGES",
    "AclError",
    "Auth",
    "FleetIdentities",
    "Role",
    "access_control",
]

Auth = Literal["tls", "usrpwd"]
Role = Literal["server", "operator", "viewer", "ros2", "robot"]

# Every message kind zenoh 1.x access control knows.
MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)
READ = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
# The router's admin space (read-only in deploy/zenoh/router-*.json5): who is connected.
ADMIN = ("@/*/router", "@/*/router/**")

# Operators, viewers and servers are named like robots (they end up in certificate common
# names, usrpwd dictionaries and file names); ':' would break a usrpwd dictionary line.
_IDENTITY_RE = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,62}$")


class AclError(ValueError):
    """An identity list that cannot make a sound access-control table."""


@dataclass(frozen=True)
class FleetIdentities:
    """The identities of one fleet, by role. Robot ids follow protocol.keys rules."""

    robots: tuple[str, ...]
    servers: tuple[str, ...] = ("merge-server",)
    operators: tuple[str, ...] = ("operator",)
    viewers: tuple[str, ...] = ("viewer",)
    ros2: tuple[str, ...] = ()  # ROS 2 gateways (fleetmap ros2 / record); none unless named

    def __post_init__(self) -> None:
        keys = Keys()
        seen: dict[str, Role] = {}
        for role, names in self.by_role():
            for name in names:
                if role == "robot":
                    try:
                        keys.robot_all(name)
                    except ValueError as e:
                        raise AclError(f"robot {name!r}: {e}") from e
                elif not isinstance(name, str) or not _IDENTITY_RE.fullmatch(name):
                    raise AclError(
                        f"invalid {role} identity {name!r}: use 1-63 characters of a-z, 0-9, "
                        "'_', '-' and '.', starting with a letter or digit"
                    )
                if name in seen:
                    raise AclError(
                        f"identity {name!r} is listed twice (as {seen[name]} and as {role}); "
                        "one identity has one role"
                    )
                seen[name] = role

    def by_role(self) -> list[tuple[Role, tuple[str, ...]]]:
        return [
            ("server", self.servers),
            ("operator", self.operators),
            ("viewer", self.viewers),
            ("ros2", self.ros2),
            ("robot", self.robots),
        ]

    def all(self) -> list[tuple[str, Role]]:
        """Every identity with its role, servers first, robots last."""
        return [(name, role) for role, names in self.by_role() for name in names]


def _rule(
    rid: str, permission: str, flows: Sequence[str], messages: Iterable[str], keys: Sequence[str]
) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": permission,
        "flows": list(flows),
        "messages": list(messages),
        "key_exprs": list(keys),
    }


def _subject(sid: str, name: str, auth: Auth) -> dict[str, Any]:
    if auth == "tls":
        return {"id": sid, "cert_common_names": [name], "link_protocols": ["tls"]}
    return {"id": sid, "usernames": [name]}


def access_control(
    ids: FleetIdentities, *, auth: Auth = "tls", prefix: str = DEFAULT_PREFIX
) -> dict[str, Any]:
    """zenoh's ``access_control`` table (a JSON-able dict) for the router of this fleet."""
    if auth not in ("tls", "usrpwd"):
        raise AclError(f"unknown auth {auth!r}; expected 'tls' or 'usrpwd'")
    validate_prefix(prefix)
    keys = Keys(prefix)
    everything = keys.everything()
    drive = [keys.wildcard("robot.cmd_vel")]
    # queryables from the key table: commands (a {verb} in the key) vs data (maps, ...)
    queryables = [s for s in STREAMS.values() if s.kind == "queryable"]
    commands = [keys.wildcard(s.name) for s in queryables if "{verb}" in s.pattern]
    data = [keys.wildcard(s.name) for s in queryables if "{verb}" not in s.pattern]
    global_data = [k for k in data if not k.startswith(f"{prefix}/robot/")]
    glob = f"{prefix}/global/**"
    rules = [
        _rule("deliver", "allow", ["egress"], MESSAGES, [everything]),
        _rule("server-all", "allow", ["ingress"], MESSAGES, [everything]),
        _rule("read", "allow", ["ingress"], READ, [everything]),
        _rule("query-data", "allow", ["ingress"], ["query"], data),
        _rule("drive", "allow", ["ingress"], ["put", "delete"], drive),
        _rule("call-commands", "allow", ["ingress"], ["query"], commands),
        _rule("robot-read-global", "allow", ["ingress"], READ, [glob]),
        _rule("robot-query-global", "allow", ["ingress"], ["query"], global_data),
        _rule("robots-never-drive", "deny", ["ingress"], ["put", "delete"], drive + commands),
        _rule("admin-read", "allow", ["ingress"], ["query"], list(ADMIN)),
        _rule("admin-replies", "allow", ["egress"], ["reply"], list(ADMIN)),
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    role_rules: dict[Role, list[str]] = {
        "server": ["server-all", "deliver", "admin-read", "admin-replies"],
        "operator": [
            "read",
            "query-data",
            "drive",
            "call-commands",
            "deliver",
            "admin-read",
            "admin-replies",
        ],
        "viewer": ["read", "query-data", "deliver"],
        "ros2": ["read", "query-data", "deliver"],
    }
    for name, role in ids.all():
        sid = f"{role}-{name}"
        subjects.append(_subject(sid, name, auth))
        if role == "robot":
            own = f"robot-{name}-own"
            rules.append(
                _rule(
                    own,
                    "allow",
                    ["ingress"],
                    [
                        "put",
                        "delete",
                        "declare_subscriber",
                        "declare_queryable",
                        "reply",
                        "liveliness_token",
                    ],
                    [keys.robot_all(name)],
                )
            )
            names = [own, "robot-read-global", "robot-query-global", "robots-never-drive"]
            names.append("deliver")
        else:
            names = role_rules[role]
        policies.append({"id": sid, "rules": names, "subjects": [sid]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
