"""Configuration plumbing: TOML files -> plain dicts -> frozen dataclasses, and back.

Precedence is CLI > file > defaults: load the file with `load_toml`, apply the command-line
overrides with `merge_overrides`, then build the stage's frozen dataclass with
`dataclass_from_dict`, whose field defaults fill whatever is still missing. Every problem (missing
file, TOML syntax, unknown key, wrong type, invalid value) raises `ConfigError` with one line that
names the offending key as a dotted path (`train.lr`).
"""

from __future__ import annotations

import dataclasses
import os
import tomllib as _toml  # Python >= 3.11 (pyproject's requires-python)
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar, Union

from rccm_verify.errors import ConfigError

__all__ = [
    "dataclass_from_dict",
    "dataclass_to_dict",
    "load_toml",
    "merge_overrides",
    "load_dataclass",
]

T = TypeVar("T")


def _key(where: str, name: str | int) -> str:
    if isinstance(name, int):
        return f"{where}[{name}]"
    return f"{where}.{name}" if where else str(name)


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, where: str) -> Any:
    """Check `value` against the annotation `tp` and convert it (lists -> tuples, int -> float)."""
    label = where or "value"
    if tp is Any:
        return value
    origin = typing.get_origin(tp)
    if origin is Union or origin is types.UnionType:
        for option in typing.get_args(tp):
            try:
                return _convert(value, option, where)
            except ConfigError:
                continue
        raise ConfigError(f"{label}: expected {_type_name(tp)}, got {value!r}")
    if tp is type(None):
        if value is None:
            return None
        raise ConfigError(f"{label}: expected None, got {value!r}")
    if origin is typing.Literal:
        if any(value == a and type(value) is type(a) for a in typing.get_args(tp)):
            return value
        raise ConfigError(f"{label}: expected one of {list(typing.get_args(tp))}, got {value!r}")
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if isinstance(value, tp):
            return value
        return dataclass_from_dict(tp, value, where=where)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{label}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{label}: expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ConfigError(f"{label}: expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{label}: expected a string, got {value!r}")
    if origin is tuple or tp is tuple:
        return _convert_tuple(value, tp, where)
    if origin is list or tp is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{label}: expected a list, got {value!r}")
        (item_tp,) = typing.get_args(tp) or (Any,)
        return [_convert(v, item_tp, _key(where, i)) for i, v in enumerate(value)]
    if origin in (dict, Mapping) or tp in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{label}: expected a table, got {value!r}")
        _, val_tp = typing.get_args(tp) or (str, Any)
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError(f"{label}: table keys must be strings, got {k!r}")
            out[k] = _convert(v, val_tp, _key(where, k))
        return out
    raise ConfigError(f"{label}: unsupported field type {_type_name(tp)}")


def _convert_tuple(value: Any, tp: Any, where: str) -> tuple:
    label = where or "value"
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{label}: expected a list, got {value!r}")
    args = typing.get_args(tp)
    if not args:
        return tuple(value)
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_convert(v, args[0], _key(where, i)) for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigError(f"{label}: expected a list of {len(args)} entries, got {len(value)}")
    return tuple(_convert(v, a, _key(where, i)) for i, (v, a) in enumerate(zip(value, args)))


def dataclass_from_dict(cls: type[T], data: Any, *, where: str = "") -> T:
    """Build the (frozen, possibly nested) dataclass `cls` from a plain dict.

    Values are checked against the field annotations (ints are accepted for floats, lists for
    tuples); missing fields take their defaults; unknown keys, missing required fields, wrong
    types and errors raised by the dataclass's own validation become `ConfigError` naming the
    dotted key, prefixed with `where`.
    """
    if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
        raise TypeError(f"{cls!r} is not a dataclass type")
    label = where or cls.__name__
    if not isinstance(data, Mapping):
        raise ConfigError(f"{label}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ConfigError(
            f"unknown key {_key(where, str(unknown[0]))!r} (allowed: {', '.join(sorted(fields))})"
        )
    kwargs = {}
    for name, field in fields.items():
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], _key(where, name))
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(f"missing required key {_key(where, name)!r}")
    try:
        return cls(**kwargs)
    except (ConfigError, ValueError, TypeError) as exc:
        raise ConfigError(f"{label}: {exc}") from None


def dataclass_to_dict(obj: Any) -> Any:
    """Plain-data (TOML/JSON friendly) view of a dataclass: nested dicts, tuples become lists."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: dataclass_to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): dataclass_to_dict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [dataclass_to_dict(v) for v in obj]
    return obj


def load_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a TOML file into a dict; `ConfigError` if it is missing or does not parse."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        with open(path, "rb") as handle:
            return _toml.load(handle)
    except _toml.TOMLDecodeError as exc:
        raise ConfigError(f"cannot parse {path}: {str(exc).splitlines()[0]}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read {path}: {exc}") from None


def merge_overrides(data: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Return a copy of `data` with `overrides` applied on top (neither input is modified).

    Override keys may be dotted paths (`"train.lr": 1e-3`) or nested tables, which are merged
    recursively. Overrides whose value is None are skipped (an unset command-line option), so
    a CLI flag can only set a value, never erase one.
    """
    out = _deep_copy(data)
    for key, value in overrides.items():
        if value is None:
            continue
        if not isinstance(key, str) or not key or any(not part for part in key.split(".")):
            raise ConfigError(f"invalid override key {key!r}")
        *parents, leaf = key.split(".")
        node = out
        for i, part in enumerate(parents):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(
                    f"override {key!r}: {'.'.join(parents[: i + 1])!r} is not a table"
                )
            node = child
        if isinstance(value, Mapping) and isinstance(node.get(leaf), dict):
            node[leaf] = merge_overrides(node[leaf], value)
        else:
            node[leaf] = _deep_copy(value)
    return out


def _deep_copy(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _deep_copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_deep_copy(v) for v in value]
    return value


def load_dataclass(
    cls: type[T],
    path: str | os.PathLike[str] | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    section: str | None = None,
) -> T:
    """Defaults < TOML file (optionally one `section` table of it) < overrides, as `cls`."""
    data: dict[str, Any] = load_toml(path) if path is not None else {}
    where = ""
    if section is not None:
        where = section
        data = data.get(section, {})
        if not isinstance(data, dict):
            raise ConfigError(f"{section!r} must be a table")
    data = merge_overrides(data, overrides or {})
    return dataclass_from_dict(cls, data, where=where)

