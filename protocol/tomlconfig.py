"""TOML tables -> frozen dataclasses, strictly: unknown keys, wrong types and bad values
raise :class:`ConfigError` naming the file and ``[table] key``.

Both daemons describe their configuration as a root dataclass whose fields are dataclasses
(one per TOML table) with defaults; :func:`load` fills it from defaults, then the file, then
overrides (CLI flags). A dataclass may define ``validate(self) -> None`` raising ValueError;
the message is wrapped with the table name.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from protocol.errors import ConfigError

__all__ = ["dump", "load", "parse"]

T = TypeVar("T")


def load(
    cls: type[T], path: str | Path | None, overrides: Mapping[str, Mapping[str, Any]] | None = None
) -> T:
    """Read ``path`` (None: defaults only) into ``cls``; ``overrides`` is ``{table: {key: v}}``."""
    data: dict[str, Any] = {}
    name = str(path) if path is not None else "<defaults>"
    if path is not None:
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except FileNotFoundError as e:
            raise ConfigError("config file not found", path=name) from e
        except OSError as e:
            raise ConfigError(f"cannot read config file: {e}", path=name) from e
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"invalid TOML: {e}", path=name) from e
    for table, values in (overrides or {}).items():
        merged = dict(data.get(table, {}))
        merged.update({k: v for k, v in values.items() if v is not None})
        data[table] = merged
    return parse(cls, data, source=name)


def parse(cls: type[T], data: Mapping[str, Any], *, source: str = "<config>") -> T:
    return typing.cast(T, _build(cls, data, source, ""))


def _build(cls: type[Any], data: Any, source: str, where: str) -> Any:
    label = f"[{where}]" if where else "top level"
    if not isinstance(data, Mapping):
        raise ConfigError(f"expected a table, got {type(data).__name__}", path=source, key=label)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown key(s) {unknown}; known: {sorted(fields)}", path=source, key=label
        )
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        sub = f"{where}.{key}" if where else key
        kwargs[key] = _convert(hints[key], value, source, sub)
    try:
        obj = cls(**kwargs)
        validate = getattr(obj, "validate", None)
        if callable(validate):
            validate()
    except (ValueError, TypeError) as e:
        raise ConfigError(str(e), path=source, key=label) from e
    return obj


def _key_label(where: str) -> str:
    table, _, key = where.rpartition(".")
    return f"[{table}] {key}" if table else key


def _convert(tp: Any, value: Any, source: str, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)

    def fail(msg: str) -> ConfigError:
        return ConfigError(msg, path=source, key=_key_label(where))

    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _build(tp, value, source, where)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for alt in args:
            if alt is type(None):
                continue
            try:
                return _convert(alt, value, source, where)
            except ConfigError as e:
                errors.append(str(e).rsplit(": ", 1)[-1])
        raise fail(f"{value!r} does not fit: {'; '.join(errors)}")
    if origin is typing.Literal:
        if value not in args:
            raise fail(f"{value!r} is not one of {list(args)}")
        return value
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise fail(f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail(f"expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise fail(f"expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise fail(f"expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise fail(f"expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, source, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise fail(f"expected a list of {len(args)} items, got {len(value)}")
        return tuple(
            _convert(a, v, source, f"{where}[{i}]")
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin in (dict, Mapping, typing.Mapping) or tp in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise fail(f"expected a table, got {value!r}")
        vt = args[1] if len(args) == 2 else Any
        return {str(k): _convert(vt, v, source, f"{where}.{k}") for k, v in value.items()}
    raise fail(f"unsupported config type {tp!r}")  # pragma: no cover - a programming error


def dump(obj: Any) -> dict[str, Any]:
    """The effective configuration as plain data (for the start-up log line)."""
    return typing.cast(dict[str, Any], _plain(obj))


def _plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [_plain(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: _plain(v) for k, v in obj.items()}
    return obj
