"""A record of what the viewer received, for replaying it without the sim (profiling).

With ``NAO_VIEWER_TRACE=<file>`` in its environment the viewer appends every sample, in the
order its worker handles them, as ``u32 key length, key (UTF-8), u32 payload length,
payload`` (little-endian). :func:`read_trace` yields them back; the replay
(``python -m benchmarks.viewer_overhead --replay <file>``) feeds them to the same handlers.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

ENV_VAR = "NAO_VIEWER_TRACE"
_LEN = struct.Struct("<I")


class TraceError(ValueError):
    """A trace file that ends inside a record or is not a trace."""


def write_sample(out: BinaryIO, key: str, payload: bytes) -> None:
    k = key.encode()
    out.write(_LEN.pack(len(k)) + k + _LEN.pack(len(payload)))
    out.write(payload)


def _take(f: BinaryIO, n: int) -> bytes:
    b = f.read(n)
    if len(b) != n:
        raise TraceError(f"trace ends inside a record ({len(b)} of {n} bytes)")
    return b


def read_trace(path: str | Path) -> Iterator[tuple[str, bytes]]:
    with open(path, "rb") as f:
        while head := f.read(_LEN.size):
            if len(head) != _LEN.size:
                raise TraceError("trace ends inside a record header")
            key = _take(f, _LEN.unpack(head)[0])
            n = _LEN.unpack(_take(f, _LEN.size))[0]
            try:
                yield key.decode(), _take(f, n)
            except UnicodeDecodeError as exc:
                raise TraceError(f"not a trace: {exc}") from None
