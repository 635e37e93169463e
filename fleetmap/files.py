"""Rewriting a configuration file in place without losing its owner or mode."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from protocol.persist import atomic_write_bytes

__all__ = ["replace_file"]


def replace_file(path: str | os.PathLike[str], data: bytes, *, new_mode: int = 0o644) -> None:
    """Atomically replace ``path`` with ``data``. An existing file keeps its mode, owner and
    group (as far as this process may set them: e.g. ``root:fleetmap 0640`` for a file the
    daemon reads); a new file gets ``new_mode``."""
    p = Path(path)
    try:
        st: os.stat_result | None = p.stat()
    except FileNotFoundError:
        st = None
    atomic_write_bytes(p, data)
    if st is None:
        os.chmod(p, new_mode)
        return
    with contextlib.suppress(PermissionError):
        os.chown(p, st.st_uid, st.st_gid)
    os.chmod(p, st.st_mode & 0o7777)
