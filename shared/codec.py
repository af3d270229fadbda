"""Strict conversion between plain JSON-like values and typed, frozen dataclasses.

Every message, config and scenario is a dataclass; this module turns a decoded JSON or TOML
mapping into one, checking each field's type and refusing unknown fields, so that bad input
fails with the *path* of the field and the reason instead of a crash deep in a service.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

T = TypeVar("T")


class DecodeError(ValueError):
    """Input that does not fit its schema. ``field`` is a dotted path such as ``robots[1].id``."""

    def __init__(self, field: str, reason: str):
        self.field = field
        self.reason = reason
        super().__init__(f"{field or '<root>'}: {reason}" if field else reason)


_HINTS_CACHE: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    hints = _HINTS_CACHE.get(cls)
    if hints is None:
        hints = get_type_hints(cls)
        _HINTS_CACHE[cls] = hints
    return hints


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _coerce(tp: Any, value: Any, path: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value, path)
            except DecodeError as exc:
                errors.append(exc.reason)
        raise DecodeError(path, " or ".join(errors) or "invalid value")
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise DecodeError(path, f"must be one of {list(allowed)}, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise DecodeError(path, f"expected a boolean, got {type(value).__name__}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise DecodeError(path, f"expected an integer, got {type(value).__name__}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise DecodeError(path, f"expected a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise DecodeError(path, "must be a finite number")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise DecodeError(path, f"expected a string, got {type(value).__name__}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise DecodeError(path, f"expected a list, got {type(value).__name__}")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise DecodeError(path, f"expected {len(args)} items, got {len(value)}")
            return tuple(
                _coerce(a, v, f"{path}[{i}]")
                for i, (a, v) in enumerate(zip(args, value, strict=True))
            )
        item_t = args[0] if args else Any
        items = [_coerce(item_t, v, f"{path}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise DecodeError(path, f"expected a table, got {type(value).__name__}")
        k_t, v_t = get_args(tp) or (Any, Any)
        return {
            _coerce(k_t, k, path): _coerce(v_t, v, _join(path, str(k))) for k, v in value.items()
        }
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return from_dict(tp, value, path)
    raise DecodeError(path, f"unsupported field type {tp!r}")


def from_dict(cls: type[T], data: Any, path: str = "") -> T:
    """Build ``cls`` from a mapping, checking every field; raises :class:`DecodeError`."""
    if not isinstance(data, dict):
        raise DecodeError(path, f"expected a table/object, got {type(data).__name__}")
    hints = _hints(cls)
    # T is any dataclass, a bound typing cannot spell for the JsonMessage mixins that call this.
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise DecodeError(
            _join(path, unknown[0]), f"unknown field (allowed: {', '.join(sorted(fields))})"
        )
    kwargs = {}
    for name, f in fields.items():
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise DecodeError(_join(path, name), "missing required field")
            continue
        kwargs[name] = _coerce(hints[name], data[name], _join(path, name))
    try:
        return cls(**kwargs)
    except DecodeError as exc:
        if path and not exc.field.startswith(path):
            raise DecodeError(_join(path, exc.field), exc.reason) from None
        raise
    except (TypeError, ValueError) as exc:
        raise DecodeError(path, str(exc)) from None


def to_dict(obj: Any) -> Any:
    """Plain JSON-able form of a dataclass (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, list | tuple):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    return obj


def check(condition: bool, field: str, reason: str) -> None:
    """Validation helper for ``__post_init__``: raise a :class:`DecodeError` unless ``condition``."""
    if not condition:
        raise DecodeError(field, reason)


__all__ = ["DecodeError", "check", "from_dict", "to_dict", "typing"]
