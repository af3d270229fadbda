"""How much the viewer (Rerun recorder) slows the lockstep sim.

Runs the supervisor on the same scenario, seed and duration with the viewer and without it
(``--no-viewer``), interleaved A B A B ... so that load from other processes on the machine
hits both configurations alike, and compares the sim's own real-time factor
(``sim_stats.json``: sim time / wall time of the stepping loop, startup excluded). Prints a
table and writes JSON (per run: real-time factor, lockstep timeouts, recording size and
MB per sim-minute, the viewer's own CPU seconds from its last log line -- in all, and since
the first tick, i.e. without its ~1 s of startup; per configuration: median, min, max;
overhead = 1 - median_with / median_without).

The default is short (one pair of 10 s runs, about a minute on 2 cores); for a number worth
quoting use an idle machine and e.g. ``--duration 60 --pairs 3``:

``python -m benchmarks.viewer_overhead [--duration 10] [--pairs 1] [--out viewer_overhead]``

For the viewer's CPU alone, repeatable and without the sim, record a trace and replay it:
``NAO_VIEWER_TRACE=t.bin nao-home run ...`` then ``python -m services.viewer.replay t.bin``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

from shared.net import free_port

REPO = Path(__file__).resolve().parents[1]


_CPU = re.compile(
    r"run finished.*; cpu (?P<total>[0-9.]+) s"
    r"(?: \((?P<steady>[0-9.]+) s since the first tick(?:; worker (?P<worker>[0-9.]+) s)?)?"
)


def parse_viewer_cpu(log_text: str) -> dict:
    """The viewer's CPU seconds from its final log line: total, since the first tick, worker
    thread (None where the line does not say)."""
    matches = list(_CPU.finditer(log_text))
    found = matches[-1] if matches else None  # the last run's line
    if found is None:
        return {"total": None, "steady": None, "worker": None}
    return {k: None if v is None else float(v) for k, v in found.groupdict().items()}


def run_once(
    out: Path,
    viewer: bool,
    duration_s: float,
    seed: int | None,
    scenario: str | None,
    env_extra: dict[str, str] | None = None,
) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "deploy.supervisor",
        "--duration",
        str(duration_s),
        "--out",
        str(out),
        "--router-endpoint",
        f"tcp/127.0.0.1:{free_port()}",
        "--no-progress",
    ]
    if not viewer:
        cmd.append("--no-viewer")
    if seed is not None:
        cmd += ["--seed", str(seed)]
    if scenario:
        cmd += ["--scenario", scenario]
    env = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "RERUN_ANALYTICS": "0",
        "NAO_HOME_SCREENSHOT": "0",
        **(env_extra or {}),
    }
    t0 = time.monotonic()
    res = subprocess.run(
        cmd,
        cwd=REPO,
        env=env,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        check=False,
    )
    wall = time.monotonic() - t0
    stats_path = out / "sim_stats.json"
    if not stats_path.is_file():
        raise RuntimeError(
            f"{out}: no sim_stats.json (exit {res.returncode}): {res.stderr.strip()[-400:]}"
        )
    stats = json.loads(stats_path.read_text())
    rrd = out / "recording.rrd"
    size_mb = rrd.stat().st_size / 1e6 if rrd.is_file() else None
    sim_s = float(stats["sim_time_s"])
    log = out / "logs" / "viewer.log"
    cpu = {"total": None, "steady": None, "worker": None}
    if viewer and log.is_file():
        cpu = parse_viewer_cpu(log.read_text(errors="replace"))
    viewer_cpu, steady = cpu["total"], cpu["steady"]
    backlog = None
    if viewer and log.is_file():
        found = re.findall(r"max backlog (\d+)", log.read_text(errors="replace"))
        backlog = int(found[-1]) if found else None
    return {
        "viewer": viewer,
        "out": str(out),
        "exit_code": res.returncode,
        "real_time_factor": float(stats["real_time_factor"]),
        "sim_time_s": sim_s,
        "sim_wall_s": float(stats["wall_time_s"]),
        "supervisor_wall_s": round(wall, 2),
        "lockstep_timeouts": stats.get("lockstep_timeouts"),
        "viewer_cpu_s": viewer_cpu,
        "viewer_cpu_s_per_sim_s": None if viewer_cpu is None else round(viewer_cpu / sim_s, 3),
        "viewer_cpu_steady_s": steady,
        "viewer_worker_cpu_s": cpu["worker"],
        "viewer_cpu_steady_s_per_sim_s": None if steady is None else round(steady / sim_s, 3),
        "viewer_max_backlog": backlog,  # samples queued at most: bounded = it kept up
        "rrd_mb": None if size_mb is None else round(size_mb, 3),
        "rrd_mb_per_sim_min": None if size_mb is None else round(size_mb / sim_s * 60.0, 3),
    }


def pair_overheads(runs: list[dict]) -> list[float]:
    """1 - with/without for each pair (runs in order, two per pair, either order)."""
    out = []
    for a, b in zip(runs[0::2], runs[1::2], strict=False):
        w, wo = (a, b) if a["viewer"] else (b, a)
        if w["viewer"] and not wo["viewer"] and wo["real_time_factor"] > 0:
            out.append(1.0 - w["real_time_factor"] / wo["real_time_factor"])
    return out


def bootstrap_ci(values: list[float], n_resamples: int = 10_000, seed: int = 0) -> tuple:
    """95 % percentile-bootstrap interval of the mean of ``values`` (None for < 3 values):
    how sure the pairs make the overhead, given the load's run-to-run spread."""
    if len(values) < 3:
        return None
    import numpy as np  # only here: the benchmark's runs need nothing but the stdlib

    v = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), size=(n_resamples, len(v)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return round(float(lo), 4), round(float(hi), 4)


def summarize(runs: list[dict]) -> dict:
    out = {}
    for name, flag in (("with_viewer", True), ("without_viewer", False)):
        rtf = [r["real_time_factor"] for r in runs if r["viewer"] is flag]
        if rtf:
            out[name] = {
                "n": len(rtf),
                "median_rtf": statistics.median(rtf),
                "min_rtf": min(rtf),
                "max_rtf": max(rtf),
            }
    if "with_viewer" in out and "without_viewer" in out:
        w, wo = out["with_viewer"]["median_rtf"], out["without_viewer"]["median_rtf"]
        out["overhead"] = round(1.0 - w / wo, 4) if wo > 0 else None
        # the spread the load of the machine gives one configuration, for scale
        out["spread_without"] = round(
            (out["without_viewer"]["max_rtf"] - out["without_viewer"]["min_rtf"]) / wo, 4
        )
    pairs = pair_overheads(runs)
    if pairs:
        out["pair_overheads"] = [round(v, 4) for v in pairs]
        out["mean_pair_overhead"] = round(statistics.fmean(pairs), 4)
        out["mean_pair_overhead_ci95"] = bootstrap_ci(pairs)
    for key in ("viewer_cpu_s_per_sim_s", "viewer_cpu_steady_s_per_sim_s"):
        vals = [r[key] for r in runs if r.get(key) is not None]
        if vals:
            out[key] = statistics.median(vals)
    sizes = [r["rrd_mb_per_sim_min"] for r in runs if r["rrd_mb_per_sim_min"] is not None]
    if sizes:
        out["rrd_mb_per_sim_min"] = statistics.median(sizes)
        out["rrd_mb_10_min_extrapolated"] = round(10 * statistics.median(sizes), 1)
    return out


def _f(v, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def table(runs: list[dict], summary: dict) -> str:
    """The runs, the configurations and the verdict as aligned text."""
    lines = [
        f"{'run':22s} {'RTF':>6s} {'timeouts':>8s} {'rrd MB':>7s} {'viewer cpu s':>12s}"
        f" {'in run s':>8s} {'s/sim s':>7s} {'backlog':>7s}"
    ]
    for r in runs:
        lines.append(
            f"{Path(r['out']).name:22s} {r['real_time_factor']:6.3f} "
            f"{_f(r['lockstep_timeouts'], 'd'):>8s} {_f(r['rrd_mb'], '.2f'):>7s} "
            f"{_f(r['viewer_cpu_s'], '.1f'):>12s} {_f(r.get('viewer_cpu_steady_s'), '.2f'):>8s} "
            f"{_f(r.get('viewer_cpu_steady_s_per_sim_s'), '.3f'):>7s} "
            f"{_f(r.get('viewer_max_backlog'), 'd'):>7s}"
        )
    lines += ["", f"{'configuration':16s} {'n':>2s} {'median RTF':>10s} {'min':>7s} {'max':>7s}"]
    for name in ("with_viewer", "without_viewer"):
        c = summary.get(name)
        if c:
            lines.append(
                f"{name:16s} {c['n']:2d} {c['median_rtf']:10.3f} {c['min_rtf']:7.3f} "
                f"{c['max_rtf']:7.3f}"
            )
    if summary.get("overhead") is not None:
        lines.append(
            f"overhead (1 - with/without, medians): {100 * summary['overhead']:.1f} % "
            f"(spread without the viewer: {100 * summary['spread_without']:.1f} %)"
        )
    if summary.get("pair_overheads"):
        ci = summary.get("mean_pair_overhead_ci95")
        ci_text = (
            ""
            if ci is None
            else f", 95 % bootstrap interval {100 * ci[0]:.1f} to {100 * ci[1]:.1f} %"
        )
        lines.append(
            f"overhead per pair: {', '.join(f'{100 * v:.1f}' for v in summary['pair_overheads'])} %;"
            f" mean {100 * summary['mean_pair_overhead']:.1f} %{ci_text}"
        )
    if "rrd_mb_per_sim_min" in summary:
        lines.append(
            f"recording: {summary['rrd_mb_per_sim_min']:.2f} MB per sim-minute -> "
            f"{summary['rrd_mb_10_min_extrapolated']} MB for 10 minutes"
        )
    if "viewer_cpu_s_per_sim_s" in summary:
        lines.append(
            f"viewer CPU per sim second (median): {summary['viewer_cpu_s_per_sim_s']:.3f} s in all, "
            f"{_f(summary.get('viewer_cpu_steady_s_per_sim_s'), '.3f')} s after startup"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.viewer_overhead", description=__doc__.split("\n")[0]
    )
    p.add_argument("--duration", type=float, default=10.0, help="sim seconds per run")
    p.add_argument("--pairs", type=int, default=1, help="A B pairs (viewer, no viewer)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--scenario", default=None)
    p.add_argument("--out", default="viewer_overhead", help="folder for runs and the JSON")
    a = p.parse_args(argv)
    root = Path(a.out)
    root.mkdir(parents=True, exist_ok=True)
    runs = []
    for i in range(a.pairs):
        # A B, B A, A B ...: a slow drift of the machine's load favours neither configuration
        for viewer in (True, False) if i % 2 == 0 else (False, True):
            tag = "viewer" if viewer else "noviewer"
            r = run_once(root / f"{i}_{tag}", viewer, a.duration, a.seed, a.scenario)
            runs.append(r)
            print(
                f"pair {i} {tag:9s} rtf {r['real_time_factor']:.3f} "
                f"timeouts {r['lockstep_timeouts']} rrd {r['rrd_mb']} MB "
                f"viewer cpu {r['viewer_cpu_s']} s",
                flush=True,
            )
    summary = summarize(runs)
    print()
    print(table(runs, summary))
    result = {
        "duration_s": a.duration,
        "pairs": a.pairs,
        "seed": a.seed,
        "scenario": a.scenario,
        "runs": runs,
        "summary": summary,
    }
    (root / "viewer_overhead.json").write_text(json.dumps(result, indent=2))
    print(f"json: {root / 'viewer_overhead.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
