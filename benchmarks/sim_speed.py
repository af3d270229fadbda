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
        procs: dict[str, tuple[str, str, float]] = {}  # pid -> (parent pid, command, CPU s)
        for pid in os.listdir("/proc"):
            if not pid.isdigit():
                continue
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
                stat = Path(f"/proc/{pid}/stat").read_text()
            except (OSError, UnicodeDecodeError):
                continue
            f = stat[stat.rindex(")") + 2 :].split()
            procs[pid] = (f[1], cmd, (int(f[11]) + int(f[12])) / self._hz)
        names = {pid: self._name(cmd) for pid, (_, cmd, _) in procs.items()}
        out: dict[str, float] = {}
        for pid, (ppid, _, cpu) in procs.items():
            # A service's helper processes (the sim's render helpers) count as the service.
            name = names[pid] or names.get(ppid)
            if name:
                out[name] = out.get(name, 0.0) + cpu
        return out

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
            snap = self._snapshot()
            if self.start is None:
                try:
                    ready = "all agents alive" in self.sim_log.read_text()
                except OSError:
                    ready = False
                if ready and "sim" in snap:
                    self.start, self.t_start = snap, time.monotonic()
            elif "sim" in snap:
                # CPU times only grow: keep a service whose /proc read failed this time.
                self.end = {k: max(v, snap.get(k, 0.0)) for k, v in self.end.items()} | {
                    k: v for k, v in snap.items() if v > self.end.get(k, -1.0)
                }
                self.t_end = time.monotonic()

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
    if cores and rec["rtf"] > 0:
        # CPU milliseconds each service spends per simulated second.
        rec["cpu_ms_per_sim_s"] = {k: round(1e3 * v / rec["rtf"], 1) for k, v in cores.items()}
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
        "--keep", type=Path, default=None, help="keep the run folders under this directory"
    )
    p.add_argument(
        "--json", type=Path, default=Path("out/sim_speed.json"), help="write the records here"
    )
    args = p.parse_args(argv)
    robot_counts = args.robots or [1, 2, 4, 8]
    resolutions = args.resolution or [(160, 120), (320, 240)]
    args.scenario = args.scenario.resolve()
    starts = len(load_scenario(args.scenario).robots)
    if max(robot_counts) > starts or min(robot_counts) < 1:
        p.error(f"--robots: {args.scenario} has {starts} robot starts")
    if args.duration <= 0:
        p.error("--duration must be > 0")
    rows: list[dict] = []
    for res in resolutions:
        for n in robot_counts:
            modes = [False, True] if args.realtime else [False]
            for rt in modes:
                rows.append(system_run(n, res, args.duration, args.scenario, rt, args.keep))
                r = rows[-1]
                print(
                    f"... {n} robots {r['resolution']} {r['mode']}: rtf {r['rtf']:.2f}", flush=True
                )
            if args.engine:
                rows.append(engine_run(n, res, args.duration, args.scenario))
            if args.inproc:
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
                f"cpu ms per sim s: {parts}; digest {r['digest']}"
            )
        if r["mode"] == "engine":
            print(
                f"  engine only, {r['robots']} robots {r['resolution']}: rtf {r['rtf']:.1f}, "
                f"{r['cpu_ms_per_tick']:.2f} CPU ms/tick, render {r['render_ms']['mean']:.2f} ms"
            )
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(
        json.dumps(
            {
                "python": sys.version.split()[0],
                "cpus": os.cpu_count(),
                "duration_s": args.duration,
                "scenario": str(args.scenario),
                "records": rows,
            },
            indent=1,
        )
    )
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
