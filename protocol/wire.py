"""Envelope (msgpack or JSON) and strict field readers shared by every message type.

A message on the wire is a map ``{"v": SCHEMA_VERSION, "type": "<tag>", <fields>...}``.
Readers validate one field at a time and raise :class:`DecodeError` naming
``<type>.<field>``; a message object is only built after every field passed.
Unknown extra fields are ignored so that a newer peer of the same schema version can add
optional fields; a different schema version is rejected.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Any

import msgpack

from protocol.errors import DecodeError

__all__ = [
    "MAX_JSON_BYTES",
    "MAX_MAP_MESSAGE_BYTES",
    "MAX_MESSAGE_BYTES",
    "SCHEMA_VERSION",
    "Fields",
    "pack",
    "unpack",
]

SCHEMA_VERSION = 1
MAX_MESSAGE_BYTES = 64 * 1024 * 1024  # a whole compressed map fits many times over
MAX_JSON_BYTES = 1024 * 1024
# one robot map message (snapshot or delta): a 4000 x 4000 grid (200 m square at 5 cm) is
# 16 MiB before compression, and maps are compressed; checked on the payload's length
# before a byte is copied or decoded
MAX_MAP_MESSAGE_BYTES = 16 * 1024 * 1024


def pack(tag: str, fields: Mapping[str, Any], *, as_json: bool = False) -> bytes:
    body = {"v": SCHEMA_VERSION, "type": tag, **fields}
    if as_json:
        return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()
    out = msgpack.packb(body, use_bin_type=True)
    assert isinstance(out, bytes)
    return out


def unpack(data: bytes | bytearray | memoryview, tag: str) -> Fields:
    """Parse an envelope (JSON if it starts with ``{``, else msgpack) of message type ``tag``."""
    raw = bytes(data)
    if not raw:
        raise DecodeError(f"{tag}: empty payload")
    if len(raw) > MAX_MESSAGE_BYTES:
        raise DecodeError(f"{tag}: payload of {len(raw)} bytes exceeds {MAX_MESSAGE_BYTES}")
    obj: object
    if raw.lstrip()[:1] == b"{":
        if len(raw) > MAX_JSON_BYTES:
            raise DecodeError(f"{tag}: JSON payload of {len(raw)} bytes exceeds {MAX_JSON_BYTES}")
        try:
            obj = json.loads(raw)
        except (ValueError, RecursionError) as e:
            pos = getattr(e, "pos", None)
            where = f" at byte {pos}" if pos is not None else ""
            raise DecodeError(f"{tag}: invalid JSON{where}: {e}") from e
    else:
        try:
            obj = msgpack.unpackb(
                raw,
                raw=False,
                strict_map_key=True,
                max_str_len=1 << 20,
                max_bin_len=MAX_MESSAGE_BYTES,
                max_array_len=1 << 20,
                max_map_len=1 << 16,
                max_ext_len=0,
            )
        except msgpack.ExtraData as e:
            extra = len(getattr(e, "extra", b""))
            raise DecodeError(f"{tag}: {extra} trailing bytes after the message") from e
        except (ValueError, TypeError, msgpack.UnpackException, RecursionError) as e:
            raise DecodeError(f"{tag}: invalid msgpack: {e}") from e
    if not isinstance(obj, dict):
        raise DecodeError(f"{tag}: expected a map at top level, got {type(obj).__name__}")
    f = Fields(obj, tag)
    version = f.integer("v", lo=0, hi=1 << 16)
    if version != SCHEMA_VERSION:
        raise DecodeError(
            f"{tag}.v: schema version {version} not supported (want {SCHEMA_VERSION})"
        )
    got = f.text("type", max_len=64)
    if got != tag:
        raise DecodeError(f"{tag}.type: expected message type {tag!r}, got {got!r}")
    return f


class Fields:
    """Typed, bounded access to the fields of one decoded message."""

    def __init__(self, obj: Mapping[str, Any], where: str) -> None:
        self._obj = obj
        self.where = where

    def error(self, key: str, message: str) -> DecodeError:
        return DecodeError(f"{self.where}.{key}: {message}")

    def has(self, key: str) -> bool:
        return key in self._obj and self._obj[key] is not None

    def _get(self, key: str) -> Any:
        if key not in self._obj:
            raise self.error(key, "missing")
        return self._obj[key]

    def sub(self, key: str) -> Fields:
        v = self._get(key)
        if not isinstance(v, dict):
            raise self.error(key, f"expected a map, got {type(v).__name__}")
        return Fields(v, f"{self.where}.{key}")

    def text(
        self,
        key: str,
        *,
        max_len: int = 256,
        choices: tuple[str, ...] | None = None,
        pattern: re.Pattern[str] | None = None,
    ) -> str:
        v = self._get(key)
        if not isinstance(v, str):
            raise self.error(key, f"expected a string, got {type(v).__name__}")
        if len(v) > max_len:
            raise self.error(key, f"string of {len(v)} characters exceeds {max_len}")
        if choices is not None and v not in choices:
            raise self.error(key, f"{v!r} is not one of {choices}")
        if pattern is not None and not pattern.fullmatch(v):
            raise self.error(key, f"{v!r} does not match {pattern.pattern}")
        return v

    def real(self, key: str, *, lo: float = -math.inf, hi: float = math.inf) -> float:
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(key, f"expected a number, got {type(v).__name__}")
        x = float(v)
        if not math.isfinite(x):
            raise self.error(key, f"must be finite, got {x}")
        if not lo <= x <= hi:
            raise self.error(key, f"{x} out of range [{lo}, {hi}]")
        return x

    def integer(self, key: str, *, lo: int, hi: int) -> int:
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {type(v).__name__}")
        if not lo <= v <= hi:
            raise self.error(key, f"{v} out of range [{lo}, {hi}]")
        return v

    def flag(self, key: str) -> bool:
        v = self._get(key)
        if not isinstance(v, bool):
            raise self.error(key, f"expected true/false, got {type(v).__name__}")
        return v

    def blob(self, key: str, *, max_len: int = MAX_MESSAGE_BYTES) -> bytes:
        v = self._get(key)
        if not isinstance(v, bytes):
            raise self.error(key, f"expected binary data, got {type(v).__name__}")
        if len(v) > max_len:
            raise self.error(key, f"{len(v)} bytes exceed {max_len}")
        return v

    def reals(
        self, key: str, n: int, *, lo: float = -math.inf, hi: float = math.inf
    ) -> tuple[float, ...]:
        v = self._get(key)
        if not isinstance(v, list | tuple) or len(v) != n:
            raise self.error(key, f"expected a list of {n} numbers")
        out = []
        for i, item in enumerate(v):
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise self.error(f"{key}[{i}]", f"expected a number, got {type(item).__name__}")
            x = float(item)
            if not math.isfinite(x) or not lo <= x <= hi:
                raise self.error(f"{key}[{i}]", f"{x} not finite or out of range [{lo}, {hi}]")
            out.append(x)
        return tuple(out)

    def integers(self, key: str, n: int, *, lo: int, hi: int) -> tuple[int, ...]:
        v = self._get(key)
        if not isinstance(v, list | tuple) or len(v) != n:
            raise self.error(key, f"expected a list of {n} integers")
        for i, item in enumerate(v):
            if isinstance(item, bool) or not isinstance(item, int) or not lo <= item <= hi:
                raise self.error(f"{key}[{i}]", f"expected an integer in [{lo}, {hi}]: {item!r}")
        return tuple(v)

    def items(self, key: str, *, max_items: int = 1024) -> list[Fields]:
        v = self._get(key)
        if not isinstance(v, list | tuple):
            raise self.error(key, f"expected a list, got {type(v).__name__}")
        if len(v) > max_items:
            raise self.error(key, f"{len(v)} items exceed {max_items}")
        out = []
        for i, item in enumerate(v):
            if not isinstance(item, dict):
                raise self.error(f"{key}[{i}]", f"expected a map, got {type(item).__name__}")
            out.append(Fields(item, f"{self.where}.{key}[{i}]"))
        return out

    def counters(self, key: str, *, max_items: int = 256) -> dict[str, int]:
        """A flat ``{name: non-negative int}`` map (counters in status messages)."""
        return {k: int(v) for k, v in self._scalar_map(key, max_items, number=False).items()}

    def numbers(self, key: str, *, max_items: int = 256) -> dict[str, float]:
        """A flat ``{name: finite number}`` map (timings in status messages)."""
        return {k: float(v) for k, v in self._scalar_map(key, max_items, number=True).items()}

    def _scalar_map(self, key: str, max_items: int, *, number: bool) -> dict[str, int | float]:
        v = self._get(key)
        if not isinstance(v, dict):
            raise self.error(key, f"expected a map, got {type(v).__name__}")
        if len(v) > max_items:
            raise self.error(key, f"{len(v)} entries exceed {max_items}")
        out: dict[str, int | float] = {}
        for name, item in v.items():
            if not isinstance(name, str) or len(name) > 64:
                raise self.error(key, f"bad entry name {name!r}")
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise self.error(f"{key}.{name}", f"expected a number, got {type(item).__name__}")
            if number:
                if not math.isfinite(float(item)):
                    raise self.error(f"{key}.{name}", "must be finite")
                out[name] = float(item)
            else:
                if not isinstance(item, int) or item < 0:
                    raise self.error(f"{key}.{name}", f"expected a non-negative integer: {item}")
                out[name] = item
        return out
