"""A record of what the viewer received, for replaying it without the sim (profiling).

With ``NAO_VIEWER_TRACE=<file>`` in its environment the viewer appends every sample, in the
order its worker handles them, as ``u32 key length, key (UTF-8), u32 payload length,
payload`` (little-endian). :func:`read_trace` yields them back; the replay
(``python -m services.viewer.replay <file>``) feeds them to the same handlers, and
:func:`shifted` moves a sample later in time so a short trace can be replayed as a long run.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import BinaryIO

from shared.messages import CameraFrame

ENV_VAR = "NAO_VIEWER_TRACE"
_LEN = struct.Struct("<I")
# JSON fields holding a sim time (seconds) in the messages the viewer receives
_TIME_FIELDS = ("t_s", "first_seen_t_s", "last_seen_t_s")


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


def shifted(payload: bytes, dtick: int, dt_s: float, drevision: int = 0) -> bytes:
    """A recorded payload moved later in the run: ``dtick`` ticks and ``dt_s`` seconds later,
    registry revisions ``drevision`` higher (so a replayed hazard is newer, not stale). For
    replaying a short trace as a long run (memory over sim time); a payload that is neither a
    camera frame nor a JSON object (a malformed sample) comes back unchanged."""
    if payload[:1] != b"{":
        try:
            f = CameraFrame.decode(payload)
        except ValueError:
            return payload
        return replace(f, tick=f.tick + dtick, t_s=f.t_s + dt_s).encode()
    try:
        d = json.loads(payload)
    except ValueError:
        return payload
    if not isinstance(d, dict):
        return payload
    if isinstance(d.get("tick"), int):
        d["tick"] += dtick
    for name in _TIME_FIELDS:
        if isinstance(d.get(name), (int, float)):
            d[name] += dt_s
    if isinstance(d.get("sample_t_s"), list):
        d["sample_t_s"] = [t + dt_s for t in d["sample_t_s"]]
    if isinstance(d.get("missed_since_t_s"), (int, float)) and d["missed_since_t_s"] >= 0:
        d["missed_since_t_s"] += dt_s
    if isinstance(d.get("revision"), int):
        d["revision"] += drevision
    return json.dumps(d, separators=(",", ":"), allow_nan=False).encode()
