"""Files that must never be half-written: atomic replace, and moving a bad file aside."""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from pathlib import Path

__all__ = ["atomic_write_bytes", "move_aside"]


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the new one, never a
    mix: a temp file in the same directory, fsync, rename, fsync of the directory."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    if fsync:
        with contextlib.suppress(OSError):
            dfd = os.open(p.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)


def move_aside(path: str | os.PathLike[str], reason: str = "corrupt") -> Path:
    """Rename a bad file to ``<name>.<reason>-<timestamp>`` (never delete it); return the
    new path so the caller can log it."""
    p = Path(path)
    stamp = time.strftime("%Y%m%dT%H%M%S")
    target = p.with_name(f"{p.name}.{reason}-{stamp}")
    n = 1
    while target.exists():
        target = p.with_name(f"{p.name}.{reason}-{stamp}-{n}")
        n += 1
    os.replace(p, target)
    return target
