"""Daemon state on disk (the agent's map and pose, the server's fleet): one file, written
atomically, checksummed, and never silently used when damaged.

Format: ``FLEETMAP-STATE\\n`` magic, a little-endian uint32 CRC32 of the body, then the body:
msgpack of ``{"kind": ..., "version": N, "saved_at": unix s, "data": {...}}``. numpy arrays
inside ``data`` (at any depth) are stored as ``{"__nd__": [dtype, shape, bytes]}``.
A file that fails any check raises :class:`StateFileError`; :func:`load_or_move_aside`
moves such a file aside (never deletes it) and says where.
"""

from __future__ import annotations

import struct
import time
import zlib
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from protocol.errors import ProtocolError
from protocol.persist import atomic_write_bytes, move_aside

__all__ = ["StateFileError", "load_or_move_aside", "load_state", "save_state"]

MAGIC = b"FLEETMAP-STATE\n"
_ALLOWED_DTYPES = {
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "float32",
    "float64",
    "bool",
}


class StateFileError(ProtocolError):
    """A state file that is missing parts, damaged, or of another kind/version."""


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        return {"__nd__": [arr.dtype.name, list(arr.shape), arr.tobytes()]}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {str(k): _encode(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_encode(v) for v in obj]
    return obj


def _decode(obj: Any, path: Path) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {"__nd__"}:
            try:
                dtype, shape, raw = obj["__nd__"]
                if dtype not in _ALLOWED_DTYPES:
                    raise ValueError(f"dtype {dtype!r} not allowed")
                arr = np.frombuffer(raw, dtype=np.dtype(dtype)).reshape(shape)
            except (ValueError, TypeError) as e:
                raise StateFileError(f"{path}: bad array in state: {e}") from e
            return arr.copy()
        return {k: _decode(v, path) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_decode(v, path) for v in obj]
    return obj


def save_state(path: str | Path, kind: str, version: int, data: dict[str, Any]) -> int:
    """Write ``data`` atomically; returns the file size in bytes."""
    body = msgpack.packb(
        {"kind": kind, "version": version, "saved_at": time.time(), "data": _encode(data)},
        use_bin_type=True,
    )
    blob = MAGIC + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF) + body
    atomic_write_bytes(Path(path), blob)
    return len(blob)


def load_state(path: str | Path, kind: str, version: int) -> dict[str, Any]:
    """Read a state file written by :func:`save_state`; raise StateFileError when it is
    damaged or of another kind or version. FileNotFoundError passes through."""
    p = Path(path)
    blob = p.read_bytes()
    if not blob.startswith(MAGIC):
        raise StateFileError(f"{p}: not a fleetmap state file (bad magic at byte 0)")
    head = len(MAGIC)
    if len(blob) < head + 4:
        raise StateFileError(f"{p}: truncated at byte {len(blob)} (no checksum)")
    (crc,) = struct.unpack_from("<I", blob, head)
    body = blob[head + 4 :]
    if zlib.crc32(body) & 0xFFFFFFFF != crc:
        raise StateFileError(
            f"{p}: checksum mismatch (file damaged or truncated at byte {len(blob)})"
        )
    try:
        obj = msgpack.unpackb(body, raw=False)
    except (ValueError, msgpack.UnpackException) as e:
        raise StateFileError(f"{p}: undecodable body: {e}") from e
    if not isinstance(obj, dict) or obj.get("kind") != kind:
        got = obj.get("kind") if isinstance(obj, dict) else None
        raise StateFileError(f"{p}: state of kind {got!r}, expected {kind!r}")
    if obj.get("version") != version:
        raise StateFileError(f"{p}: state version {obj.get('version')!r}, expected {version}")
    data = obj.get("data")
    if not isinstance(data, dict):
        raise StateFileError(f"{p}: state has no data table")
    out = _decode(data, p)
    assert isinstance(out, dict)
    return out


def load_or_move_aside(
    path: str | Path,
    kind: str,
    version: int,
) -> tuple[dict[str, Any] | None, str]:
    """``(data, message)``: the state, or None with a message saying why (no file yet, or
    the damaged file was moved aside to <name>.corrupt-<time>)."""
    p = Path(path)
    try:
        return load_state(p, kind, version), f"resumed from {p}"
    except FileNotFoundError:
        return None, f"no saved state at {p}"
    except (StateFileError, OSError) as e:
        try:
            moved = move_aside(p)
        except OSError as e2:
            return None, f"{e}; could not move it aside: {e2}"
        return None, f"{e}; moved aside to {moved}"
