"""YAML <-> dataclass configs: the one loader behind every config (model, training, data windows,
augmentation, synthetic world, runtime perception, online fine-tuning).

A config is a tree of dataclasses whose defaults define every key. A YAML mapping overrides any subset of
the keys; an unknown key is an error naming its dotted path and the keys allowed there, so a typo never
silently falls back to a default. Values are checked and converted by the field's annotation: int -> float
for float fields, lists -> tuples for tuple fields, list items by their item type. Depends only on the
standard library and PyYAML, so every layer (data, model, train) can use it.
"""

from __future__ import annotations

import dataclasses
import reprlib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


def dataclass_from_dict(cls: type[T], data: Mapping[str, Any] | None, *, where: str = "", what: str = "") -> T:
    """Dataclass `cls` from the (partial) mapping `data`, recursing into nested dataclass sections.

    `where` is the dotted path of `data` in the whole config (for messages); `what`, when given, prefixes
    every error message (e.g. "synthetic world config"). Missing keys keep their defaults; a section given
    as None (an empty YAML section) is all defaults.
    """
    try:
        return _build(cls, data, where)
    except ValueError as exc:
        if what:
            raise ValueError(f"{what}: {exc}") from exc
        raise


def to_plain(x: Any) -> Any:
    """Dataclasses as dicts and tuples as lists, recursively: plain data for YAML files and checkpoints."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: to_plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, Mapping):
        return {k: to_plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_plain(v) for v in x]
    return x


def read_yaml_mapping(path: str | Path, what: str, *, see: str = "") -> dict[str, Any]:
    """The mapping in YAML file `path` ({} for an empty file); errors name `what`, the file and, with `see`,
    where the valid keys are shown."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path} does not exist" + (f" (see {see})" if see else ""))
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"{what} {path} is not valid YAML: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{what} {path} must be a mapping of keys, got {type(data).__name__}")
    return data


def _build(cls: type[T], data: Mapping[str, Any] | None, where: str) -> T:
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ValueError(f"'{where or 'top level'}' must be a mapping, got {_show(data)}")
    fields = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"unknown key(s) {', '.join(_key(where, k) for k in unknown)}; known: {', '.join(fields)}")
    hints = typing.get_type_hints(cls)
    return cls(**{name: _convert(hints[name], value, _key(where, name)) for name, value in data.items()})


def _convert(hint: Any, value: Any, key: str) -> Any:
    """`value` checked and converted for a field annotated `hint`; other annotations (str, bool, dict, Any)
    take the value as it is."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        rest = [a for a in args if a is not type(None)]
        return _convert(rest[0], value, key) if len(rest) == 1 else value
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _build(hint, value, key)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{key} must be a number, got {_show(value)}")
        return float(value)
    if hint is int:
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key} must be an integer, got {_show(value)}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{key} must be a list, got {_show(value)}")
        fixed = origin is tuple and bool(args) and args[-1] is not Ellipsis
        if fixed and len(value) != len(args):
            raise ValueError(f"{key} must be a list of {len(args)} items, got {_show(value)}")
        items = args if fixed else (args[0] if args else Any,) * len(value)
        return origin(_convert(h, v, f"{key}[{i}]") for i, (h, v) in enumerate(zip(items, value)))
    return value


def _key(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _show(value: Any) -> str:
    return f"{reprlib.repr(value)} ({type(value).__name__})"
