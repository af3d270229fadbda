"""Opt-in profiling of a service process: with ``NAO_PROFILE_DIR`` set in the environment,
``with profiled("agent-nao1"):`` runs the block under cProfile (thread CPU time) and on exit writes
``<dir>/<name>.prof`` (read it with ``python -m pstats`` or :mod:`pstats`) and
``<dir>/<name>.cpu.json`` (the process's and the profiled thread's CPU seconds, so the share
spent on other threads, e.g. Zenoh callbacks that cProfile does not see, is known too).
Without the variable it does nothing and costs nothing.

For memory growth (issue #21's soak), ``NAO_TRACEMALLOC_S=<seconds>`` makes the same block
trace Python allocations (:mod:`tracemalloc`, which slows the process) and log, every that
many wall seconds, the allocation sites that grew most since the previous dump and the
traced total (logger ``nao_home.memtrace``); ``NAO_TRACEMALLOC_ONLY=viewer,sim`` limits it
to the processes of those names (``viewer``, ``sim``, ``agent-<id>``). Off unless set.
"""

from __future__ import annotations

import cProfile
import json
import logging
import os
import threading
import time
import tracemalloc
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ENV_VAR = "NAO_PROFILE_DIR"
TRACE_ENV_VAR = "NAO_TRACEMALLOC_S"
TRACE_ONLY_ENV_VAR = "NAO_TRACEMALLOC_ONLY"  # comma-separated process names; unset: all
log = logging.getLogger("nao_home.memtrace")


def _trace_period_s() -> float | None:
    text = os.environ.get(TRACE_ENV_VAR, "")
    if not text:
        return None
    try:
        period = float(text)
    except ValueError:
        raise ValueError(f"{TRACE_ENV_VAR}={text!r}: not a number of seconds") from None
    if period < 1.0:
        raise ValueError(f"{TRACE_ENV_VAR}={text!r}: must be >= 1 s")
    return period


def growth_lines(old: tracemalloc.Snapshot, new: tracemalloc.Snapshot, top: int = 12) -> list[str]:
    """The ``top`` source lines whose traced memory grew most from ``old`` to ``new``."""
    stats = new.compare_to(old, "lineno")
    return [str(st) for st in sorted(stats, key=lambda st: -st.size_diff)[:top] if st.size_diff > 0]


@contextmanager
def memtraced(name: str) -> Iterator[None]:
    """With ``NAO_TRACEMALLOC_S`` set: trace allocations and log the growth periodically."""
    period = _trace_period_s()
    only = [n for n in os.environ.get(TRACE_ONLY_ENV_VAR, "").split(",") if n]
    if period is None or (only and name not in only):
        yield
        return
    tracemalloc.start(1)
    done = threading.Event()

    def dump() -> None:
        prev = tracemalloc.take_snapshot()
        while not done.wait(period):
            snap = tracemalloc.take_snapshot()
            cur, peak = tracemalloc.get_traced_memory()
            log.warning("%s: traced %.1f MB (peak %.1f)", name, cur / 1e6, peak / 1e6)
            for line in growth_lines(prev, snap):
                log.warning("%s: grew %s", name, line)
            prev = snap

    threading.Thread(target=dump, name="memtrace", daemon=True).start()
    try:
        yield
    finally:
        done.set()
        tracemalloc.stop()


@contextmanager
def profiled(name: str) -> Iterator[None]:
    with memtraced(name):
        out = os.environ.get(ENV_VAR)
        if not out:
            yield
            return
        with _cprofiled(name, out):
            yield


@contextmanager
def _cprofiled(name: str, out: str) -> Iterator[None]:
    # CPU time of the profiled thread, not wall time: on a loaded machine wall time would
    # charge other processes' turns to whatever function was running.
    prof = cProfile.Profile(time.thread_time)
    c0, t0, w0 = time.process_time(), time.thread_time(), time.monotonic()
    prof.enable()
    try:
        yield
    finally:
        prof.disable()
        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        prof.dump_stats(str(d / f"{name}.prof"))
        (d / f"{name}.cpu.json").write_text(
            json.dumps(
                {
                    "process_cpu_s": round(time.process_time() - c0, 3),
                    "profiled_thread_cpu_s": round(time.thread_time() - t0, 3),
                    "wall_s": round(time.monotonic() - w0, 3),
                }
            )
        )
