"""A faster ``JsonMessage.encode()``: the same bytes, without the generic recursive
``shared.codec.to_dict`` (a ``dataclasses.is_dataclass`` call per value).

Why: agents encode a command and a pose every tick and their feature map (thousands of points)
every second; the sim encodes ~5 small messages per robot and tick (measurements:
docs/experiments-robot_agent.md). Field names are looked up once per class; lists of
plain scalars go to ``json`` as they are (tuples and lists give the same JSON array); anything
that is not a plain scalar, list, tuple or dataclass (a dict, a numpy scalar) goes through
``to_dict`` itself, so the output is always the reference's.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from shared.codec import to_dict

_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
_SCALARS = frozenset({int, float, str, bool, type(None)})
_FIELDS: dict[type, tuple[str, ...]] = {}


def _names(t: type) -> tuple[str, ...] | None:
    names = _FIELDS.get(t)
    if names is None and dataclasses.is_dataclass(t):
        names = _FIELDS[t] = tuple(f.name for f in dataclasses.fields(t))
    return names


def plain(obj: Any) -> Any:
    """``to_dict(obj)`` up to tuples kept as tuples (JSON does not tell them from lists)."""
    t = type(obj)
    if t in _SCALARS:
        return obj
    if t is list or t is tuple:
        for v in obj:
            if type(v) not in _SCALARS:
                return [plain(v) for v in obj]
        return obj
    names = _names(t)
    if names is None:
        return to_dict(obj)
    return {n: plain(getattr(obj, n)) for n in names}


def encode(msg: Any) -> bytes:
    """``msg.encode()`` of a ``shared.messages.JsonMessage``: byte for byte the same."""
    cls = type(msg)
    obj = {"schema": cls.SCHEMA, "v": cls.VERSION}
    obj.update(plain(msg))
    return _ENCODER.encode(obj).encode()
