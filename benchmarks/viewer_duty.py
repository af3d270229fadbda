"""The viewer's cost measured inside one run: its work switched on and off in windows.

Run pairs (``viewer_overhead.py``) compare runs a minute apart, and on a shared 2-core
machine the speed of the same run moves by 10-20 % between minutes: 28 pairs still left
the overhead between 6 and 11 %. Here the supervisor runs once with the viewer in its
benchmark duty cycle (``NAO_VIEWER_DUTY_S``): in even windows of ``--window`` seconds of the
machine's monotonic clock the viewer does all its work, in odd ones it drops what it
receives unread (it still receives it: the router's and Zenoh's part of the cost is in both
halves, so this measures the viewer's own work). The sim writes every tick's wall time and
start on the same clock (``sim_stats.json``); ticks are put in their window, the first
``--settle`` seconds after a switch left out, and each on window is compared with the off
window after it: overhead = 1 - mean tick time off / mean tick time on, i.e. the same
1 - RTF with / RTF without as the pairs, but a few seconds apart instead of a minute.

    PYTHONPATH=. python -m benchmarks.viewer_duty [--duration 120] [--runs 2] [--window 3]
        [--out viewer_duty]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from benchmarks.viewer_overhead import bootstrap_ci, run_once


def window_means(
    starts_s: list[float], tick_ms: list[float], window_s: float, settle_s: float
) -> dict[int, float]:
    """Mean tick time (ms) per window index of the monotonic clock, leaving out the ticks
    that start within ``settle_s`` of their window's start (and windows without ticks)."""
    sums: dict[int, list[float]] = {}
    for t0, ms in zip(starts_s, tick_ms, strict=False):  # the final tick has no duration
        w = int(t0 // window_s)
        if t0 - w * window_s < settle_s:
            continue
        acc = sums.setdefault(w, [0.0, 0])
        acc[0] += ms
        acc[1] += 1
    return {w: total / n for w, (total, n) in sums.items() if n > 0}


def duty_overheads(means: dict[int, float]) -> list[float]:
    """1 - off / on for every even (on) window followed by its odd (off) window."""
    return [1.0 - means[w + 1] / means[w] for w in sorted(means) if w % 2 == 0 and w + 1 in means]


def analyse(stats: dict, window_s: float, settle_s: float) -> dict:
    means = window_means(
        stats["per_tick_start_monotonic_s"], stats["per_tick_ms"], window_s, settle_s
    )
    ov = duty_overheads(means)
    on = [m for w, m in means.items() if w % 2 == 0]
    off = [m for w, m in means.items() if w % 2 == 1]
    return {
        "windows_on": len(on),
        "windows_off": len(off),
        "mean_tick_ms_on": round(statistics.fmean(on), 3) if on else None,
        "mean_tick_ms_off": round(statistics.fmean(off), 3) if off else None,
        "window_overheads": [round(v, 4) for v in ov],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.viewer_duty", description=__doc__.split("\n")[0]
    )
    p.add_argument("--duration", type=float, default=120.0, help="sim seconds per run")
    p.add_argument("--runs", type=int, default=2, help="runs (their windows are pooled)")
    p.add_argument("--window", type=float, default=3.0, help="on / off window, wall seconds")
    p.add_argument("--settle", type=float, default=0.3, help="left out after each switch, s")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--out", default="viewer_duty", help="folder for runs and the JSON")
    a = p.parse_args(argv)
    if not a.settle < a.window:
        p.error("--settle must be shorter than --window")
    root = Path(a.out)
    root.mkdir(parents=True, exist_ok=True)
    runs, pooled = [], []
    for i in range(a.runs):
        out = root / f"{i}_duty"
        r = run_once(out, True, a.duration, a.seed, None, {"NAO_VIEWER_DUTY_S": str(a.window)})
        stats = json.loads((out / "sim_stats.json").read_text())
        r.update(analyse(stats, a.window, a.settle))
        runs.append(r)
        pooled += r["window_overheads"]
        ov = r["window_overheads"]
        print(
            f"run {i}: rtf {r['real_time_factor']:.3f}, {len(ov)} window pairs, mean tick "
            f"{r['mean_tick_ms_on']} ms on / {r['mean_tick_ms_off']} ms off, overhead "
            f"{100 * statistics.fmean(ov):.1f} %"
            if ov
            else f"run {i}: no window pairs",
            flush=True,
        )
    summary = {
        "window_pairs": len(pooled),
        "mean_overhead": round(statistics.fmean(pooled), 4) if pooled else None,
        "median_overhead": round(statistics.median(pooled), 4) if pooled else None,
        "mean_overhead_ci95": bootstrap_ci(pooled),
    }
    print()
    print(f"{'run':10s} {'RTF':>6s} {'pairs':>5s} {'tick ms on':>10s} {'off':>7s} {'overhead':>8s}")
    for i, r in enumerate(runs):
        ov = r["window_overheads"]
        print(
            f"{i:<10d} {r['real_time_factor']:6.3f} {len(ov):5d} "
            f"{r['mean_tick_ms_on'] or 0:10.2f} {r['mean_tick_ms_off'] or 0:7.2f} "
            f"{100 * statistics.fmean(ov) if ov else 0:7.1f}%"
        )
    ci = summary["mean_overhead_ci95"]
    if summary["mean_overhead"] is not None:
        print(
            f"viewer's own work, {summary['window_pairs']} window pairs of {a.window:g} s: mean "
            f"{100 * summary['mean_overhead']:.1f} %"
            + (
                ""
                if ci is None
                else f", 95 % bootstrap interval {100 * ci[0]:.1f}-{100 * ci[1]:.1f} %"
            )
        )
    result = {"args": vars(a), "runs": runs, "summary": summary}
    (root / "viewer_duty.json").write_text(json.dumps(result, indent=2))
    print(f"json: {root / 'viewer_duty.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
