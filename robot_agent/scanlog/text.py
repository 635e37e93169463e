"""Line-oriented log files, gzip or plain: numbered lines, a truncated tail tolerated."""

from __future__ import annotations

import gzip
import logging
import os
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from robot_agent.scanlog.errors import ScanLogError

__all__ = ["Line", "is_gzip", "is_number", "read_head", "text_lines"]

log = logging.getLogger(__name__)

Line = tuple[int, str, bool]  # line number (1-based), text, whether it ended with '\n'


def is_gzip(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(2) == b"\x1f\x8b"


def _open(path: Path) -> IO[bytes]:
    if is_gzip(path):
        return gzip.open(path, "rb")  # type: ignore[return-value]
    return open(path, "rb")


def read_head(path: str | os.PathLike[str], size: int = 65536) -> bytes:
    """The first ``size`` bytes of the file's content (decompressed if gzip)."""
    p = Path(path)
    try:
        with _open(p) as f:
            return f.read(size)
    except (EOFError, zlib.error, gzip.BadGzipFile):
        with gzip.open(p, "rb") as f:  # a truncated gzip: whatever decompresses
            out = b""
            try:
                while len(out) < size:
                    chunk = f.read(4096)
                    if not chunk:
                        break
                    out += chunk
            except (EOFError, zlib.error, gzip.BadGzipFile):
                pass
            return out
    except OSError as e:
        raise ScanLogError(f"cannot read: {e}", path=str(p)) from e


def text_lines(path: str | os.PathLike[str]) -> Iterator[Line]:
    """Every line with its number; a gzip stream cut short ends with a warning."""
    p = Path(path)
    try:
        f = _open(p)
    except OSError as e:
        raise ScanLogError(f"cannot read: {e}", path=str(p)) from e
    n = 0
    with f:
        try:
            for raw in f:
                n += 1
                complete = raw.endswith(b"\n")
                yield n, raw.decode("latin-1").rstrip("\r\n"), complete
        except (EOFError, zlib.error, gzip.BadGzipFile) as e:
            log.warning("%s: compressed stream ends early after line %d (%s)", p, n, e)


def is_number(token: str) -> bool:
    """Whether a whitespace-separated token of a text log parses as a float."""
    try:
        float(token)
    except ValueError:
        return False
    return True
