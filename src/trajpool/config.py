"""Configs are frozen dataclasses; files are TOML; overrides are ``key=value`` (dotted for nesting).

Unknown keys are an error, values are coerced to the field's annotated type, and ``asdict`` of the
resolved config is what gets written beside every run and inside every checkpoint. A field whose type
is a dataclass is a nested table (``[features]`` in TOML, ``features.d_lat=4`` on the command line). A
config class may map the keys of its older, flat layout to their nested place in a class attribute
``ALIASES`` (``{"d_lat": "features.d_lat"}``): they are read in files, overrides and stored dicts alike.
A class attribute ``REMOVED`` (option → neutral value, ``trajpool.removed``) names options that were
measured and removed: dropped at their neutral value, refused otherwise with the last commit that has them.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
import types
import typing
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from trajpool.removed import check_removed

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

C = TypeVar("C", bound="DataclassInstance")  # a config dataclass


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    """Turn a TOML value or a command-line string into the field's type."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            if type(None) in args:
                return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except (TypeError, ValueError) as exc:
                errors.append(str(exc))
        raise ValueError(f"{key}: cannot read {value!r} as {annotation}")
    if origin is typing.Literal:
        for choice in args:
            if value == choice or (isinstance(value, str) and str(choice) == value):
                return choice
        raise ValueError(f"{key}: {value!r} is not one of {list(args)}")
    if origin in (tuple, list):
        if isinstance(value, str):
            value = json.loads(value) if value.strip().startswith("[") else [v for v in value.split(",") if v]
        item = args[0] if args else Any
        seq = [_coerce(v, item, key) for v in value]
        return tuple(seq) if origin is tuple else seq
    if annotation is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on"):
            return True
        if isinstance(value, str) and value.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{key}: expected true/false, got {value!r}")
    if annotation is int:
        if isinstance(value, bool):
            raise ValueError(f"{key}: expected an integer, got {value!r}")
        try:
            as_float = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{key}: expected an integer, got {value!r}") from None
        if not as_float.is_integer():
            raise ValueError(f"{key}: expected an integer, got {value!r}")
        return int(as_float)
    if annotation is float:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{key}: expected a number, got {value!r}") from None
    if annotation is str:
        return str(value)
    if annotation is Any:
        return value
    return value


def resolve_aliases(cls: type, data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with the keys of ``cls.ALIASES`` moved to their nested place (a copy where any moved);
    a key given both ways raises ``ValueError``."""
    aliases: dict[str, str] = getattr(cls, "ALIASES", {})
    if not any(key in aliases for key in data):
        return data
    out = {k: v for k, v in data.items() if k not in aliases}
    for old in (k for k in data if k in aliases):
        *tables, leaf = aliases[old].split(".")
        node = out
        for table in tables:
            node[table] = dict(node.get(table) or {})
            node = node[table]
        if leaf in node:
            raise ValueError(f"{old} and {aliases[old]} are the same setting; give it once")
        node[leaf] = data[old]
    return out


def from_dict(cls: type[C], data: dict[str, Any], prefix: str = "") -> C:
    """Build dataclass ``cls`` from a (nested) dict; unknown keys raise ``ValueError``."""
    data = check_removed(getattr(cls, "REMOVED", {}), resolve_aliases(cls, data), prefix)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(
            f"unknown config key(s) {', '.join(prefix + k for k in unknown)}; "
            f"valid keys: {', '.join(prefix + k for k in fields)}"
        )
    kwargs = {}
    for name, value in data.items():
        annotation = hints[name]
        if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):  # a class, never an instance
            if not isinstance(value, dict):
                raise ValueError(f"{prefix}{name}: expected a table of keys")
            kwargs[name] = from_dict(annotation, value, prefix=f"{prefix}{name}.")
        else:
            kwargs[name] = _coerce(value, annotation, prefix + name)
    return cls(**kwargs)


def to_dict(cfg: Any) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def apply_overrides(data: dict[str, Any], overrides: list[str],
                    aliases: dict[str, str] | None = None) -> dict[str, Any]:
    """Apply ``a.b=value`` strings onto a nested dict (values stay strings; ``from_dict`` coerces);
    a key of ``aliases`` sets the nested key it names."""
    out = json.loads(json.dumps(data))
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} is not of the form key=value")
        key, value = item.split("=", 1)
        node = out
        parts = (aliases or {}).get(key.strip(), key.strip()).split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {item!r}: {part} is not a table")
        node[parts[-1]] = value.strip()
    return out


def load_config(cls: type[C], path: str | Path | None = None, overrides: list[str] | None = None,
                base: C | None = None) -> C:
    """Defaults (or ``base``) ← TOML file ← ``key=value`` overrides, validated into ``cls``."""
    data: dict[str, Any] = to_dict(base) if base is not None else to_dict(cls())
    if path is not None:
        path = Path(path)
        try:
            file_data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"config file {path} does not exist") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: invalid TOML: {exc}") from None
        data = _merge(data, resolve_aliases(cls, file_data))
    data = apply_overrides(data, overrides or [], getattr(cls, "ALIASES", None))
    return from_dict(cls, data)


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out
