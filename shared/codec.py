"""Strict conversion between plain values and typed messages, configs and scenarios, on msgspec.

msgspec checks every field's type on decode (bool is not an int, JSON cannot carry NaN or
infinity, enumerations are ``Literal``s, ``__post_init__`` runs); this module keeps the
project's error shape on top of it: :class:`DecodeError` with a dotted field path such as
``robots[1].id`` and a reason, so services can count and log bad input and go on.

msgspec refuses unknown fields only on Structs (the messages); configs and scenarios are
plain dataclasses owned by their services, so :func:`from_dict` also refuses keys that no
field takes and TOML's ``nan``/``inf``, walking the *data* next to the converted result.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any, TypeVar

import msgspec

T = TypeVar("T")


class DecodeError(ValueError):
    """Input that does not fit its schema. ``field`` is a dotted path such as ``robots[1].id``."""

    def __init__(self, field: str, reason: str):
        self.field = field
        self.reason = reason
        super().__init__(f"{field or '<root>'}: {reason}" if field else reason)


def _join(path: str, name: str) -> str:
    if not name:
        return path
    return f"{path}.{name}" if path and not name.startswith("[") else f"{path}{name}"


_AT = re.compile(r"^(.*?)(?: - at `\$(.*)`)?$", re.S)
_FIELD = re.compile(r"^Object (missing required|contains unknown) field `(.*)`$", re.S)
_WORDS = {  # msgspec's words -> the project's (what the config and scenario tests look for)
    "Expected `float`": "expected a number",
    "Invalid enum value": "must be one of the allowed values, got",
    "Number out of range": "must be a finite number",
}


def translate(exc: msgspec.ValidationError, path: str = "") -> DecodeError:
    """msgspec's error (``... - at `$.robots[1].id` ``) as a :class:`DecodeError`."""
    m_at = _AT.match(str(exc))
    text, at = m_at.groups() if m_at else (str(exc), None)
    where = _join(path, (at or "").lstrip("."))
    cause = exc.__cause__
    if isinstance(cause, DecodeError):  # a __post_init__ check: its own field, below ``where``
        return DecodeError(_join(where, cause.field), cause.reason)
    if isinstance(cause, ValueError | TypeError):
        return DecodeError(where, str(cause))
    m = _FIELD.match(text)
    if m:
        return DecodeError(_join(where, m[2]), f"{m[1].replace('contains ', '')} field")
    for theirs, ours in _WORDS.items():
        text = text.replace(theirs, ours)
    return DecodeError(where, text.replace("`", ""))


def _check_data(data: Any, obj: Any, path: str) -> None:
    """Refuse what msgspec lets through for dataclasses: unknown keys, non-finite floats."""
    if type(data) is float and not math.isfinite(data):
        raise DecodeError(path, "must be a finite number")
    if isinstance(data, dict):
        if dataclasses.is_dataclass(obj):
            names = {f.name for f in dataclasses.fields(obj)}
            for k in (k for k in data if k not in names):
                allowed = ", ".join(sorted(names))
                raise DecodeError(_join(path, str(k)), f"unknown field (allowed: {allowed})")
        for k, v in data.items():
            sub = obj.get(k) if isinstance(obj, dict) else getattr(obj, str(k), None)
            _check_data(v, sub, _join(path, str(k)))
    elif isinstance(data, list | tuple) and isinstance(obj, list | tuple):
        for i, (d, o) in enumerate(zip(data, obj, strict=False)):
            _check_data(d, o, f"{path}[{i}]")


def from_dict(cls: type[T], data: Any, path: str = "") -> T:
    """Build ``cls`` (a dataclass or Struct) from plain values; raises :class:`DecodeError`."""
    try:
        obj = msgspec.convert(data, cls)
    except msgspec.ValidationError as exc:
        raise translate(exc, path) from None
    _check_data(data, obj, path)
    return obj


def plain_number(obj: Any) -> Any:
    # numpy scalars (a float64 from an estimator) encode as the Python number they hold
    if isinstance(obj, float):
        return float(obj)
    if isinstance(obj, int):
        return int(obj)
    raise TypeError(f"cannot encode {type(obj).__name__}")


def to_dict(obj: Any) -> Any:
    """Plain JSON-able form of a dataclass or Struct (tuples become lists)."""
    return msgspec.to_builtins(obj, enc_hook=plain_number)


def check(condition: bool, field: str, reason: str) -> None:
    """Validation helper for ``__post_init__``: raise a :class:`DecodeError` unless ``condition``."""
    if not condition:
        raise DecodeError(field, reason)


__all__ = ["DecodeError", "check", "from_dict", "to_dict", "translate"]
