"""Opt-in profiling of a service process: with ``NAO_PROFILE_DIR`` set in the environment,
``with profiled("agent-nao1"):`` runs the block under cProfile (thread CPU time) and on exit writes
``<dir>/<name>.prof`` (read it with ``python -m pstats`` or :mod:`pstats`) and
``<dir>/<name>.cpu.json`` (the process's and the profiled thread's CPU seconds, so the share
spent on other threads, e.g. Zenoh callbacks that cProfile does not see, is known too).
Without the variable it does nothing and costs nothing.
"""

from __future__ import annotations

import cProfile
import json
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ENV_VAR = "NAO_PROFILE_DIR"


@contextmanager
def profiled(name: str) -> Iterator[None]:
    out = os.environ.get(ENV_VAR)
    if not out:
        yield
        return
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
