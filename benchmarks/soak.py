"""Soak test: a long two-robot run under the supervisor, sampling every process's memory.

``python benchmarks/soak.py --sim-hours 3 --out runs/soak`` (or ``--sim-minutes``) starts
``deploy.supervisor``,
and every ``--sample-s`` wall seconds reads the resident set size (``VmRSS`` in
``/proc/<pid>/status``) of the supervisor and of each service process, and the sim time from
the run's ``status.json``. At the end it fits, per process, a least-squares line of RSS
against sim time over the second half of the run (after warm-up: caches, maps and the
recorder's buffers fill first) and reports the slope in MB per sim-minute, the error lines in
the logs, and whether anything was lost (run complete, no restart, lockstep timeouts,
unacknowledged alerts, the registry's rejected alerts). Writes ``soak.json`` in ``--out``.

It also samples each process's CPU time (utime + stime) and reports CPU seconds per sim
second in windows of sim time, with the first and the last hour of the run after the first
minute (the first and last third when it ran less than two hours; the issue's check that it
does not grow: last within 5 % of first), the sizes of the registry's database (with its
WAL) and of the recording over sim time, each against its retention (the recording's kept
segments, the cleared hazards the database still holds), the machine's reference time
(``machine_ref_ms``, before the run) and its load average during the run. SIGINT (Ctrl-C)
stops the run early through the supervisor's clean stop; the report covers what ran.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # this tree's modules, also when run as a script

from benchmarks.sim_speed import machine_reference_ms  # noqa: E402
from services.hazard_registry.config import RegistryConfig  # noqa: E402
from services.viewer.config import ViewerConfig  # noqa: E402
from services.viewer.segments import finished_segments  # noqa: E402

ERROR_RE = re.compile(r"\b(ERROR|CRITICAL|Traceback)\b")


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of ``pid`` so far (None once it is gone)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    f = text[text.rindex(")") + 2 :].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def cpu_per_sim_s(
    samples: list[tuple[float, float]], skip_s: float = 60.0, hour_s: float = 3600.0
) -> dict | None:
    """CPU seconds per sim second: per tenth of the run, and over its first and last hour
    when the run (after ``skip_s`` of start-up) spans two hours or more, else over its first
    and last third (``basis`` says which). ``samples``: (sim time, cumulative CPU s)."""
    pts = [(t, c) for t, c in samples if t >= skip_s]
    if len(pts) < 6 or pts[-1][0] - pts[0][0] <= 0:
        return None
    t = np.array([p[0] for p in pts])
    c = np.array([p[1] for p in pts])

    def rate(lo: float, hi: float) -> float | None:
        i, j = np.searchsorted(t, lo), np.searchsorted(t, hi, side="right") - 1
        return None if j <= i or t[j] <= t[i] else float((c[j] - c[i]) / (t[j] - t[i]))

    span = t[-1] - t[0]
    windows = [rate(t[0] + k * span / 10, t[0] + (k + 1) * span / 10) for k in range(10)]
    part = hour_s if span >= 2 * hour_s else span / 3
    first, last = rate(t[0], t[0] + part), rate(t[-1] - part, t[-1])
    return {
        "basis": "first and last hour" if span >= 2 * hour_s else "first and last third",
        "part_sim_s": round(float(part), 1),
        "windows": [None if w is None else round(w, 4) for w in windows],
        "first": None if first is None else round(first, 4),
        "last": None if last is None else round(last, 4),
        "last_over_first": None if not first or last is None else round(last / first, 3),
    }


def process_name(pid: int) -> str | None:
    """A stable name for a run process from its command line (agent-<id>, sim, ...)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    args = [a.decode(errors="replace") for a in argv if a]
    if "-m" not in args:
        return None
    mod = args[args.index("-m") + 1]
    if mod == "services.robot_agent" and "--robot-id" in args:
        return f"agent-{args[args.index('--robot-id') + 1]}"
    if mod.startswith("services.") or mod.startswith("deploy."):
        return mod.split(".", 1)[1]
    return None


def children_of(root: int) -> list[int]:
    """Every descendant of ``root`` (services run in their own sessions, not its group)."""
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
                parent[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
    out, frontier = [], [root]
    while frontier:
        p = frontier.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        frontier += kids
    return out


def slope_mb_per_min(samples: list[tuple[float, float]]) -> float | None:
    """Least-squares slope (MB per sim-minute) over the second half of the samples."""
    pts = [(t, m) for t, m in samples if t is not None]
    if len(pts) < 4:
        return None
    t0 = pts[-1][0] / 2.0
    half = [(t, m) for t, m in pts if t >= t0]
    if len(half) < 3 or half[-1][0] - half[0][0] <= 0:
        return None
    t = np.array([p[0] for p in half]) / 60.0
    m = np.array([p[1] for p in half])
    return float(np.polyfit(t, m, 1)[0])


def error_lines(logs: Path) -> dict[str, list[str]]:
    out = {}
    for f in sorted(logs.glob("*.log")):
        lines = [
            ln.strip() for ln in f.read_text(errors="replace").splitlines() if ERROR_RE.search(ln)
        ]
        if lines:
            out[f.name] = lines[:20] + ([f"... {len(lines) - 20} more"] if len(lines) > 20 else [])
    return out


def lost(run: Path) -> dict:
    """What the run's own outputs say about losses."""

    def load(name: str) -> dict:
        p = run / name
        return json.loads(p.read_text()) if p.is_file() else {}

    m, sim, reg = load("metrics.json"), load("sim_stats.json"), load("registry_stats.json")
    agents = {p.stem: json.loads(p.read_text()) for p in run.glob("agent_*_stats.json")}
    return {
        "run_complete": m.get("run", {}).get("complete"),
        "restarts": m.get("run", {}).get("restarts"),
        "lockstep_timeouts": sim.get("lockstep_timeouts"),
        "sim_time_s": sim.get("sim_time_s"),
        "real_time_factor": sim.get("real_time_factor"),
        "bad_commands": sim.get("bad_commands"),
        "registry_rejected": reg.get("rejected"),
        "alerts_unacked": {k: a.get("alerts_unacked") for k, a in agents.items()},
        "agent_sensor_wait_timeouts": {k: a.get("sensor_wait_timeouts") for k, a in agents.items()},
        "hazards_registered": len(load("hazards.json") or []),
    }


def recording_files(rrd: Path) -> list[Path]:
    """The recording's kept segments and its current file (services/viewer/segments.py)."""
    return [*finished_segments(rrd), *([rrd] if rrd.is_file() else [])]


def recording_growth(rrd: Path, sizes: list[tuple[float, float]]) -> dict | None:
    """Final size of every kept segment together, growth rate (least squares, MB per
    sim-minute; it stops growing once the retention deletes old segments), the size at the
    sim's 600 s (the issue's 10-minute mark) and the segments kept."""
    files = recording_files(rrd)
    if not files or len(sizes) < 2:
        return None
    t, mb = np.array(sizes).T
    at600 = [m for ts, m in sizes if ts >= 600.0]
    half = t >= t[-1] / 2
    return {
        "final_mb": round(sum(f.stat().st_size for f in files) / 1e6, 1),
        "files": len(files),
        "mb_per_sim_min": round(float(np.polyfit(t / 60.0, mb, 1)[0]), 2),
        "mb_per_sim_min_last_half": (
            round(float(np.polyfit(t[half] / 60.0, mb[half], 1)[0]), 2) if half.sum() >= 2 else None
        ),
        "mb_at_600_s": round(at600[0], 1) if at600 else None,
    }


def recording_retention(rrd: Path, segment_s: float) -> dict:
    """Every kept file's size against the viewer's retention (its default config: the
    supervisor passes only the segment length): at most ``segment_keep`` finished segments
    and ``segment_keep_mb`` MB of them."""
    cfg = ViewerConfig()
    segs = finished_segments(rrd)
    seg_mb = [round(f.stat().st_size / 1e6, 1) for f in segs]
    return {
        "segment_sim_s": segment_s,
        "segment_keep": cfg.segment_keep,
        "segment_keep_mb": cfg.segment_keep_mb,
        "segments_mb": seg_mb,
        "current_mb": round(rrd.stat().st_size / 1e6, 1) if rrd.is_file() else None,
        "within": (cfg.segment_keep == 0 or len(segs) <= cfg.segment_keep)
        and (cfg.segment_keep_mb == 0 or sum(seg_mb) <= cfg.segment_keep_mb),
    }


def db_retention(db: Path, end_t_s: float | None) -> dict:
    """What the registry's database holds at the end against ``retention_cleared_s``: its
    rows, and the cleared hazards in it that are older than the retention allows (its pass
    runs once a sim minute, so one minute more is allowed)."""
    import sqlite3

    keep_s = RegistryConfig().retention_cleared_s
    out: dict = {"retention_cleared_s": keep_s}
    if not db.is_file():
        return out
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        bodies = [json.loads(b) for (b,) in con.execute("SELECT body FROM hazards")]
        out["tracks"] = con.execute("SELECT COUNT(*) FROM tracks").fetchone()[0]
    except sqlite3.Error as exc:
        return {**out, "error": str(exc)}
    finally:
        con.close()
    cleared = [h for h in bodies if h.get("state") == "cleared"]
    out["hazards"] = len(bodies)
    out["cleared"] = len(cleared)
    if end_t_s is not None:
        late = [h for h in cleared if h.get("last_seen_t_s", 0.0) < end_t_s - keep_s - 60.0]
        out["cleared_beyond_retention"] = len(late)
        out["within"] = not late
    return out


def series_table(samples: list[tuple[float, float]], rows: int = 10) -> list[list[float]]:
    """(sim s, MB) at ``rows`` evenly spaced sim times, nearest sample: RSS over time, which
    tells a plateau (warm-up that stops) from a steady climb."""
    if not samples:
        return []
    t = np.array([p[0] for p in samples])
    want = np.linspace(t[0], t[-1], rows)
    idx = sorted({int(np.abs(t - w).argmin()) for w in want})
    return [[round(samples[i][0], 1), round(samples[i][1], 1)] for i in idx]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sim-minutes", type=float, default=30.0, help="run length in sim minutes")
    p.add_argument("--sim-hours", type=float, help="run length in sim hours (over --sim-minutes)")
    p.add_argument("--robots", type=int, default=2)
    p.add_argument("--out", required=True, help="run folder (soak.json is written there)")
    p.add_argument("--port", type=int, default=17480, help="router port on 127.0.0.1")
    p.add_argument("--sample-s", type=float, default=5.0, help="wall seconds between samples")
    p.add_argument("--no-viewer", action="store_true", help="run without the recorder")
    p.add_argument(
        "--segment-s", type=float, help="recording segment length in sim-s (default: the run's)"
    )
    a = p.parse_args(argv)
    # Started in the background by a shell, SIGINT arrives ignored: take it (and SIGTERM) as
    # the request to stop the run early, through the supervisor's clean stop.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    if a.sim_hours is not None:
        a.sim_minutes = 60.0 * a.sim_hours
    out = Path(a.out)
    cmd = [
        sys.executable,
        "-m",
        "deploy.supervisor",
        "--duration",
        str(a.sim_minutes * 60),
        "--robots",
        str(a.robots),
        "--out",
        str(out),
        "--no-progress",
        "--router-endpoint",
        f"tcp/127.0.0.1:{a.port}",
    ]
    if a.no_viewer:
        cmd.append("--no-viewer")
    if a.segment_s is not None:
        cmd += ["--recording-segment-s", f"{a.segment_s:g}"]
    # The machine's speed, measured before the run starts (its baseline, same session).
    machine_ref_ms = machine_reference_ms()
    env = dict(os.environ, PYTHONPATH=str(REPO), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    out.mkdir(parents=True, exist_ok=True)
    with open(out.parent / f"{out.name}.supervisor.out", "w") as log:
        sup = subprocess.Popen(
            cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
    samples: dict[str, list[tuple[float, float]]] = {}
    rrd_mb: list[tuple[float, float]] = []  # recording size against sim time (it grows linearly)
    cpu: dict[str, list[tuple[float, float]]] = {}  # name -> (sim time, cumulative CPU s)
    db_mb: list[tuple[float, float]] = []  # registry database + WAL against sim time
    loads: list[float] = []  # the machine's 1-minute load average at each sample
    wall0 = time.monotonic()
    try:
        while sup.poll() is None:
            try:
                st = json.loads((out / "status.json").read_text())
                t_sim, phase = float(st.get("sim_t_s", 0.0)), st.get("phase")
            except (OSError, ValueError):
                t_sim, phase = 0.0, None
            # Only while the sim runs: the report at the end (plots) is not a leak.
            running = phase == "running" and t_sim < a.sim_minutes * 60 - 1e-6
            if running:
                loads.append(os.getloadavg()[0])
            procs = [(pid, process_name(pid)) for pid in [sup.pid, *children_of(sup.pid)]]
            for pid, name in procs if running else []:
                mb = rss_mb(pid)
                if name is not None and mb is not None:
                    samples.setdefault(name, []).append((t_sim, mb))
                c = cpu_s(pid)
                if name is not None and c is not None:
                    cpu.setdefault(name, []).append((t_sim, c))
            db = [out / f"registry.sqlite{x}" for x in ("", "-wal")]
            if running and db[0].is_file():
                db_mb.append((t_sim, sum(f.stat().st_size for f in db if f.is_file()) / 1e6))
            rrds = recording_files(out / "recording.rrd")
            if running and rrds:
                rrd_mb.append((t_sim, sum(f.stat().st_size for f in rrds) / 1e6))
            with contextlib.suppress(subprocess.TimeoutExpired):
                sup.wait(a.sample_s)
    except KeyboardInterrupt:
        os.killpg(sup.pid, signal.SIGINT)
        sup.wait(120)
    wall_s = time.monotonic() - wall0
    ts = [t for s in samples.values() for t, _ in s]
    sim_end = max(ts) if ts else None
    report = {
        "command": " ".join(cmd[1:]),
        "supervisor_exit": sup.returncode,
        "wall_s": round(wall_s, 1),
        "processes": {
            name: {
                "samples": len(s),
                "rss_first_mb": round(s[0][1], 1),
                "rss_max_mb": round(max(m for _, m in s), 1),
                "rss_last_mb": round(s[-1][1], 1),
                "slope_mb_per_sim_min": (
                    None if (k := slope_mb_per_min(s)) is None else round(k, 3)
                ),
            }
            for name, s in sorted(samples.items())
        },
        "recording": recording_growth(out / "recording.rrd", rrd_mb),
        "cpu_per_sim_s": {name: cpu_per_sim_s(c) for name, c in sorted(cpu.items())},
        "recording_retention": recording_retention(
            out / "recording.rrd",
            ViewerConfig().segment_sim_s if a.segment_s is None else a.segment_s,
        ),
        "registry_db_mb": {
            "first": round(db_mb[0][1], 3) if db_mb else None,
            "last": round(db_mb[-1][1], 3) if db_mb else None,
            "max": round(max(m for _, m in db_mb), 3) if db_mb else None,
            "slope_mb_per_sim_min_last_half": (
                None if (k := slope_mb_per_min(db_mb)) is None else round(k, 4)
            ),
        },
        "registry_db_retention": db_retention(out / "registry.sqlite", sim_end),
        "machine_ref_ms": machine_ref_ms,
        "load_avg_1min": {
            "min": round(min(loads), 2) if loads else None,
            "mean": round(float(np.mean(loads)), 2) if loads else None,
            "max": round(max(loads), 2) if loads else None,
        },
        "sim_time_reached_s": round(sim_end, 1) if sim_end is not None else None,
        "rss_over_time": {name: series_table(s) for name, s in sorted(samples.items())},
        "sim_minutes_asked": a.sim_minutes,
        "error_lines": error_lines(out / "logs") if (out / "logs").is_dir() else {},
        "lost": lost(out),
        "series": {name: [[round(t, 1), round(m, 1)] for t, m in s] for name, s in samples.items()},
    }
    (out / "soak.json").write_text(json.dumps(report, indent=2))
    print(f"soak: {a.sim_minutes} sim-min asked, {wall_s / 60:.1f} wall-min, exit {sup.returncode}")
    for name, r in report["processes"].items():
        print(
            f"  {name:<16} RSS {r['rss_first_mb']:7.1f} -> {r['rss_last_mb']:7.1f} MB "
            f"(max {r['rss_max_mb']:.1f}); slope {r['slope_mb_per_sim_min']} MB/sim-min"
        )
    rec = report["recording"]
    if rec:
        print(
            f"  recording: {rec['final_mb']} MB, {rec['mb_per_sim_min']} MB/sim-min, "
            f"{rec['mb_at_600_s']} MB at sim 600 s"
        )
    for name, r in report["cpu_per_sim_s"].items():
        if r:
            print(
                f"  {name:<16} CPU/sim-s {r['basis']}: {r['first']} -> {r['last']} "
                f"(ratio {r['last_over_first']})"
            )
    print(f"  recording retention: {json.dumps(report['recording_retention'])}")
    print(f"  registry db MB: {report['registry_db_mb']}")
    print(f"  registry db retention: {json.dumps(report['registry_db_retention'])}")
    print(
        f"  machine_ref_ms {machine_ref_ms}; load average (1 min) {report['load_avg_1min']}; "
        f"sim time reached {report['sim_time_reached_s']} s"
    )
    for name, rows in report["rss_over_time"].items():
        print(f"  {name:<16} RSS over sim time: " + ", ".join(f"{t:g}s {m}" for t, m in rows))
    print(f"  error lines: {sum(len(v) for v in report['error_lines'].values())}")
    print(f"  lost: {json.dumps(report['lost'])}")
    return 0 if sup.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
