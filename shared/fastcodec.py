"""A faster path for :func:`shared.codec.from_dict` and ``JsonMessage.decode``, same results.

The reference codec walks each value with ``typing.get_origin`` and builds a field path
string for every list item, also when nothing is wrong; this path is 2-3x faster on large
messages (measurements: docs/experiments-viewer.md). Here each dataclass gets a
checker compiled once from its type hints, with the same rules (bool is not int, floats
finite, no unknown fields, required fields present, ``__post_init__`` run). It never builds
an error itself: whenever anything does not fit, the input goes to the reference decoder,
which returns its value or raises its own :class:`~shared.codec.DecodeError` with the
field path. So a result or an error is always the reference's; only the happy path is
faster (tested against the reference on valid and corrupted messages).
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal, TypeVar, Union, get_args, get_origin

from shared.codec import _hints, from_dict

if TYPE_CHECKING:
    from shared.messages import JsonMessage

T = TypeVar("T")
M = TypeVar("M", bound="JsonMessage")
_isfinite = math.isfinite


class _RejectError(Exception):
    """Not for the fast path: let the reference decide (and word the error)."""


_COMPILED: dict[Any, Callable[[Any], Any]] = {}


def _float(v: Any) -> float:
    t = type(v)
    if t is float:
        if _isfinite(v):
            return v
        raise _RejectError
    if t is int:  # an int subclass such as bool is not a number here
        return float(v)
    if isinstance(v, int | float) and not isinstance(v, bool):
        v = float(v)
        if _isfinite(v):
            return v
    raise _RejectError


def _int(v: Any) -> int:
    if type(v) is int or (isinstance(v, int) and not isinstance(v, bool)):
        return v
    raise _RejectError


def _str(v: Any) -> str:
    if isinstance(v, str):
        return v
    raise _RejectError


def _bool(v: Any) -> bool:
    if isinstance(v, bool):
        return v
    raise _RejectError


def _any(v: Any) -> Any:
    return v


def _compile(tp: Any) -> Callable[[Any], Any]:
    fn = _COMPILED.get(tp)
    if fn is None:
        fn = _COMPILED[tp] = _build(tp)
    return fn


def _build(tp: Any) -> Callable[[Any], Any]:
    if tp is Any:
        return _any
    simple = {bool: _bool, int: _int, float: _float, str: _str}.get(tp)
    if simple is not None:
        return simple
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        optional = type(None) in args
        alts = [_compile(a) for a in args if a is not type(None)]

        def union(v: Any) -> Any:
            if v is None and optional:
                return None
            for alt in alts:
                try:
                    return alt(v)
                except _RejectError:
                    pass
            raise _RejectError

        return union
    if origin is Literal:
        allowed = get_args(tp)

        def literal(v: Any) -> Any:
            if v in allowed:
                return v
            raise _RejectError

        return literal
    if origin in (tuple, list):
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            items = [_compile(a) for a in args]
            n = len(items)

            def fixed(v: Any) -> tuple:
                if not isinstance(v, list | tuple) or len(v) != n:
                    raise _RejectError
                return tuple([f(x) for f, x in zip(items, v, strict=True)])

            return fixed
        item = _compile(args[0]) if args else _any
        as_tuple = origin is tuple

        def seq(v: Any) -> list | tuple:
            if not isinstance(v, list | tuple):
                raise _RejectError
            out = [item(x) for x in v]
            return tuple(out) if as_tuple else out

        return seq
    if origin is dict:
        k_t, v_t = get_args(tp) or (Any, Any)
        kf, vf = _compile(k_t), _compile(v_t)

        def mapping(v: Any) -> dict:
            if not isinstance(v, dict):
                raise _RejectError
            return {kf(k): vf(x) for k, x in v.items()}

        return mapping
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _build_dataclass(tp)

    def unsupported(v: Any) -> Any:
        raise _RejectError

    return unsupported


def _build_dataclass(cls: type) -> Callable[[Any], Any]:
    hints = _hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init]
    names = frozenset(f.name for f in fields)
    required = frozenset(
        f.name
        for f in fields
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    )
    coercers: dict[str, Callable[[Any], Any]] = {}

    def build(data: Any) -> Any:
        if not isinstance(data, dict):
            raise _RejectError
        keys = data.keys()
        if not (keys <= names and required <= keys):
            raise _RejectError
        if not coercers:  # hints of nested dataclasses resolved on first use (recursion)
            coercers.update({f.name: _compile(hints[f.name]) for f in fields})
        kwargs = {k: coercers[k](v) for k, v in data.items()}
        try:
            return cls(**kwargs)
        except Exception:  # noqa: BLE001 - __post_init__ refused it: the reference words why
            raise _RejectError from None

    return build


def from_dict_fast(cls: type[T], data: Any) -> T:
    """``shared.codec.from_dict(cls, data)``: the same value or the same DecodeError."""
    try:
        return _compile(cls)(data)
    except _RejectError:
        return from_dict(cls, data)


def decode(cls: type[M], payload: bytes | bytearray | memoryview) -> M:
    """``cls.decode(payload)`` for a JSON message class: the same value or the same error."""
    try:
        obj = json.loads(bytes(payload).decode("utf-8"))
        if type(obj) is dict and obj.get("schema") == cls.SCHEMA:
            version = obj.get("v")
            if type(version) is int and version == cls.VERSION:
                body = {k: v for k, v in obj.items() if k != "schema" and k != "v"}
                return _compile(cls)(body)
    except (_RejectError, ValueError, RecursionError):
        pass
    return cls.decode(payload)  # the reference: its error, or (never expected) its value
