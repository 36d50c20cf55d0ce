"""Typed configuration: dataclasses with defaults, overridable from a file or a dict.

An unknown key is an error and a bad value names itself ("sensors.laser.range:
expected a number, got 'far'"), so a typo in a config file never silently
leaves a default in place.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from telesocial.errors import TelesocialError

C = TypeVar("C")


class ConfigError(TelesocialError, ValueError):
    """A config key or value that does not fit; `path` is the dotted key."""

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path or 'config'}: {reason}")


def from_dict(cls: type[C], data: Mapping[str, Any], path: str = "") -> C:
    """Build dataclass `cls` from `data`; missing keys keep their defaults."""
    if not isinstance(data, Mapping):
        raise ConfigError(path, f"expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            _join(path, unknown[0]), f"unknown key (known: {', '.join(sorted(fields))})"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {name: _convert(hints[name], value, _join(path, name)) for name, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        # A nested dataclass's own validation names its field; put ours in front.
        raise ConfigError(_join(path, exc.path), exc.reason) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(path, str(exc)) from None


def with_overrides(config: C, overrides: Mapping[str, Any]) -> C:
    """A copy of `config` with nested `overrides` applied (validated like from_dict)."""
    merged = _merge(to_dict(config), overrides)
    return from_dict(type(config), merged)


def to_dict(config: Any) -> dict[str, Any]:
    """Plain data of a config dataclass (tuples become lists), for manifests and JSON."""
    return json.loads(json.dumps(dataclasses.asdict(config), default=str))


def load_file(cls: type[C], path: str | Path) -> C:
    """A config from a JSON or YAML file."""
    text = Path(path).read_text()
    if str(path).endswith((".yaml", ".yml")):
        import yaml

        data = yaml.safe_load(text) or {}
    else:
        data = json.loads(text)
    return from_dict(cls, data, "")


def _merge(base: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key_, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(out.get(key_), dict):
            out[key_] = _merge(out[key_], value)
        else:
            out[key_] = value
    return out


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _convert(hint: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, path)  # type: ignore[arg-type]
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for option in (a for a in args if a is not type(None)):
            try:
                return _convert(option, value, path)
            except ConfigError:
                continue
        raise ConfigError(path, f"no type of {hint} fits {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(path, f"expected one of {list(args)}, got {value!r}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise ConfigError(path, f"expected a list, got {value!r}")
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        if origin is tuple:
            if len(value) != len(args):
                raise ConfigError(path, f"expected {len(args)} items, got {len(value)}")
            return tuple(
                _convert(a, v, f"{path}[{i}]")
                for i, (a, v) in enumerate(zip(args, value, strict=True))
            )
        return [_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value)]
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(path, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(path, f"expected a finite number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, f"expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, f"expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(path, f"expected a string, got {value!r}")
        return value
    return value
