"""Replay a viewer trace (``NAO_VIEWER_TRACE``) through the viewer's own handlers into a fresh
recording and measure what it costs: process CPU (Python plus Rerun's own threads), the
handling thread's share, CPU per sim second, and optionally a cProfile of the handling.

No Zenoh session: the samples go straight to the handlers in the recorded order, so the
numbers are the viewer's work alone (minus Zenoh's receive thread) and repeatable.

``python -m services.viewer.replay TRACE [--scenario FILE] [--out replay.rrd]
[--profile out.prof] [--set camera_every_n=4 ...]``
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import tempfile
import time
from dataclasses import asdict, fields, replace
from pathlib import Path

import zenoh

from services.viewer.__main__ import handlers, open_recording
from services.viewer.config import ViewerConfig
from services.viewer.home import home_geometry
from services.viewer.recorder import Recorder
from services.viewer.trace import read_trace
from shared import keys
from shared.codec import DecodeError
from shared.messages import ClockTick
from shared.scenario import DEFAULT_SCENARIO, load_scenario


def _router(table: dict):
    """key -> handler, by the same key-expression matching Zenoh does (cached per key)."""
    exprs = [(zenoh.KeyExpr(k), h) for k, h in table.items()]
    cache: dict = {}

    def route(key: str):
        if key not in cache:
            ke = zenoh.KeyExpr(key)
            cache[key] = next((h for e, h in exprs if e.intersects(ke)), None)
        return cache[key]

    return route


def replay(trace: Path, cfg: ViewerConfig, scenario_path: Path, profile: Path | None = None):
    """Feed ``trace`` to a Recorder writing ``cfg.out_path``; returns the measurements."""
    scenario = load_scenario(scenario_path)
    samples = list(read_trace(trace))  # read first: file I/O is not the viewer's cost
    sim_s = 0.0
    for key, payload in samples:
        if key == keys.clock():
            sim_s = max(sim_s, ClockTick.decode(payload).t_s)
    rec, _ = open_recording(cfg, [r.id for r in scenario.robots], home_geometry(scenario).bounds())
    recorder = Recorder(rec, cfg, scenario)
    route = _router(handlers(recorder))
    # from here on the steady state: startup (imports, blueprint, home) is left out
    c0, t0, w0 = time.process_time(), time.thread_time(), time.monotonic()
    # CPU time of this thread, not wall time: the machine is shared, preemption is not cost
    prof = cProfile.Profile(time.thread_time) if profile else None
    if prof:
        prof.enable()
    bad = unrouted = 0
    by_kind: dict[str, float] = {}  # handler CPU per message kind (last key chunk)
    for key, payload in samples:
        h = route(key)
        if h is None:
            unrouted += 1
            continue
        k0 = time.thread_time()
        try:
            h(key, payload)
        except DecodeError:
            bad += 1
        kind = key.rsplit("/", 1)[-1] if not key.startswith("home/hazards/") else "hazard"
        by_kind[kind] = by_kind.get(kind, 0.0) + time.thread_time() - k0
    handled_thread_s = time.thread_time() - t0
    c_close = time.process_time()
    recorder.close()  # flushes: Rerun's encoding and writing are counted in process CPU
    if prof:
        prof.disable()
        prof.dump_stats(str(profile))
    cpu = time.process_time() - c0
    return {
        "samples": len(samples),
        "bad": bad,
        "unrouted": unrouted,
        "sim_s": round(sim_s, 2),
        "process_cpu_s": round(cpu, 3),
        "handler_thread_cpu_s": round(handled_thread_s, 3),
        "cpu_s_per_sim_s": round(cpu / sim_s, 4) if sim_s else None,
        "wall_s": round(time.monotonic() - w0, 3),
        "rrd_mb": round(Path(cfg.out_path).stat().st_size / 1e6, 3),
        "close_cpu_s": round(time.process_time() - c_close, 3),
        "handler_cpu_s_by_kind": {k: round(v, 3) for k, v in sorted(by_kind.items())},
        "counts": dict(sorted(recorder.counts.items())),
    }


def _overrides(items: list[str]) -> dict:
    types = {f.name: f.type for f in fields(ViewerConfig)}
    out = {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in types:
            raise SystemExit(f"replay: no config field {name!r}")
        cast = {"int": int, "float": float, "bool": lambda v: v.lower() in ("1", "true")}
        out[name] = cast.get(str(types[name]), str)(value)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m services.viewer.replay", description=__doc__.split("\n")[0]
    )
    p.add_argument("trace")
    p.add_argument("--scenario", help="default: scenario.toml beside the trace, else the home")
    p.add_argument("--out", help="recording written (default: a temporary file)")
    p.add_argument("--profile", help="write a cProfile of the handling here and print its top")
    p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="config")
    a = p.parse_args(argv)
    trace = Path(a.trace)
    scenario = Path(a.scenario) if a.scenario else trace.with_name("scenario.toml")
    if not scenario.is_file():
        scenario = DEFAULT_SCENARIO
    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or str(Path(tmp) / "replay.rrd")
        cfg = replace(ViewerConfig(out_path=out, optimize_on_close=False), **_overrides(a.set))
        res = replay(trace, cfg, Path(scenario), Path(a.profile) if a.profile else None)
    res["config"] = {k: v for k, v in asdict(cfg).items() if k != "out_path"}
    print(json.dumps(res, indent=2))
    if a.profile:
        pstats.Stats(a.profile).sort_stats("cumulative").print_stats(25)
    return 0


if __name__ == "__main__":
    sys.exit(main())
