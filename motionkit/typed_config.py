"""One typed reader for TOML configuration files: dataclasses describe a file's tables, and
:func:`apply_table` checks every key and type against them.

A table is a dataclass; a field's annotation is its type: ``bool``, ``int``, ``float``, ``str``, a
``Literal[...]`` of allowed strings, ``X | None`` (the TOML string ``"none"`` or a missing value is None),
``tuple[float, ...]`` / ``tuple[int, int]`` (TOML arrays), ``list[X]``, ``dict[str, X]`` or a nested
dataclass (a sub-table; an array of tables is ``tuple[Table, ...]``, its entries named ``key[0]``, ...).
:func:`apply_table` writes a table into an existing instance (layered trainer configs), :func:`build`
makes a new one (frozen dataclasses, required fields: ``missing key``). An unknown key or a value of the wrong type is one :class:`ConfigError` naming
the file and the dotted key, e.g. ``paper.toml: env.backend: expected one of mujoco, warp, got 'mjx'``.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

from motionkit.errors import ConfigError

NONE = "none"  # how a None value is written in TOML


def _error(message: str, where: str | Path | None, key: str) -> ConfigError:
    """A ConfigError whose ``key`` attribute is the dotted key it names (for readers that add a line number)."""
    err = ConfigError(message, where)
    err.key = key  # type: ignore[attr-defined]
    return err


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as a dict; invalid TOML is one ConfigError naming the file."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"invalid TOML: {e}", p) from None


def field_types(cls: type) -> dict[str, Any]:
    """The resolved annotations of a dataclass's fields."""
    return typing.get_type_hints(cls)


def apply_table(obj: Any, raw: dict[str, Any], where: str | Path | None, name: str = "") -> None:
    """Write the TOML table ``raw`` into the dataclass instance ``obj`` (in place), checking keys and types.

    ``name`` is the table's dotted name in messages (``env``, ``reward.task``)."""
    hints = field_types(type(obj))
    names = [f.name for f in dataclasses.fields(obj)]
    for key, value in raw.items():
        full = f"{name}.{key}" if name else key
        if key not in hints or key not in names:
            raise _error(f"unknown key {full} (known: {', '.join(sorted(names))})", where, full)
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise _error(f"{full} must be a table", where, full)
            apply_table(current, value, where, full)
        else:
            setattr(obj, key, coerce(value, hints[key], full, where))


def from_table(cls: type, raw: dict[str, Any], where: str | Path | None, name: str = "") -> Any:
    """A new ``cls()`` (defaults) with the table ``raw`` applied."""
    obj = cls()
    apply_table(obj, raw, where, name)
    return obj


def build(cls: type, raw: Any, where: str | Path | None, name: str = "") -> Any:
    """``cls(**values)`` from the TOML table ``raw``: every key checked and coerced, a field ``raw`` lacks keeps
    its default, a field without a default that ``raw`` lacks is ``missing key <name.field>``. Unlike
    :func:`from_table` this builds frozen dataclasses and ones with required fields."""
    if not isinstance(raw, dict):
        raise _error(f"{name or 'the file'} must be a table, got {raw!r}", where, name)
    hints = field_types(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init]
    names = [f.name for f in fields]
    values = {}
    for key, value in raw.items():
        full = f"{name}.{key}" if name else key
        if key not in names:
            raise _error(f"unknown key {full} (known: {', '.join(sorted(names))})", where, full)
        values[key] = coerce(value, hints[key], full, where)
    for f in fields:
        if f.name not in values and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise _error(f"missing key {name + '.' if name else ''}{f.name}", where, f"{name + '.' if name else ''}{f.name}")
    return cls(**values)


def coerce(value: Any, tp: Any, key: str, where: str | Path | None) -> Any:
    """``value`` (parsed TOML) as an instance of the annotation ``tp``; ConfigError naming ``key`` otherwise."""
    origin, args = get_origin(tp), get_args(tp)
    if origin in (Union, types.UnionType):
        if type(None) in args:
            if value is None or value == NONE:
                return None
            rest = [a for a in args if a is not type(None)]
            return coerce(value, rest[0] if len(rest) == 1 else Union[tuple(rest)], key, where)
        for a in args:
            try:
                return coerce(value, a, key, where)
            except ConfigError:
                continue
        raise _error(f"{key}: expected {_name(tp)}, got {value!r}", where, key)
    if origin is Literal:
        if value not in args:
            raise _error(f"{key}: expected one of {', '.join(map(str, args))}, got {value!r}", where, key)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise _error(f"{key}: expected true/false, got {value!r}", where, key)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
            raise _error(f"{key}: expected an integer, got {value!r}", where, key)
        return int(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _error(f"{key}: expected a number, got {value!r}", where, key)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise _error(f"{key}: expected a string, got {value!r}", where, key)
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise _error(f"{key}: expected a list, got {value!r}", where, key)
        if origin is tuple and args and args[-1] is not Ellipsis and len(args) != len(value):
            raise _error(f"{key}: expected {len(args)} values, got {list(value)!r}", where, key)
        item = args[0] if args else Any
        what = {int: "a list of integers", float: "a list of numbers"}.get(item)
        if dataclasses.is_dataclass(item):  # an array of tables: each named by its index, key[0], key[1], ...
            out = [coerce(v, item, f"{key}[{i}]", where) for i, v in enumerate(value)]
            return tuple(out) if origin is tuple else out
        try:
            out = [coerce(v, item, key, where) for v in value]
        except ConfigError:
            if what is None:
                raise
            raise _error(f"{key}: expected {what}, got {value!r}", where, key) from None
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise _error(f"{key}: expected a table, got {value!r}", where, key)
        return {str(k): coerce(v, args[1], f"{key}.{k}", where) for k, v in value.items()} if args else dict(value)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise _error(f"{key}: expected a table, got {value!r}", where, key)
        return build(tp, value, where, key)
    if tp is Any:
        return value
    raise TypeError(f"{key}: unsupported annotation {tp!r}")


def _name(tp: Any) -> str:
    """``float``, ``a list``, ``str or bool`` ... for messages."""
    if get_origin(tp) in (Union, types.UnionType):
        return " or ".join(_name(a) for a in get_args(tp))
    if get_origin(tp) in (tuple, list):
        return "a list"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return getattr(tp, "__name__", str(tp))


def to_dict(obj: Any) -> dict[str, Any]:
    """A dataclass instance as plain TOML-ready data (tuples as lists, sub-tables as dicts)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        out[f.name] = to_dict(v) if dataclasses.is_dataclass(v) else list(v) if isinstance(v, tuple) else v
    return out


def toml_value(v: Any) -> str:
    """One TOML value (None as ``"none"``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if not (isinstance(v, float) and v != v) else "nan"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if v is None:
        return f'"{NONE}"'
    raise TypeError(f"cannot write {type(v)} to TOML")


def toml_table(name: str, values: dict[str, Any], lines: list[str]) -> None:
    """Append ``[name]`` with its scalar keys, then its sub-tables as ``[name.key]``, to ``lines``."""
    scalars = [f"{k} = {toml_value(v)}" for k, v in values.items() if not isinstance(v, dict)]
    if scalars or not values:
        lines += [f"[{name}]", *scalars, ""]
    for k, v in values.items():
        if isinstance(v, dict):
            toml_table(f"{name}.{k}", v, lines)
