"""Load YAML files into frozen, typed dataclasses.

Every error names the file and the dotted key, so that a user who mistypes
``camera.widht_px`` in ``config/sim.yaml`` is told exactly that:

    ConfigError: config/sim.yaml: camera.widht_px: unknown key (known: ...)

Ranges live beside the field, in its metadata: ``bounded(640, lo=1)``.
A value may be given as a mapping, or the whole file may be one.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file or value is wrong; the message names file and key."""

    def __init__(self, source: str, key: str, message: str):
        self.source = source
        self.key = key
        where = f"{source}: {key}: " if key else f"{source}: "
        super().__init__(where + message)


def bounded(default: Any = dataclasses.MISSING, *, lo: float | None = None,
            hi: float | None = None, lo_open: bool = False, **kw) -> Any:
    """A dataclass field whose numeric value must lie in [lo, hi] (or (lo, hi])."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta, **kw)
    return dataclasses.field(default=default, metadata=meta, **kw)


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file, turning every failure into a ConfigError naming it."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(str(path), "", "file not found") from None
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read: {exc.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        what = getattr(exc, "problem", None) or str(exc).splitlines()[0]  # yaml's own text spans lines
        context = getattr(exc, "context", None)
        raise ConfigError(str(path), "", f"malformed YAML{where}: {what}" + (f" ({context})" if context else "")) \
            from None


def load_file(cls: type[T], path: str | Path) -> T:
    """Load ``path`` as an instance of the dataclass ``cls``."""
    data = read_yaml(path)
    return from_dict(cls, {} if data is None else data, source=str(path))


def from_dict(cls: type[T], data: Any, source: str = "<dict>", key: str = "") -> T:
    """Build the dataclass ``cls`` from a mapping, checking keys, types and ranges."""
    if not isinstance(data, dict):
        raise ConfigError(source, key, f"expected a mapping for {cls.__name__}, got {_kind(data)}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ConfigError(source, _join(key, str(unknown[0])),
                          f"unknown key (known: {', '.join(sorted(fields))})")
    values = {}
    for name, f in fields.items():
        sub = _join(key, name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(source, sub, "missing required key")
            continue
        value = _convert(hints[name], data[name], source, sub)
        _check_range(f, value, source, sub)
        values[name] = value
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:  # __post_init__ cross-field checks
        raise ConfigError(source, key or cls.__name__, str(exc)) from None


def replace_from_dict(obj: T, overrides: dict, source: str = "<overrides>") -> T:
    """A copy of dataclass ``obj`` with (nested) keys of ``overrides`` replaced."""
    merged = _merge(dataclasses.asdict(obj), overrides)
    return from_dict(type(obj), merged, source=source)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _convert(tp: Any, value: Any, source: str, key: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _convert(arg, value, source, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(source, key, f"expected {_name(tp)}, got {_kind(value)} {value!r}")
    if origin is Literal:
        if value not in get_args(tp):
            choices = ", ".join(repr(a) for a in get_args(tp))
            raise ConfigError(source, key, f"must be one of {choices}, got {value!r}")
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(source, key, f"expected a list, got {_kind(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, source, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(source, key, f"expected {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, source, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin is dict:
        kt, vt = get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(source, key, f"expected a mapping, got {_kind(value)}")
        return {_convert(kt, k, source, key): _convert(vt, v, source, _join(key, str(k)))
                for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, source, key)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {_kind(value)} {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer, got {_kind(value)} {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, key, f"expected a number, got {_kind(value)} {value!r}")
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(source, key, f"must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {_kind(value)} {value!r}")
        return value
    raise TypeError(f"config loader cannot handle type {tp!r} at {key}")


def _check_range(f: dataclasses.Field, value: Any, source: str, key: str) -> None:
    lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
    items = value if isinstance(value, tuple) else (value,)
    for v in items:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        if lo is not None and (v < lo or (f.metadata.get("lo_open") and v == lo)):
            op = ">" if f.metadata.get("lo_open") else ">="
            raise ConfigError(source, key, f"must be {op} {lo}, got {v!r}")
        if hi is not None and v > hi:
            raise ConfigError(source, key, f"must be <= {hi}, got {v!r}")


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _kind(value: Any) -> str:
    return {dict: "a mapping", list: "a list", str: "a string", bool: "a boolean",
            int: "an integer", float: "a number", type(None): "nothing"}.get(type(value), type(value).__name__)


def _name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))
