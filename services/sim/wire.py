"""Fast JSON encoding of the sim's flat per-tick messages (IMU, odometry, sonar, truth pose,
clock): the same bytes as ``msg.encode()``, without the generic recursive ``to_dict``.

Why: with 8 robots the sim encodes ~30 small messages per tick, and the generic encoder
(a dataclass check and a call per list item) cost ~3 ms of the tick in the profile. A message
whose fields hold dataclasses falls back to ``msg.encode()``.
"""

from __future__ import annotations

import dataclasses
import json
from functools import lru_cache

from shared.messages import JsonMessage

_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


@lru_cache(maxsize=64)
def _fields(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


def _flat(value: object) -> bool:
    """JSON-native scalars, and lists/tuples of them (one level of nesting for samples)."""
    if isinstance(value, list | tuple):
        return all(not dataclasses.is_dataclass(v) for v in value[:1])
    return not dataclasses.is_dataclass(value)


def encode(msg: JsonMessage) -> bytes:
    """``msg.encode()``, faster for flat messages (JSON arrays come from tuples and lists alike)."""
    cls = type(msg)
    obj = {"schema": cls.SCHEMA, "v": cls.VERSION}
    for name in _fields(cls):
        value = getattr(msg, name)
        if not _flat(value):
            return msg.encode()
        obj[name] = value
    return _ENCODER.encode(obj).encode()
