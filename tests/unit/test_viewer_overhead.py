"""benchmarks/viewer_overhead.py's pure parts: the viewer's CPU read from its log line (new
and old forms), the summary's overhead and medians, and the printed table."""

from __future__ import annotations

import pytest

from benchmarks.viewer_duty import analyse, duty_overheads, window_means
from benchmarks.viewer_overhead import parse_viewer_cpu, summarize, table

LINE = (
    "viewer: run finished at tick 400; recorded camera=202; bad input 0; max backlog 23; "
    "cpu 3.2 s (2.00 s since the first tick; worker 1.14 s; by thread: python 2.05, rx-0 0.24)"
)


def _run(name: str, viewer: bool, rtf: float, cpu=None, steady=None) -> dict:
    return {
        "out": f"/x/{name}",
        "viewer": viewer,
        "real_time_factor": rtf,
        "lockstep_timeouts": 0,
        "rrd_mb": 2.4 if viewer else None,
        "rrd_mb_per_sim_min": 7.2 if viewer else None,
        "viewer_cpu_s": cpu,
        "viewer_cpu_s_per_sim_s": None if cpu is None else cpu / 20,
        "viewer_cpu_steady_s": steady,
        "viewer_cpu_steady_s_per_sim_s": None if steady is None else steady / 20,
    }


def test_viewer_cpu_is_read_from_its_final_line():
    assert parse_viewer_cpu("noise\n" + LINE + "\n") == {
        "total": 3.2,
        "steady": 2.0,
        "worker": 1.14,
    }
    old = "viewer: run finished at tick 9; recorded x=1; bad input 0; cpu 2.8 s"
    assert parse_viewer_cpu(old) == {"total": 2.8, "steady": None, "worker": None}
    assert parse_viewer_cpu("no such line") == {"total": None, "steady": None, "worker": None}


def test_summary_and_table():
    runs = [
        _run("0_viewer", True, 0.54, 3.2, 2.0),
        _run("0_noviewer", False, 0.60),
        _run("1_viewer", True, 0.58, 3.0, 1.8),
        _run("1_noviewer", False, 0.62),
    ]
    s = summarize(runs)
    assert s["overhead"] == pytest.approx(1 - 0.56 / 0.61, abs=1e-4)
    assert s["viewer_cpu_steady_s_per_sim_s"] == pytest.approx(0.095)
    assert s["rrd_mb_10_min_extrapolated"] == 72.0
    text = table(runs, s)
    assert "0_viewer" in text and "1_noviewer" in text and "overhead" in text
    assert "0.095 s after startup" in text
    assert text.count("\n") >= 8


def test_pair_overheads_take_either_order_and_the_interval_brackets_the_mean():
    runs = [
        _run("0_viewer", True, 0.54),
        _run("0_noviewer", False, 0.60),
        _run("1_noviewer", False, 0.62),  # B A: the second pair runs without the viewer first
        _run("1_viewer", True, 0.58),
        _run("2_viewer", True, 0.50),
        _run("2_noviewer", False, 0.50),
    ]
    s = summarize(runs)
    expected = [1 - 0.54 / 0.60, 1 - 0.58 / 0.62, 0.0]
    assert s["pair_overheads"] == pytest.approx(expected, abs=1e-4)
    assert s["mean_pair_overhead"] == pytest.approx(sum(expected) / 3, abs=1e-4)
    lo, hi = s["mean_pair_overhead_ci95"]
    assert min(expected) - 1e-4 <= lo <= s["mean_pair_overhead"] <= hi <= max(expected) + 1e-4
    assert hi - lo > 0.01  # three different pairs: not a point
    assert "overhead per pair" in table(runs, s) and "bootstrap" in table(runs, s)
    assert summarize(runs[:4]).get("mean_pair_overhead_ci95") is None  # 2 pairs: no interval


def test_duty_windows_recover_a_known_overhead_under_drift():
    """Ticks 10 % slower in on windows (even windows of 2 s), on a machine whose speed drifts
    by 30 % over the run: each on window against the off window after it gives the 10 %
    back (a comparison of run halves would not), and the settle time leaves out the ticks at
    each switch on, which carry a burst here."""
    starts, ms = [], []
    t = 1000.0
    while t < 1060.0:
        drift = 1.0 + 0.3 * (t - 1000.0) / 60.0
        on = int(t // 2.0) % 2 == 0
        d = 20.0 * drift / (0.9 if on else 1.0)
        if on and t - 2.0 * int(t // 2.0) < 0.1:
            d *= 5.0  # switching on: a burst
        starts.append(t)
        ms.append(d)
        t += d / 1000.0
    starts.append(t)  # the final tick: a start without a duration
    means = window_means(starts, ms, 2.0, 0.2)
    ov = duty_overheads(means)
    assert len(ov) >= 14
    assert all(abs(v - 0.1) < 0.01 for v in ov), ov
    res = analyse({"per_tick_start_monotonic_s": starts, "per_tick_ms": ms}, 2.0, 0.2)
    assert res["windows_on"] >= 15 and res["mean_tick_ms_on"] > res["mean_tick_ms_off"]
    # without the settle time the bursts bias every window
    raw = duty_overheads(window_means(starts, ms, 2.0, 0.0))
    assert max(abs(v - 0.1) for v in raw) > 0.01
