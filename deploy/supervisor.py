"""The process supervisor: ``python -m deploy.supervisor`` / ``nao-home run``.

It opens the Zenoh router, writes the run folder (each agent's plan, the scenario), starts
the services as real subprocesses in their own process groups in order — registry, team
map, viewer, agents, sim — waiting for each one's liveliness token (never a sleep), restarts a service
that crashes (with backoff, up to a limit), shows progress from the sim clock, and on the
sim's end, Ctrl-C or SIGTERM stops everything in order and writes metrics and the report.

Every second it writes ``status.json`` (see :mod:`deploy.status`): a service whose process
lives but whose liveliness token is gone is reported as frozen. After the stop it removes the
Zenoh shared-memory files its children left behind. With ``--router-process`` the router is a
child process too (restarted like any other service) and the supervisor is one of its clients.
With ``--tls`` the router listens on ``tls/`` only and every client trusts the run's local CA
(made per run under ``<run>/secrets/tls``, or reused from ``--tls-dir``; see :mod:`deploy.tls`).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path

import zenoh

from deploy import status as health
from deploy.logs import RotatingLog, pipe_into
from deploy.router import ROUTER_SERVICE, open_router
from deploy.security import make_run_security
from deploy.tls import TlsError, TlsFiles, hosts_for, make_ca, tls_endpoint
from services.sim.realism import PROFILES, Realism, calibration, for_scenario, start_is_rough
from services.viewer.config import COMPACT_S_PER_MB
from shared import keys
from shared.codec import DecodeError, check
from shared.config import DEFAULT_ROUTER_ENDPOINT, ZenohConfig
from shared.messages import ClockTick
from shared.scenario import (
    DEFAULT_SCENARIO,
    REPO_ROOT,
    Plan,
    Scenario,
    ScenarioError,
    load_scenario,
)
from shared.session import open_session


@dataclass(frozen=True)
class SupervisorConfig:
    # Sim seconds to run; 0 runs until SIGINT or SIGTERM (a clean stop, then the report).
    duration_s: float = 120.0
    # Robots to start (the first N of the scenario's robot starts).
    robots: int = 2
    scenario: str = str(DEFAULT_SCENARIO)
    # Noise seed; None takes the scenario's own.
    seed: int | None = None
    # Realism profile of the sim (ideal, nao, harsh: services/sim/realism.py); None takes the
    # scenario's own (realism_profile), else ideal.
    realism: str | None = None
    # Run folder; None makes runs/<timestamp>.
    out: str | None = None
    realtime: bool = False
    # The router listens here only (loopback by default).
    router_endpoint: str = DEFAULT_ROUTER_ENDPOINT
    resolution: str = "320x240"
    # Seconds a service may take to announce its liveliness token.
    ready_timeout_s: float = 60.0
    # Restarts per service before the run is given up.
    max_restarts: int = 3
    # An agent that crashes past max_restarts is left dead and the run goes on with its
    # teammates (team benchmarks kill one on purpose), while at least one agent lives.
    lose_agents: bool = False
    # First restart delay; doubled each time.
    restart_backoff_s: float = 0.5
    # Seconds each service gets to exit after SIGTERM before SIGKILL.
    stop_timeout_s: float = 15.0
    viewer: bool = True
    # The read-only web page (services/web) on 127.0.0.1; its URL and token are printed.
    web: bool = True
    # Also write <run>/run.mcap (nao-home export mcap) once the run is over.
    mcap: bool = False
    # The team map service (merged occupancy map on home/map, snapshots in <run>/team_map/).
    team_map: bool = True
    live: bool = False
    # Per-run credentials and default-deny access control on the router (off: --insecure).
    secure: bool = True
    progress: bool = True
    # Run the router as a child process (restarted on a crash) instead of in this process.
    router_process: bool = False
    # status.json is rewritten this often (wall seconds).
    status_period_s: float = 1.0
    # TLS links (router on tls/ only, clients trust a local CA); needs secure.
    tls: bool = False
    # Folder with ca.pem, router.pem, router.key to reuse; None makes them per run.
    tls_dir: str | None = None
    # A service's log (logs/<name>.log) is rotated past this size to <name>.log.1 ... (the
    # supervisor writes every log itself, cut at line ends: deploy/logs.py).
    log_max_mb: float = 20.0
    # Rotated logs kept per service (the oldest deleted beyond): 5 x 20 MB at most each.
    log_keep: int = 5
    # The viewer cuts its recording every this many sim-seconds (recording.seg-NNNN.rrd, the
    # newest in recording.rrd; services/viewer/segments.py); 0: one file.
    recording_segment_s: float = 3600.0
    # Robot ids whose agents run on other machines: their plan and credentials are written
    # as for any agent, but they are not started here (the commands to run are printed); the
    # sim waits for their liveliness tokens like for any agent. Needs a router endpoint the
    # other machines can reach (not 127.0.0.1).
    remote_agents: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check(self.duration_s >= 0, "duration_s", "must be >= 0 (0: until stopped)")
        check(self.robots >= 1, "robots", "must be >= 1")
        check(self.max_restarts >= 0, "max_restarts", "must be >= 0")
        check(self.restart_backoff_s >= 0, "restart_backoff_s", "must be >= 0")
        check(self.status_period_s > 0, "status_period_s", "must be > 0")
        check(self.log_max_mb >= 0.002, "log_max_mb", "must be >= 0.002 (2 KB)")
        check(self.log_keep >= 1, "log_keep", "must be >= 1")
        check(
            self.recording_segment_s == 0 or self.recording_segment_s >= 10,
            "recording_segment_s",
            "must be 0 (one file) or >= 10",
        )
        check(not self.tls or self.secure, "tls", "TLS runs keep authentication on (no --insecure)")
        check(self.tls_dir is None or self.tls, "tls_dir", "only with tls")
        host = self.router_endpoint.partition("/")[2].rpartition(":")[0]
        check(
            not self.remote_agents or host not in ("127.0.0.1", "localhost", "[::1]"),
            "remote_agents",
            "agents on other machines need a router endpoint they can reach (--router-endpoint)",
        )
        scheme = self.router_endpoint.partition("/")[0]
        check(
            scheme in ("tcp", "tls") if self.tls else scheme != "tls",
            "router_endpoint",
            "--tls takes a tcp/ or tls/ endpoint" if self.tls else "a tls/ endpoint needs --tls",
        )


def agent_plan(sc: Scenario, rid: str, realism: Realism, seed: int, index: int) -> Plan:
    """What agent ``rid`` is given: the plan, and on its start entry what the robot's owner
    knows under the realism profile: its camera calibration file (true distortion plus a
    calibration error) and whether it was put down by hand. Never the sim's noise values."""
    plan = sc.plan(rid)
    k1, k2 = calibration(realism, seed, index)
    rough = start_is_rough(realism)
    if not (k1 or k2 or rough):
        return plan
    robots = [replace(r, start_rough=rough, camera_k1=k1, camera_k2=k2) for r in plan.robots]
    return replace(plan, robots=robots)


@dataclass
class Child:
    name: str
    argv: list[str]
    ready_key: str
    log_path: Path
    critical_exit_ok: bool = False  # the sim's exit 0 means "run complete"
    proc: subprocess.Popen | None = None
    restarts: int = 0
    log: RotatingLog | None = None  # kept over restarts
    log_thread: threading.Thread | None = None  # copies the child's output into log
    exit_codes: list[int] = field(default_factory=list)
    finished: bool = False  # exited 0 on its own: done, not to be restarted
    ever_ready: bool = False  # its token has been seen since the last (re)start
    restarting: bool = False  # crashed, waiting for its backoff or its token
    state: str = "starting"  # last state written to status.json
    stopped: bool = False  # stopped by the supervisor at the end of the run

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None


class Liveliness:
    """Tracks liveliness tokens (alive keys) seen on the router."""

    def __init__(self, session: zenoh.Session):
        self._alive: set[str] = set()
        self._cond = threading.Condition()
        self._subs = [
            session.liveliness().declare_subscriber(k, self._on, history=True)
            for k in (keys.service_alive_all(), keys.alive_all())
        ]

    def _on(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(key)
            else:
                self._alive.discard(key)
            self._cond.notify_all()

    def wait(self, key: str, timeout_s: float, proc: subprocess.Popen | None = None) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while key not in self._alive:
                left = deadline - time.monotonic()
                if left <= 0 or (proc is not None and proc.poll() is not None):
                    return False
                self._cond.wait(min(left, 0.2))
            return True

    def wait_gone(self, wanted: list[str], timeout_s: float) -> list[str]:
        """Wait until none of ``wanted`` is alive (or ``timeout_s``); returns those still up."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                left = [k for k in wanted if k in self._alive]
                wait = deadline - time.monotonic()
                if not left or wait <= 0:
                    return left
                self._cond.wait(min(wait, 0.2))

    def is_alive(self, key: str) -> bool:
        with self._cond:
            return key in self._alive

    def snapshot(self) -> set[str]:
        with self._cond:
            return set(self._alive)


class Supervisor:
    def __init__(self, cfg: SupervisorConfig):
        self.cfg = cfg
        self.stop_event = threading.Event()
        self.children: list[Child] = []
        self.run_dir = (
            Path(cfg.out)
            if cfg.out
            else REPO_ROOT / "runs" / datetime.now().strftime("%Y%m%d-%H%M%S")
        )
        self.sim_t_s = 0.0
        self.sim_done = False
        self.events: list[str] = []
        self.stopping = False
        self.final_seen = False  # the sim's final tick was seen: services end on their own
        self.shm_files: set[str] = set()  # /dev/shm files the run's processes mapped
        self.lost: dict[str, float] = {}  # robot id -> sim time its agent was given up
        # The router's endpoint as clients dial it: tcp/H:P becomes tls/H:P in a TLS run.
        self.endpoint = tls_endpoint(cfg.router_endpoint) if cfg.tls else cfg.router_endpoint
        self.remote_commands: dict[str, str] = {}  # robot id -> what to run on its machine

    # --- setup ---------------------------------------------------------------------------
    def _remote_command(self, rid: str, zargs: list[str]) -> str:
        """The command line for an agent on another machine, with the files it names (copy
        them there first: its plan, its credentials and, with TLS, the CA they point to)."""
        files = [self.run_dir / f"plan_{rid}.toml"]
        argv = ["python", "-m", "services.robot_agent", "--robot-id", rid]
        argv += ["--plan", f"plan_{rid}.toml", "--out-dir", "."]
        for i, a in enumerate(zargs):
            if i and zargs[i - 1] == "--zenoh-config":
                files.append(Path(a))
                a = Path(a).name
            argv.append(a)
        if self.tls is not None:
            files.append(Path(self.tls.ca_cert))
        return " ".join(argv) + "   # needs " + ", ".join(str(f) for f in files)

    def prepare(self):
        scenario = load_scenario(self.cfg.scenario)
        if self.cfg.robots > len(scenario.robots):
            raise ScenarioError(
                self.cfg.scenario,
                "robots",
                f"{self.cfg.robots} robots asked for, the scenario has {len(scenario.robots)} starts",
            )
        realism = for_scenario(scenario, self.cfg.realism, self.cfg.scenario)
        self.scenario = scenario
        self.robot_ids = [r.id for r in scenario.robots[: self.cfg.robots]]
        unknown = sorted(set(self.cfg.remote_agents) - set(self.robot_ids))
        if unknown:
            raise ScenarioError(
                self.cfg.scenario, "remote_agents", f"{unknown} are not among {self.robot_ids}"
            )
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "logs").mkdir(exist_ok=True)
        (self.run_dir / "scenario.toml").write_text(scenario.to_toml())
        seed = self.cfg.seed if self.cfg.seed is not None else scenario.seed
        for i, rid in enumerate(self.robot_ids):
            (self.run_dir / f"plan_{rid}.toml").write_text(
                agent_plan(scenario, rid, realism, seed, i).to_toml()
            )
        self.security = None
        self.tls = None
        if self.cfg.tls:
            self.tls = (
                TlsFiles.in_dir(self.cfg.tls_dir)
                if self.cfg.tls_dir
                else make_ca(
                    self.run_dir / "secrets" / "tls", hosts_for(self.endpoint), keep_ca_key=False
                )
            )
            self.tls.check_serves(self.endpoint)
        if self.cfg.secure:
            self.security = make_run_security(
                self.run_dir / "secrets", self.run_dir, self.robot_ids, self.endpoint, self.tls
            )

        def zargs_for(user: str) -> list[str]:
            z = ["--connect", self.endpoint]
            if self.security is not None:
                z += ["--zenoh-config", str(self.security.client_configs[user])]
            return z

        py = [sys.executable, "-m"]
        d = str(self.run_dir)
        if self.cfg.router_process:
            router_argv = py + ["deploy.router", "--listen", self.endpoint]
            if self.security is not None:
                router_argv += ["--config", str(self.security.router_config)]
            self.children.append(
                Child(
                    ROUTER_SERVICE,
                    router_argv,
                    keys.service_alive(ROUTER_SERVICE),
                    self.run_dir / "logs" / "router.log",
                )
            )
        self.children.append(
            Child(
                "hazard_registry",
                py
                + ["services.hazard_registry", "--out-dir", d]
                + ["--scenario", str(self.run_dir / "scenario.toml")]
                + zargs_for("hazard_registry"),
                keys.service_alive("hazard_registry"),
                self.run_dir / "logs" / "hazard_registry.log",
            )
        )
        if self.cfg.team_map:
            self.children.append(
                Child(
                    "team_map",
                    py + ["services.team_map", "--out-dir", d] + zargs_for("team_map"),
                    keys.service_alive("team_map"),
                    self.run_dir / "logs" / "team_map.log",
                )
            )
        if self.cfg.viewer:
            viewer_argv = (
                py
                + [
                    "services.viewer",
                    "--out",
                    str(self.run_dir / "recording.rrd"),
                    "--scenario",
                    str(self.run_dir / "scenario.toml"),
                    "--segment-s",
                    f"{self.cfg.recording_segment_s:g}",
                ]
                + zargs_for("viewer")
            )
            if self.cfg.live:
                viewer_argv.append("--live")
            self.children.append(
                Child(
                    "viewer",
                    viewer_argv,
                    keys.service_alive("viewer"),
                    self.run_dir / "logs" / "viewer.log",
                )
            )
        if self.cfg.web:
            self.children.append(self._web_child(zargs_for("web")))
        for rid in self.robot_ids:
            if rid in self.cfg.remote_agents:
                self.remote_commands[rid] = self._remote_command(rid, zargs_for(f"agent-{rid}"))
                continue
            self.children.append(
                Child(
                    f"agent-{rid}",
                    py
                    + [
                        "services.robot_agent",
                        "--robot-id",
                        rid,
                        "--plan",
                        str(self.run_dir / f"plan_{rid}.toml"),
                        "--out-dir",
                        d,
                    ]
                    + zargs_for(f"agent-{rid}"),
                    keys.alive(rid),
                    self.run_dir / "logs" / f"agent_{rid}.log",
                )
            )
        sim_argv = (
            py
            + [
                "services.sim",
                "--scenario",
                str(self.run_dir / "scenario.toml"),
                "--robots",
                str(self.cfg.robots),
                "--seed",
                str(seed),
                "--duration",
                str(self.cfg.duration_s),
                "--out-dir",
                d,
                "--resolution",
                self.cfg.resolution,
                "--realism",
                realism.name,
            ]
            + zargs_for("sim")
        )
        if self.cfg.realtime:
            sim_argv.append("--realtime")
        self.children.append(
            Child(
                "sim",
                sim_argv,
                keys.service_alive("sim"),
                self.run_dir / "logs" / "sim.log",
                critical_exit_ok=True,
            )
        )
        return scenario

    def _web_child(self, zargs: list[str]) -> Child:
        """The web page's service: draws the first robot's plan (the expected layout)."""
        argv = [sys.executable, "-m", "services.web", "--plan"]
        argv += [str(self.run_dir / f"plan_{self.robot_ids[0]}.toml")]
        argv += ["--url-file", str(self.run_dir / "secrets" / "web_url.txt"), *zargs]
        return Child("web", argv, keys.service_alive("web"), self.run_dir / "logs" / "web.log")

    # --- processes ------------------------------------------------------------------------
    def _spawn(self, child: Child) -> None:
        if child.log is None:
            child.log = RotatingLog(
                child.log_path, int(self.cfg.log_max_mb * 1e6), self.cfg.log_keep
            )
        self._drain_log(child, 1.0)  # a crashed child's last lines are in before the new one's
        out, child.log_thread = pipe_into(child.log)
        env = dict(os.environ)
        env.setdefault("MUJOCO_GL", "egl")
        env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        env["PYTHONUNBUFFERED"] = "1"
        try:
            child.proc = subprocess.Popen(
                child.argv,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                cwd=REPO_ROOT,
                env=env,
                start_new_session=True,
            )
        finally:
            os.close(out)  # the child has its copy: the pipe ends when the child's is closed

    @staticmethod
    def _drain_log(child: Child, timeout_s: float) -> None:
        """Wait (up to ``timeout_s``) for the copy of a child's output to reach its log: the
        pipe ends when the child and everything it started have closed it."""
        if child.log_thread is not None:
            child.log_thread.join(timeout_s)
            child.log_thread = None

    def _signal(self, child: Child, sig: int) -> None:
        if child.proc is not None and child.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.proc.pid, sig)

    def open_session(self) -> zenoh.Session:
        """The supervisor's session: the router itself, or a client of the router process."""
        if not self.cfg.router_process:
            return open_router(
                [self.endpoint],
                str(self.security.router_config) if self.security is not None else None,
            )
        router = self.children[0]
        self._spawn(router)
        zfile = str(self.security.client_configs["supervisor"]) if self.security is not None else ""
        return open_session(
            ZenohConfig(connect=[self.endpoint], config_file=zfile),
            timeout_s=self.cfg.ready_timeout_s,
        )

    def start_all(self, live: Liveliness) -> None:
        """Start registry, viewer and agents together (they only need the router), wait for
        every token, then start the sim, which waits for the agents itself."""
        first = [c for c in self.children if c.name not in ("sim", ROUTER_SERVICE)]
        if self.cfg.router_process:
            router = self.children[0]
            if not live.wait(router.ready_key, self.cfg.ready_timeout_s, router.proc):
                raise RuntimeError(f"the router did not start; see {router.log_path}")
            router.ever_ready = True
            self.note(f"router ready (pid {router.pid})")
        last = [c for c in self.children if c.name == "sim"]
        for group in (first, last):
            for child in group:
                self._spawn(child)
            for child in group:
                if not live.wait(child.ready_key, self.cfg.ready_timeout_s, child.proc):
                    code = child.proc.poll() if child.proc else None
                    raise RuntimeError(
                        f"{child.name} did not become ready (exit code {code}); see {child.log_path}"
                    )
                child.ever_ready = True
                self.note(f"{child.name} ready (pid {child.pid})")

    def note(self, text: str) -> None:
        self.events.append(text)
        (self.run_dir / "logs" / "supervisor.log").open("a").write(
            f"{time.strftime('%H:%M:%S')} {text}\n"
        )

    def watch(self, live: Liveliness, wall_timeout_s: float) -> bool:
        """Until the sim finishes, restart crashed services. Returns True on a complete run."""
        deadline = time.monotonic() + wall_timeout_s
        while not self.stop_event.wait(0.2):
            if time.monotonic() > deadline:
                self.note(f"run exceeded its wall-clock limit of {wall_timeout_s:.0f} s")
                return False
            for child in self.children:
                code = child.proc.poll() if child.proc else None
                if code is None or child.finished:
                    continue
                if child.critical_exit_ok and code == 0:
                    self.sim_done = True
                    return True
                if code == 0:
                    # A clean exit is a finished service (agents end on the sim's final tick),
                    # not a crash: it is not restarted.
                    child.finished = True
                    self.note(f"{child.name} finished")
                    continue
                child.exit_codes.append(code)
                if child.restarts >= self.cfg.max_restarts and self._lose(child, code):
                    continue
                if child.restarts >= self.cfg.max_restarts:
                    self.note(
                        f"{child.name} exited with {code}; restart limit reached, stopping the run"
                    )
                    return False
                delay = self.cfg.restart_backoff_s * (2**child.restarts)
                child.restarts += 1
                self.note(
                    f"{child.name} exited with {code}; restart {child.restarts} in {delay:.1f} s"
                )
                child.restarting, child.ever_ready = True, False
                if self.stop_event.wait(delay):
                    return self.cfg.duration_s == 0
                self._spawn(child)
                if live.wait(child.ready_key, self.cfg.ready_timeout_s, child.proc):
                    child.ever_ready = True
                    self.note(f"{child.name} ready again (pid {child.pid})")
                child.restarting = False
        # Stopped by a signal: the normal end of a run without a duration.
        return self.cfg.duration_s == 0

    def _lose(self, child: Child, code: int) -> bool:
        """With ``lose_agents``, give up a crashed agent and go on (True) while another
        agent still runs; the loss goes to ``lost_robots.json`` for the metrics."""
        if not (self.cfg.lose_agents and child.name.startswith("agent-")):
            return False
        others = [
            c
            for c in self.children
            if c.name.startswith("agent-") and c is not child and not c.finished
        ]
        if not others:
            return False
        child.finished = True
        rid = child.name.removeprefix("agent-")
        self.lost[rid] = round(self.sim_t_s, 2)
        health.write_json_atomic(self.run_dir / "lost_robots.json", self.lost)
        self.note(
            f"{child.name} exited with {code}; lost at sim t={self.sim_t_s:.1f} s, run goes on"
        )
        return True

    # --- health -----------------------------------------------------------------------------
    def status(self, live: Liveliness | None, phase: str) -> dict:
        """One status.json snapshot; notes each service's change of state in the log."""
        alive = live.snapshot() if live is not None else set()
        services = {}
        for c in self.children:
            running = c.proc is not None and c.proc.poll() is None
            state = health.service_state(
                running, c.ready_key in alive, c.ever_ready, c.restarting, c.finished
            )
            ending = self.stopping or self.sim_done or self.final_seen
            if c.stopped or (ending and state == "frozen"):
                # Services drop their token before they exit at the end: not a freeze.
                state = "stopped" if c.stopped else "stopping"
            if state != c.state:
                if state == "frozen":
                    self.note(
                        f"{c.name} frozen: process {c.pid} lives but its liveliness token is gone"
                    )
                elif c.state == "frozen" and state == "ok":
                    self.note(f"{c.name} responsive again")
                c.state = state
            if running:
                assert c.proc is not None
                self.shm_files |= health.shm_files_of(c.proc.pid)
            services[c.name] = {
                "pid": c.pid,
                "running": running,
                "alive": c.ready_key in alive,
                "state": state,
                "restarts": c.restarts,
                "exit_codes": list(c.exit_codes),
            }
        self.shm_files |= health.shm_files_of(os.getpid())
        return {
            "updated_unix_s": time.time(),
            "phase": phase,
            "sim_t_s": self.sim_t_s,
            "router_endpoint": self.endpoint,
            "tls": self.cfg.tls,
            "router_process": self.cfg.router_process,
            "secure": self.cfg.secure,
            "services": services,
        }

    def write_status(self, live: Liveliness | None, phase: str) -> None:
        health.write_json_atomic(self.run_dir / "status.json", self.status(live, phase))

    def status_loop(self, live: Liveliness, done: threading.Event) -> None:
        while not done.wait(self.cfg.status_period_s):
            try:
                self.write_status(live, "stopping" if self.stopping else "running")
            except Exception as exc:  # noqa: BLE001 - health reporting must not end a run
                self.note(f"status.json not written: {exc}")

    def remove_stale_shm(self) -> None:
        removed = health.remove_stale_shm(self.shm_files)
        if removed:
            self.note(f"removed {len(removed)} stale shared-memory files: {' '.join(removed)}")

    def _stop_wait_s(self, child) -> float:
        """The viewer compacts its recording on SIGTERM, which takes time linear in its size."""
        wait = self.cfg.stop_timeout_s
        rrd = self.run_dir / "recording.rrd"
        if child.name == "viewer" and rrd.is_file():
            wait += COMPACT_S_PER_MB * rrd.stat().st_size / 1e6
        return wait

    def stop_all(self, live: Liveliness | None = None) -> None:
        """Stop in order: the sim first (no more ticks), then agents, the team map (after the
        agents' last grids), registry, viewer, and the router (when it is a process) last.
        With ``live``, before the team map and the registry stop, wait (up to
        ``stop_timeout_s``) for the remote agents' liveliness tokens to go: after the final
        tick an agent waits for its last alerts' acknowledgements, and a registry stopped
        under it would leave them unacknowledged."""
        self.stopping = True
        order = [c for c in self.children if c.name == "sim"]
        order += [c for c in self.children if c.name.startswith("agent-")]
        self._stop_children(order)
        remote = [keys.alive(rid) for rid in self.cfg.remote_agents]
        if live is not None and remote:
            left = live.wait_gone(remote, self.cfg.stop_timeout_s)
            if left:
                self.note(
                    f"remote agents still up after {self.cfg.stop_timeout_s:g} s: {left}; "
                    "their unacknowledged alerts stay in their outboxes"
                )
        order = [c for c in self.children if c.name == "team_map"]
        order += [c for c in self.children if c.name == "hazard_registry"]
        order += [c for c in self.children if c.name in ("viewer", "web")]
        order += [c for c in self.children if c.name == ROUTER_SERVICE]
        self._stop_children(order)

    def _stop_children(self, order: list[Child]) -> None:
        for child in order:
            self._signal(child, signal.SIGTERM)
            try:
                if child.proc is not None:
                    child.proc.wait(self._stop_wait_s(child))
            except subprocess.TimeoutExpired:
                self.note(f"{child.name} ignored SIGTERM; killing it")
                self._signal(child, signal.SIGKILL)
                assert child.proc is not None  # the timeout came from its wait()
                try:
                    child.proc.wait(5)
                except subprocess.TimeoutExpired:  # go on: the services after it must stop too
                    self.note(f"{child.name} (pid {child.pid}) still exits after SIGKILL")
            child.stopped = True
            self._drain_log(child, 2.0)
            if child.log is not None:
                child.log.close()


def run(cfg: SupervisorConfig) -> int:
    from deploy.progress import RunProgress
    from deploy.summary import finish_run

    sup = Supervisor(cfg)
    try:
        scenario = sup.prepare()
    except ScenarioError as exc:
        print(f"nao-home: refused scenario: {exc}", file=sys.stderr)
        return 2
    except TlsError as exc:
        print(f"nao-home: TLS: {exc}", file=sys.stderr)
        return 2
    for rid, cmd in sup.remote_commands.items():
        print(f"nao-home: agent {rid} runs elsewhere; on its machine: {cmd}", flush=True)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: sup.stop_event.set())
    wall_start = time.monotonic()
    try:
        router = sup.open_session()
    except (zenoh.ZError, ConnectionError) as exc:
        print(f"nao-home: cannot open the router on {sup.endpoint}: {exc}", file=sys.stderr)
        sup.stop_all()
        return 1
    progress = RunProgress(cfg.duration_s, enabled=cfg.progress)
    ok = False
    status_done = threading.Event()
    live = None
    try:
        live = Liveliness(router)
        status_thread = threading.Thread(
            target=sup.status_loop, args=(live, status_done), name="status", daemon=True
        )
        status_thread.start()

        def on_clock(sample: zenoh.Sample) -> None:
            try:
                tick = ClockTick.decode(sample.payload.to_bytes())
            except DecodeError:
                return
            sup.sim_t_s = tick.t_s
            sup.final_seen = sup.final_seen or tick.final
            progress.update(tick.t_s)

        clock_sub = router.declare_subscriber(keys.clock(), on_clock)
        try:
            print(f"nao-home: run folder {sup.run_dir}", flush=True)
            sup.start_all(live)
            if cfg.live and cfg.viewer:  # the viewer wrote its URL before announcing itself
                from services.viewer.live import read_hint

                hint = read_hint(sup.run_dir / "recording.rrd")
                print(f"nao-home: {hint or 'no live stream (see logs/viewer.log)'}", flush=True)
            if cfg.web:  # the service wrote its URL (with the token) before announcing itself
                url = sup.run_dir / "secrets" / "web_url.txt"
                text = url.read_text().strip() if url.is_file() else "no URL (see logs/web.log)"
                print(f"nao-home: live page {text} (127.0.0.1 only)", flush=True)
            progress.start()
            wall_limit_s = max(600.0, 60.0 * cfg.duration_s) if cfg.duration_s > 0 else math.inf
            ok = sup.watch(live, wall_timeout_s=wall_limit_s)
            if ok and cfg.web:  # the page as the run ends, for the report (before the stop)
                from services.web.browser import run_picture

                run_picture(sup.run_dir, sup.run_dir / "secrets" / "web_url.txt")
        except RuntimeError as exc:
            print(f"nao-home: {exc}", file=sys.stderr)
        finally:
            progress.stop()
            sup.stop_all(live)
            status_done.set()
            status_thread.join()
            clock_sub.undeclare()
    finally:
        if live is not None:
            for sub in live._subs:
                sub.undeclare()
        router.close()
    sup.stop_all()  # the router process, when opening the session failed half-way
    sup.remove_stale_shm()
    sup.write_status(None, "done")
    wall_s = time.monotonic() - wall_start
    finish_run(sup, scenario, ok, wall_s)
    if cfg.mcap:
        from evaluation.mcap_export import export

        try:
            n = sum(export(sup.run_dir, sup.run_dir / "run.mcap").counts.values())
            print(f"nao-home: {sup.run_dir / 'run.mcap'} ({n} messages)", flush=True)
        except (OSError, ValueError) as exc:
            print(f"nao-home: no run.mcap: {exc}", file=sys.stderr)
    return 0 if ok else 1


def add_run_args(p: argparse.ArgumentParser) -> None:
    d = SupervisorConfig()
    p.add_argument(
        "--duration",
        type=float,
        default=d.duration_s,
        help="sim seconds (default %(default)s; 0: until SIGINT/SIGTERM)",
    )
    p.add_argument(
        "--robots", type=int, default=d.robots, help="number of robots (default %(default)s)"
    )
    p.add_argument(
        "--scenario", default=d.scenario, help="scenario TOML (default: the default home)"
    )
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: the scenario's)")
    p.add_argument(
        "--realism",
        choices=sorted(PROFILES),
        default=None,
        help="sim realism profile (default: the scenario's, else ideal)",
    )
    p.add_argument("--out", default=None, help="run folder (default runs/<timestamp>)")
    p.add_argument("--realtime", action="store_true", help="pace the sim to the wall clock")
    p.add_argument("--router-endpoint", default=d.router_endpoint, help="router listen endpoint")
    p.add_argument("--resolution", default=d.resolution, help="camera WxH (default %(default)s)")
    p.add_argument("--no-viewer", action="store_true", help="run without the Rerun recorder")
    p.add_argument("--no-web", action="store_true", help="run without the live web page")
    p.add_argument(
        "--mcap", action="store_true", help="also write <run>/run.mcap for Foxglove at the end"
    )
    p.add_argument("--no-team-map", action="store_true", help="run without the merged-map service")
    p.add_argument(
        "--live", action="store_true", help="also serve the recording to Rerun viewers on 127.0.0.1"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--insecure",
        action="store_true",
        help="no authentication or access control on the router (not recommended)",
    )
    p.add_argument(
        "--router-process",
        action="store_true",
        help="run the router as a child process (restarted if it crashes)",
    )
    p.add_argument("--max-restarts", type=int, default=d.max_restarts, help="restarts per service")
    p.add_argument(
        "--lose-agents",
        action="store_true",
        help="an agent that crashes past --max-restarts is left dead; its teammates go on",
    )
    p.add_argument(
        "--tls",
        action="store_true",
        help="TLS links: the router listens on tls/ only, clients trust a local CA made per run",
    )
    p.add_argument(
        "--remote-agents",
        metavar="IDS",
        default="",
        help="comma-separated robot ids whose agents run on other machines (not started here; "
        "their commands are printed); needs a --router-endpoint they can reach",
    )
    p.add_argument(
        "--tls-dir",
        metavar="DIR",
        help="reuse ca.pem, router.pem, router.key from DIR (deploy/tls_make_ca.sh); implies --tls",
    )
    p.add_argument(
        "--recording-segment-s",
        type=float,
        default=d.recording_segment_s,
        metavar="SIM_S",
        help="cut the recording every SIM_S sim-seconds (default %(default)g; 0: one file)",
    )
    p.add_argument(
        "--log-max-mb",
        type=float,
        default=d.log_max_mb,
        help="rotate a service's log past this size (default %(default)g MB)",
    )


def config_from_args(a: argparse.Namespace) -> SupervisorConfig:
    return SupervisorConfig(
        duration_s=a.duration,
        robots=a.robots,
        scenario=a.scenario,
        seed=a.seed,
        realism=a.realism,
        out=a.out,
        realtime=a.realtime,
        router_endpoint=a.router_endpoint,
        resolution=a.resolution,
        viewer=not a.no_viewer,
        web=not a.no_web,
        mcap=a.mcap,
        team_map=not a.no_team_map,
        live=a.live,
        progress=not a.no_progress,
        secure=not a.insecure,
        router_process=a.router_process,
        max_restarts=a.max_restarts,
        lose_agents=a.lose_agents,
        tls=a.tls or a.tls_dir is not None,
        tls_dir=a.tls_dir,
        recording_segment_s=a.recording_segment_s,
        log_max_mb=a.log_max_mb,
        remote_agents=tuple(x for x in (a.remote_agents or "").split(",") if x),
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="nao-home run", description=__doc__.splitlines()[0])
    add_run_args(p)
    try:
        cfg = config_from_args(p.parse_args(argv))
    except DecodeError as exc:
        p.error(str(exc))
    return run(cfg)


if __name__ == "__main__":
    sys.exit(main())
