"""The router's ``usrpwd`` dictionary file: one ``user:password`` line per identity.

zenoh's ``transport/auth/usrpwd/dictionary_file`` holds the credentials every client must
present (the password never crosses the network: zenoh answers a nonce challenge with an
HMAC of it). :func:`ensure_users` adds missing identities with strong random passwords and
never changes an existing one, so it can be re-run whenever the fleet grows.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterable
from pathlib import Path

from fleetmap.files import replace_file

__all__ = ["UserDictionaryError", "ensure_users", "read_users"]


class UserDictionaryError(ValueError):
    """A dictionary file that is unreadable or has a malformed line (named by number)."""


def read_users(path: str | os.PathLike[str]) -> dict[str, str]:
    """``{user: password}`` from ``path`` (empty when the file does not exist)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {}
    except (OSError, UnicodeDecodeError) as e:
        raise UserDictionaryError(f"{p}: cannot read: {e}") from e
    users: dict[str, str] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise UserDictionaryError(f"{p}:{n}: expected 'user:password', got {line!r}")
        if user != user.strip() or password != password.strip():
            raise UserDictionaryError(f"{p}:{n}: spaces around {user.strip()!r} or its password")
        if user in users:
            raise UserDictionaryError(f"{p}:{n}: user {user!r} is listed twice")
        users[user] = password
    return users


def ensure_users(path: str | os.PathLike[str], names: Iterable[str]) -> list[str]:
    """Give every name in ``names`` a line in ``path``; returns the names that were added.

    Existing lines are kept byte for byte; the file is written atomically and only when
    something was added. A new file gets mode 0600 (it holds secrets); an existing one keeps
    its mode and owner (``root:fleetmap 0640`` once installed).
    """
    p = Path(path)
    existing = read_users(p)
    added = [n for n in dict.fromkeys(names) if n not in existing]
    if not added:
        return []
    old = p.read_bytes() if p.exists() else b""
    if old and not old.endswith(b"\n"):
        old += b"\n"
    new = "".join(f"{n}:{secrets.token_urlsafe(24)}\n" for n in added).encode()
    replace_file(p, old + new, new_mode=0o600)
    return added
