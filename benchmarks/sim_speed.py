"""Whole-system speed: real-time factor of a full nao-home run (sim + agents + registry +
viewer, through the supervisor and its secured router) per robot count and camera resolution,
camera at 10 Hz.

Each configuration is one ``python -m deploy.supervisor`` run in a fresh folder; the RTF is the
sim's own (``sim_stats.json`` ``real_time_factor``: sim seconds over the wall time of the tick
loop, start-up excluded). While it runs, /proc is polled (Linux) for each service's CPU time
over the tick loop, so a record also says where the machine's cores went. ``--realtime`` adds
a realtime-paced run per configuration and reports its tick start jitter. ``--engine`` adds
the Simulation alone in this process (no Zenoh, scripted commands): the sim's own cost.
``--inproc`` adds the sim and agent services in this process on an in-memory bus
(benchmarks/sim_inproc.py): CPU per component without the other processes of a loaded machine,
and a digest of truth and commands for checking that an optimisation changed no result.

    PYTHONPATH=. python benchmarks/sim_speed.py [--robots 1 2 4 8] [--resolution 160x120 320x240]
        [--duration 20] [--scenario scenarios/big_home.toml] [--realtime] [--engine]
        [--json out/sim_speed.json]

Numbers from a machine shared with other work are upper bounds of the cost: the JSON records
the load average before each run, and ``machine_ref_ms_before``, the thread CPU time of a fixed
workload (machine_reference_ms): instances of this machine kind differ by 10-20 % and more.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.sim.config import SimConfig  # noqa: E402
from services.sim.output import summary_ms  # noqa: E402
from shared.net import free_port  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402

BIG_HOME = REPO / "scenarios" / "big_home.toml"
FLEET_HOME = REPO / "scenarios" / "fleet_32.toml"  # benchmarks/fleet_scenario.py
SERVICE_RE = re.compile(r"-m (services\.\w+)(?: --robot-id (\S+))?")


def parse_resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WxH like 320x240") from None
    return w, h


class CpuSampler:
    """Polls /proc for the CPU seconds of every process whose command line mentions ``marker``
    (the run folder), keeping the values at the window's start (the sim's log says all agents
    are alive) and at its end (the last poll before the sim exits)."""

    def __init__(self, marker: str, sim_log: Path, period_s: float = 0.5):
        self.marker, self.sim_log, self.period_s = marker, sim_log, period_s
        self.start: dict[str, float] | None = None
        self.end: dict[str, float] = {}
        # Resident memory (MB) per service over the window: first, last and largest sample.
        self.rss_first: dict[str, float] = {}
        self.rss_last: dict[str, float] = {}
        self.rss_max: dict[str, float] = {}
        self._page_mb = (os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096) / 1e6
        self.t_start = self.t_end = 0.0
        self._stop = threading.Event()
        self._hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.available = Path("/proc/self/stat").exists()

    def __enter__(self) -> CpuSampler:
        if self.available:
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self.available:
            self._thread.join(5)

    def _snapshot(self) -> dict[str, float]:
        """CPU seconds per service now."""
        return self._sample()[0]

    def _sample(self) -> tuple[dict[str, float], dict[str, float]]:
        """(CPU s, RSS MB) per service."""
        procs: dict[str, tuple[str, str, float, float]] = {}  # pid -> (ppid, cmd, CPU s, MB)
        for pid in os.listdir("/proc"):
            if not pid.isdigit():
                continue
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
                stat = Path(f"/proc/{pid}/stat").read_text()
            except (OSError, UnicodeDecodeError):
                continue
            f = stat[stat.rindex(")") + 2 :].split()
            rss_mb = int(f[21]) * self._page_mb  # field 24 of stat: resident pages
            procs[pid] = (f[1], cmd, (int(f[11]) + int(f[12])) / self._hz, rss_mb)
        names = {pid: self._name(cmd) for pid, (_, cmd, _, _) in procs.items()}
        out: dict[str, float] = {}
        rss: dict[str, float] = {}
        for pid, (ppid, _, cpu, mb) in procs.items():
            # A service's helper processes (the sim's render helpers) count as the service.
            name = names[pid] or names.get(ppid)
            if name:
                out[name] = out.get(name, 0.0) + cpu
                rss[name] = rss.get(name, 0.0) + mb
        return out, rss

    def _name(self, cmd: str) -> str | None:
        if self.marker not in cmd:
            return None
        m = SERVICE_RE.search(cmd)
        if m is not None:
            return m.group(1).split(".", 1)[1] + (f":{m.group(2)}" if m.group(2) else "")
        if "-m deploy.supervisor" in cmd:
            return "supervisor"  # the Zenoh router runs inside it: every sample crosses it
        if "-m deploy.router" in cmd:
            return "router"
        return None

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            snap, rss = self._sample()
            if self.start is None:
                try:
                    ready = "all agents alive" in self.sim_log.read_text()
                except OSError:
                    ready = False
                if ready and "sim" in snap:
                    self.start, self.t_start = snap, time.monotonic()
                    self.rss_first = dict(rss)
            elif "sim" in snap:
                self.rss_last = dict(rss)
                for k, v in rss.items():
                    self.rss_max[k] = max(v, self.rss_max.get(k, 0.0))

                # CPU times only grow: keep a service whose /proc read failed this time.
                self.end = {k: max(v, snap.get(k, 0.0)) for k, v in self.end.items()} | {
                    k: v for k, v in snap.items() if v > self.end.get(k, -1.0)
                }
                self.t_end = time.monotonic()

    def memory_mb(self) -> dict[str, dict[str, float]]:
        """Per service: resident MB when the window opened, at its end, and the largest."""
        return {
            k: {
                "first": round(self.rss_first.get(k, 0.0), 1),
                "last": round(self.rss_last.get(k, 0.0), 1),
                "max": round(v, 1),
            }
            for k, v in sorted(self.rss_max.items())
        }

    def cores(self) -> dict[str, float]:
        """Cores used per service over the window (CPU seconds / wall seconds)."""
        if self.start is None or not self.end or self.t_end <= self.t_start:
            return {}
        wall = self.t_end - self.t_start
        return {
            k: round((v - self.start.get(k, 0.0)) / wall, 3) for k, v in sorted(self.end.items())
        }


def machine_reference_ms(repeats: int = 9) -> float:
    """Thread CPU milliseconds of a fixed single-threaded workload shaped like the system's
    (ORB features on a textured 320x240 image, a little linear algebra, Python loops over
    small records), median of ``repeats``: the same code takes 10-20 % longer on some
    instances of this machine kind than on others, and a record says which kind it got."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 256, (240, 320), dtype=np.uint8), (5, 5), 1.5)
    orb = cv2.ORB_create(nfeatures=150)
    a = rng.standard_normal((60, 60))
    times = []
    for _ in range(repeats + 1):  # the first one warms caches and OpenCV up: not counted
        t0 = time.thread_time()
        for _ in range(8):
            orb.detectAndCompute(img, None)
        for _ in range(40):
            a = np.linalg.inv(a @ a.T + 60 * np.eye(60))
        rows = [{"x": i * 0.1, "y": -i * 0.2} for i in range(20000)]
        sum(r["x"] * r["y"] for r in rows)
        times.append((time.thread_time() - t0) * 1e3)
    return round(float(np.median(times[1:])), 2)


def _load_avg() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def system_run(
    robots: int,
    res: tuple[int, int],
    duration_s: float,
    scenario: Path,
    realtime: bool,
    keep: Path | None,
) -> dict:
    """One supervisor run; returns its record."""
    w, h = res
    load = _load_avg()
    ref_ms = machine_reference_ms()
    with tempfile.TemporaryDirectory(prefix="nao-speed-") as tmp:
        out = (
            (keep / f"r{robots}_{w}x{h}_{'rt' if realtime else 'ls'}")
            if keep
            else Path(tmp) / "run"
        )
        argv = [
            sys.executable,
            "-m",
            "deploy.supervisor",
            "--robots",
            str(robots),
            "--resolution",
            f"{w}x{h}",
            "--duration",
            str(duration_s),
            "--out",
            str(out),
            "--scenario",
            str(scenario),
            "--router-endpoint",
            f"tcp/127.0.0.1:{free_port()}",
            "--no-progress",
        ]
        if realtime:
            argv.append("--realtime")
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        t0 = time.monotonic()
        with CpuSampler(str(out), out / "logs" / "sim.log") as cpu:
            proc = subprocess.run(
                argv,
                cwd=REPO,
                env=env,
                capture_output=True,
                text=True,
                timeout=max(600.0, 60 * duration_s),
            )
        run_wall = time.monotonic() - t0
        stats_path = out / "sim_stats.json"
        if not stats_path.is_file():
            raise RuntimeError(
                f"supervisor exited {proc.returncode} without sim_stats.json:\n"
                f"{proc.stdout[-1500:]}\n{proc.stderr[-1500:]}"
            )
        st = json.loads(stats_path.read_text())
        agents = [json.loads(p.read_text()) for p in sorted(out.glob("agent_*_stats.json"))]
    sim_s = st["sim_time_s"]
    cores = cpu.cores()
    frames = st.get("camera_frames", st["render_ms"]["n"])  # render_ms: the sim's own renders
    rec = {
        "robots": robots,
        "resolution": f"{w}x{h}",
        "mode": st["mode"],
        "rtf": st["real_time_factor"],
        "sim_s": sim_s,
        "wall_s": st["wall_time_s"],
        "run_wall_s": round(run_wall, 2),
        "supervisor_exit": proc.returncode,
        "load_avg_1m_before": load,
        "machine_ref_ms_before": ref_ms,
        "camera_hz": round(frames / max(robots * sim_s, 1e-9), 2),
        "lockstep_timeouts": st["lockstep_timeouts"],
        "agent_sensor_wait_timeouts": sum(a.get("sensor_wait_timeouts", 0) for a in agents),
        "step_ms": st["step_ms"],
        "render_ms": st["render_ms"],
        "tick_ms": st["tick_ms"],
        "publish_ms": st.get("publish_ms"),
        "wait_ms": st.get("wait_ms"),
        "tick_start_error_ms": st.get("tick_start_error_ms"),
        "realtime_overruns": st.get("realtime_overruns"),
        "realtime_slip_s": st.get("realtime_slip_s"),
        "cores": cores,
        "cores_total": round(sum(cores.values()), 3) if cores else None,
    }
    rec["memory_mb"] = cpu.memory_mb()
    if cores and rec["rtf"] > 0:
        # CPU milliseconds each service spends per simulated second.
        rec["cpu_ms_per_sim_s"] = {k: round(1e3 * v / rec["rtf"], 1) for k, v in cores.items()}
        agents = [v for k, v in rec["cpu_ms_per_sim_s"].items() if k.startswith("robot_agent")]
        if agents:
            rec["agent_cpu_ms_per_robot_per_sim_s"] = round(sum(agents) / len(agents), 1)
    return rec


def engine_run(robots: int, res: tuple[int, int], duration_s: float, scenario: Path) -> dict:
    """The Simulation alone, scripted commands, encoding included (what the sim process pays
    per tick without Zenoh)."""
    from services.sim.engine import Simulation
    from shared.messages import MotionCommand

    sc = load_scenario(scenario)
    w, h = res
    cfg = SimConfig(width_px=w, height_px=h, render_helpers=0)  # the sim alone, one process
    sim = Simulation(sc, [r.id for r in sc.robots[:robots]], cfg, seed=1)
    n = round(duration_s / cfg.dt_s)
    c0, t0 = time.process_time(), time.perf_counter()
    for k in range(n):
        for rs in sim.sense().robots.values():
            for m in (rs.imu, rs.odometry, rs.truth, rs.sonar):
                if m is not None:
                    m.encode()
            if rs.camera is not None:
                rs.camera.encode()
        for rid in sim.ids:
            sim.apply(
                rid,
                MotionCommand(
                    rid,
                    k,
                    "Forwards",
                    vx_mps=0.15,
                    wz_radps=0.4 if (k // 40) % 2 else 0.0,
                    head_pitch_rad=0.2,
                ),
            )
        sim.advance()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim.close()
    return {
        "robots": robots,
        "resolution": f"{w}x{h}",
        "mode": "engine",
        "sim_s": n * cfg.dt_s,
        "wall_s": round(wall, 3),
        "rtf": round(n * cfg.dt_s / wall, 2),
        "cpu_ms_per_tick": round(1e3 * cpu / n, 3),
        "load_avg_1m_before": _load_avg(),
        "step_ms": summary_ms(sim.step_ms),
        "render_ms": summary_ms(sim.render_ms),
    }


def _fmt(v: float | None, spec: str = ".1f") -> str:
    return "-" if v is None else format(v, spec)


def print_table(rows: list[dict]) -> None:
    print(
        f"{'robots':>6} {'res':>8} {'mode':>8} {'RTF':>6} {'wall s':>7} {'step':>6} {'render':>7} "
        f"{'publish':>7} {'wait':>6} {'t/outs':>6} {'cam Hz':>6} {'jit p50/p99/max ms':>19} {'cores':>5} {'load':>5} {'ref ms':>6}"
    )
    for r in rows:
        j = r.get("tick_start_error_ms")
        jit = f"{j['p50']:.1f}/{j['p99']:.1f}/{j['max']:.0f}" if j else "-"
        print(
            f"{r['robots']:>6} {r['resolution']:>8} {r['mode']:>8} {r['rtf']:>6.2f} {r['wall_s']:>7.1f} "
            f"{r['step_ms']['mean']:>6.2f} {r['render_ms']['mean']:>7.2f} "
            f"{_fmt((r.get('publish_ms') or {}).get('mean'), '.2f'):>7} {_fmt((r.get('wait_ms') or {}).get('mean')):>6} "
            f"{r.get('lockstep_timeouts', 0):>6} {_fmt(r.get('camera_hz')):>6} {jit:>19} "
            f"{_fmt(r.get('cores_total'), '.2f'):>5} {_fmt(r.get('load_avg_1m_before'), '.1f'):>5} "
            f"{_fmt(r.get('machine_ref_ms_before')):>6}"
        )
    for r in rows:
        if r.get("cpu_ms_per_sim_s"):
            parts = ", ".join(f"{k} {v:.0f}" for k, v in r["cpu_ms_per_sim_s"].items())
            print(
                f"  cpu ms per sim s, {r['robots']} robots {r['resolution']} {r['mode']}: {parts}"
            )
    print_scaling(rows)


def scaling_row(r: dict) -> dict:
    """The scaling curve's columns of one record: CPU ms per sim second (the agents' per
    robot), the router's traffic and the largest resident memory per kind of process."""
    cpu = r.get("cpu_ms_per_sim_s") or {}
    mem = r.get("memory_mb") or {}
    agents_mb = [v["max"] for k, v in mem.items() if k.startswith("robot_agent")]
    n = r["robots"]
    return {
        "robots": n,
        "resolution": r["resolution"],
        "rtf": r["rtf"],
        "agent_ms": r.get("agent_cpu_ms_per_robot_per_sim_s"),
        "sim_ms": cpu.get("sim"),
        "sim_ms_per_robot": None if cpu.get("sim") is None else round(cpu["sim"] / n, 1),
        "viewer_ms": cpu.get("viewer"),
        "registry_ms": cpu.get("hazard_registry"),
        "router_ms": cpu.get("supervisor"),
        "agent_mb_max": max(agents_mb) if agents_mb else None,
        "sim_mb_max": (mem.get("sim") or {}).get("max"),
        "viewer_mb_max": (mem.get("viewer") or {}).get("max"),
        "router_mb_max": (mem.get("supervisor") or {}).get("max"),
    }


def print_scaling(rows: list[dict]) -> None:
    """CPU per robot by service, router traffic and memory, per configuration."""
    rows = [scaling_row(r) for r in rows if r["mode"] == "lockstep" and r.get("cpu_ms_per_sim_s")]
    if not rows:
        return
    print(
        f"{'robots':>6} {'res':>8} {'RTF':>6} | CPU ms per sim s: {'agent/robot':>11} "
        f"{'sim':>6} {'sim/robot':>9} {'viewer':>6} {'router':>6} | max MB: {'agent':>5} {'sim':>5} {'viewer':>6} {'router':>6}"
    )
    for c in rows:
        print(
            f"{c['robots']:>6} {c['resolution']:>8} {c['rtf']:>6.2f} | {'':17} "
            f"{_fmt(c['agent_ms']):>11} {_fmt(c['sim_ms']):>6} {_fmt(c['sim_ms_per_robot']):>9} "
            f"{_fmt(c['viewer_ms']):>6} {_fmt(c['router_ms']):>6} | "
            f"{'':7} {_fmt(c['agent_mb_max'], '.0f'):>5} {_fmt(c['sim_mb_max'], '.0f'):>5} "
            f"{_fmt(c['viewer_mb_max'], '.0f'):>6} {_fmt(c['router_mb_max'], '.0f'):>6}"
        )


def plot(rows: list[dict], path: Path, title: str) -> bool:
    """RTF and CPU per robot per sim second against the robot count, one line per
    resolution; False when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    rows = [scaling_row(r) for r in rows if r["mode"] == "lockstep" and r.get("cpu_ms_per_sim_s")]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for res in sorted({c["resolution"] for c in rows}):
        sel = sorted((c for c in rows if c["resolution"] == res), key=lambda c: c["robots"])
        n = [c["robots"] for c in sel]
        a.plot(n, [c["rtf"] for c in sel], "o-", label=res)
        b.plot(n, [c["agent_ms"] for c in sel], "o-", label=f"agent, {res}")
        b.plot(n, [c["sim_ms_per_robot"] for c in sel], "s--", label=f"sim / robot, {res}")
    a.axhline(1.0, color="grey", lw=0.8)
    a.set(xscale="log", yscale="log", xlabel="robots", ylabel="real-time factor")
    b.set(xscale="log", xlabel="robots", ylabel="CPU ms per robot per sim second")
    for ax in (a, b):
        ax.set_xticks(sorted({c["robots"] for c in rows}))
        ax.get_xaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _repo_relative(path) -> str:
    """A scenario path as recorded: relative to the repository when inside it (a record
    must not name the machine it was made on)."""
    p = Path(path).resolve()
    return str(p.relative_to(REPO)) if p.is_relative_to(REPO) else str(path)


def _write(path: Path, args: argparse.Namespace, rows: list[dict], failed: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "python": sys.version.split()[0],
        "cpus": os.cpu_count(),
        "duration_s": args.duration,
        "scenario": _repo_relative(args.scenario),
        "records": rows,
        "failed": failed,
    }
    path.write_text(json.dumps(doc, indent=1))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--robots", type=int, nargs="+", action="extend", help="robot counts (default 1 2 4 8)"
    )
    p.add_argument(
        "--resolution",
        type=parse_resolution,
        nargs="+",
        action="extend",
        help="camera WxH (default 160x120 320x240)",
    )
    p.add_argument(
        "--duration", type=float, default=20.0, help="sim seconds per run (default %(default)s)"
    )
    p.add_argument(
        "--scenario", type=Path, default=BIG_HOME, help="scenario with enough robot starts"
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="also run each configuration paced to the wall clock",
    )
    p.add_argument(
        "--engine", action="store_true", help="also time the Simulation alone in this process"
    )
    p.add_argument(
        "--inproc",
        action="store_true",
        help="also run the sim and agent services in this process without Zenoh "
        "(benchmarks/sim_inproc.py: CPU per component, a digest of the results)",
    )
    p.add_argument(
        "--inproc-max-robots",
        type=int,
        default=8,
        help="--inproc only up to this many robots (default %(default)s: it is one process)",
    )
    p.add_argument(
        "--keep", type=Path, default=None, help="keep the run folders under this directory"
    )
    p.add_argument(
        "--json", type=Path, default=Path("out/sim_speed.json"), help="write the records here"
    )
    p.add_argument("--plot", type=Path, default=None, help="write the scaling curve PNG here")
    args = p.parse_args(argv)
    robot_counts = args.robots or [1, 2, 4, 8]
    resolutions = args.resolution or [(160, 120), (320, 240)]
    if args.scenario == BIG_HOME and max(robot_counts) > len(load_scenario(BIG_HOME).robots):
        args.scenario = FLEET_HOME  # the big home has 8 starts; the fleet apartment 32
    args.scenario = args.scenario.resolve()
    starts = len(load_scenario(args.scenario).robots)
    if max(robot_counts) > starts or min(robot_counts) < 1:
        p.error(f"--robots: {args.scenario} has {starts} robot starts")
    if args.duration <= 0:
        p.error("--duration must be > 0")
    rows: list[dict] = []
    failed: list[dict] = []
    for res in resolutions:
        for n in robot_counts:
            modes = [False, True] if args.realtime else [False]
            for rt in modes:
                try:
                    rows.append(system_run(n, res, args.duration, args.scenario, rt, args.keep))
                except (RuntimeError, subprocess.TimeoutExpired) as exc:
                    # One configuration that did not run (a start-up timeout on a loaded
                    # machine) is reported, and the others still are.
                    failed.append(
                        {"robots": n, "resolution": f"{res[0]}x{res[1]}", "error": str(exc)[-800:]}
                    )
                    print(f"... {n} robots {res[0]}x{res[1]}: FAILED {str(exc)[:300]}", flush=True)
                    continue
                r = rows[-1]
                print(
                    f"... {n} robots {r['resolution']} {r['mode']}: rtf {r['rtf']:.2f}", flush=True
                )
                _write(args.json, args, rows, failed)  # what ran so far, if a later one hangs
            if args.engine:
                rows.append(engine_run(n, res, args.duration, args.scenario))
            if args.inproc and n <= args.inproc_max_robots:
                from benchmarks import sim_inproc

                with tempfile.TemporaryDirectory(prefix="nao-inproc-") as tmp:
                    rows.append(
                        sim_inproc.run(n, res, args.duration, args.scenario, out_dir=Path(tmp))
                    )
    system = [r for r in rows if r["mode"] not in ("engine", "inproc")]
    print_table(system)
    for r in rows:
        if r["mode"] == "inproc":
            parts = ", ".join(f"{k} {v:.0f}" for k, v in r["cpu_ms_per_sim_s"].items())
            print(
                f"  in process (no Zenoh), {r['robots']} robots {r['resolution']}: rtf {r['rtf']:.2f}, "
                f"cpu ms per sim s: {parts}; digest {r['digest']}; messages per sim s "
                f"{r.get('bus_msgs_per_sim_s')} published, {r.get('bus_deliveries_per_sim_s')} "
                f"delivered, {r['bus_kb_per_sim_s']} kB"
            )
        if r["mode"] == "engine":
            print(
                f"  engine only, {r['robots']} robots {r['resolution']}: rtf {r['rtf']:.1f}, "
                f"{r['cpu_ms_per_tick']:.2f} CPU ms/tick, render {r['render_ms']['mean']:.2f} ms"
            )
    _write(args.json, args, rows, failed)
    print(f"wrote {args.json}")
    if args.plot:
        refs = [r["machine_ref_ms_before"] for r in system if r.get("machine_ref_ms_before")]
        loads = [r["load_avg_1m_before"] for r in system if r.get("load_avg_1m_before")]
        title = (
            f"{args.scenario.name}, lockstep, camera 10 Hz, {args.duration:.0f} sim-s per run; "
            f"machine_ref_ms {min(refs, default=0):.0f}-{max(refs, default=0):.0f}, "
            f"load average {min(loads, default=0):.1f}-{max(loads, default=0):.1f}"
        )
        if plot(rows, args.plot, title):
            print(f"wrote {args.plot}")
        else:
            print("matplotlib is not installed: no plot")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
