"""Replay a viewer trace (``NAO_VIEWER_TRACE``) through the viewer's own handlers into a fresh
recording and measure what it costs: process CPU (Python plus Rerun's own threads), the
handling thread's share, CPU per sim second, and optionally a cProfile of the handling.

No Zenoh session: the samples go straight to the handlers in the recorded order, so the
numbers are the viewer's work alone (minus Zenoh's receive thread) and repeatable.

``python -m services.viewer.replay TRACE [--scenario FILE] [--out replay.rrd]
[--profile out.prof] [--set camera_every_n=4 ...] [--loops N [--pace X]]``

Memory over a long run: ``--loops N`` replays the trace N times, each pass moved later by the
trace's length (ticks, sim times, registry revisions: :func:`services.viewer.trace.shifted`),
and samples the resident set size (``VmRSS``) after every pass; the result has the RSS per sim
second and its slope in MB per sim-minute over the second half (as ``benchmarks/soak.py``).
``--pace X`` holds the replay to X sim seconds per wall second and divides the batcher's flush
period by X, so Rerun makes as many chunks per sim second as in a run (its batcher flushes on
wall time: unpaced, one chunk would hold minutes of sim time).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, fields, replace
from pathlib import Path

import numpy as np
import zenoh

from services.viewer.__main__ import handlers, open_recording
from services.viewer.config import ViewerConfig
from services.viewer.home import home_geometry
from services.viewer.recorder import Recorder
from services.viewer.trace import read_trace, shifted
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


def rss_mb() -> float | None:
    """This process's resident set size (Linux ``/proc/self/status``; None elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _slope_mb_per_min(points: list[tuple[float, float]]) -> float | None:
    """Least-squares slope of RSS against sim time over the second half, MB per sim-minute."""
    half = points[len(points) // 2 :]
    if len(half) < 2:
        return None
    t, m = np.array(half).T
    return float(np.polyfit(t / 60.0, m, 1)[0])


def _clock_span(samples: list[tuple[str, bytes]]) -> tuple[int, float, float]:
    """Ticks and sim seconds one pass of the trace covers, and its last tick's time."""
    ticks = []
    for key, payload in samples:
        if key == keys.clock():
            try:
                ticks.append(ClockTick.decode(payload))
            except DecodeError:
                continue
    if not ticks:
        return 0, 0.0, 0.0
    last = max(ticks, key=lambda c: c.tick)
    return last.tick + 1, last.t_s + last.dt_s, max(c.t_s for c in ticks)


def replay(
    trace: Path,
    cfg: ViewerConfig,
    scenario_path: Path,
    profile: Path | None = None,
    loops: int = 1,
    pace: float = 0.0,
):
    """Feed ``trace`` (``loops`` times, each pass later in time, at most ``pace`` sim seconds
    per wall second if > 0) to a Recorder writing ``cfg.out_path``; returns the measurements."""
    scenario = load_scenario(scenario_path)
    samples = list(read_trace(trace))  # read first: file I/O is not the viewer's cost
    n_ticks, span_s, last_t_s = _clock_span(samples)
    if loops > 1:  # the run ends once: a final tick only in the last pass
        final = [k == keys.clock() and _is_final(p) for k, p in samples]
        looped = [s for s, f in zip(samples, final, strict=True) if not f]
    else:
        looped = samples
    sim_s = span_s * (loops - 1) + last_t_s
    if pace > 0:  # as many chunks per sim second as a run at real time
        cfg = replace(cfg, batch_flush_s=cfg.batch_flush_s / pace)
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
    rss: list[tuple[float, float]] = []  # (sim s at the end of a pass, MB)
    shift_s = 0.0  # thread CPU spent moving samples in time: not the viewer's
    for n in range(loops):
        last = n == loops - 1
        for key, payload in samples if last else looped:
            if n:
                s0 = time.thread_time()
                payload = shifted(payload, n * n_ticks, n * span_s, n * REVISION_STEP)
                shift_s += time.thread_time() - s0
            if pace > 0 and key == keys.clock():
                _hold(key, payload, pace, w0)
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
        mb = rss_mb()
        if loops > 1 and mb is not None:
            rss.append(((n + 1) * span_s, mb))
    handled_thread_s = time.thread_time() - t0 - shift_s
    c_close = time.process_time()
    recorder.close()  # flushes: Rerun's encoding and writing are counted in process CPU
    if prof:
        prof.disable()
        prof.dump_stats(str(profile))
    cpu = time.process_time() - c0 - shift_s
    memory = {}
    if rss:
        memory = {
            "rss_mb_by_sim_s": [[round(t, 1), round(m, 1)] for t, m in rss],
            "rss_slope_mb_per_sim_min": _round(_slope_mb_per_min(rss), 3),
        }
    return {
        "samples": len(samples) + (loops - 1) * len(looped),
        "loops": loops,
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
        **memory,
    }


# Registry revisions added per pass: above any revision a hazard reaches in one trace.
REVISION_STEP = 1_000_000


def _round(v: float | None, digits: int) -> float | None:
    return None if v is None else round(v, digits)


def _is_final(payload: bytes) -> bool:
    try:
        return ClockTick.decode(payload).final
    except DecodeError:
        return False


def _hold(key: str, payload: bytes, pace: float, w0: float) -> None:
    """Wait until the wall clock catches up with this tick at ``pace`` sim s per wall s."""
    try:
        t_s = ClockTick.decode(payload).t_s
    except DecodeError:
        return
    ahead = t_s / pace - (time.monotonic() - w0)
    if ahead > 0:
        time.sleep(ahead)  # pacing a benchmark, not waiting for a condition


def _overrides(items: list[str]) -> dict:
    types = {f.name: f.type for f in fields(ViewerConfig)}
    out = {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in types:
            raise SystemExit(f"replay: no config field {name!r}")
        cast: dict[str, Callable[[str], object]] = {
            "int": int,
            "float": float,
            "bool": lambda v: v.lower() in ("1", "true"),
        }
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
    p.add_argument(
        "--loops", type=int, default=1, help="replay the trace N times, later each time (RSS)"
    )
    p.add_argument("--pace", type=float, default=0.0, help="at most X sim seconds per wall second")
    a = p.parse_args(argv)
    trace = Path(a.trace)
    scenario = Path(a.scenario) if a.scenario else trace.with_name("scenario.toml")
    if not scenario.is_file():
        scenario = DEFAULT_SCENARIO
    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or str(Path(tmp) / "replay.rrd")
        cfg = replace(ViewerConfig(out_path=out, optimize_on_close=False), **_overrides(a.set))
        if a.loops < 1 or a.pace < 0:
            raise SystemExit("replay: --loops must be >= 1 and --pace >= 0")
        res = replay(
            trace, cfg, Path(scenario), Path(a.profile) if a.profile else None, a.loops, a.pace
        )
    res["config"] = {k: v for k, v in asdict(cfg).items() if k != "out_path"}
    print(json.dumps(res, indent=2))
    if a.profile:
        pstats.Stats(a.profile).sort_stats("cumulative").print_stats(25)
    return 0


if __name__ == "__main__":
    sys.exit(main())
