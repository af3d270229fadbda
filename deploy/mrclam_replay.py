"""``nao-home mrclam-replay DATASET_DIR --robots 1-5 [--speed X] [--drop P] [--out RUN]``.

Replays an MR.CLAM data set to one real agent process per robot over Zenoh: the agents run
``python -m services.robot_agent --log-sensors`` (the agent service in its logged-sensor
mode, services/robot_agent/logged.py) and estimate cooperatively (``--method``: replicas
of the team filter over every robot's raw windows, estimator/replica.py, the default; or
covariance intersection, estimator/coop.py), each publishing only its own keys under the router's access control (deploy/security.py: the
replay logs in as the sim, whose place it takes).

Lockstep: the log is cut into windows (``--window-s``); for each one the replay publishes
every robot's commanded velocities and barcode sightings on its sensor keys, then a clock
tick, and waits for every live agent's answer before the next window, so the replay runs as
fast as the agents keep up (``--speed X`` caps it at X times real time). Ground truth is
read here only for the start poses (given on the agents' command lines, the MR.CLAM
convention) and for the scores.

Faults: ``--drop P`` makes every agent lose that fraction of its teammates' messages;
``--kill N --kill-at S`` kills robot N's agent (SIGKILL) S seconds into the log and
restarts it ``--kill-for`` (60) log seconds later: it resumes from its checkpoint and the
replay sends it the windows it missed (its onboard sensor log, uploaded), then it rejoins.

The run folder: ``robot<N>_est.tum`` and covariances, the agents' stats and logs,
``metrics.json`` (evaluation/mrclam/replay_eval.py) and ``recording.rrd``.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from deploy.router import open_router
from deploy.security import make_run_security
from shared import keys
from shared.config import ZenohConfig
from shared.messages import ClockTick, MotionCommand, SightingLog, VelocityLog
from shared.net import free_port
from shared.session import ServiceContext

REPO = Path(__file__).resolve().parents[1]


def parse_robots(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    if not out or len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"{text!r}: robot numbers like 1-5 or 1,3")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="nao-home mrclam-replay", description=__doc__.splitlines()[0])
    p.add_argument("dataset_dir", type=Path)
    p.add_argument("--robots", type=parse_robots, default=parse_robots("1-5"))
    p.add_argument("--speed", type=float, default=0.0, help="cap: X times real time (0: none)")
    p.add_argument("--drop", type=float, default=0.0, help="fraction of team messages lost")
    p.add_argument("--seed", type=int, default=0, help="seed of the message losses")
    p.add_argument("--out", type=Path, help="run folder (default runs/mrclam-<time>)")
    p.add_argument("--window-s", type=float, default=0.25, help="lockstep window, log seconds")
    p.add_argument("--slice", type=float, nargs=2, metavar=("START_S", "END_S"))
    p.add_argument("--single", action="store_true", help="agents without teammates")
    p.add_argument(
        "--method",
        choices=("replica", "ci"),
        help="the agents' cooperative method ([agent.coop] method; default: the agent's)",
    )
    p.add_argument("--kill", type=int, help="robot whose agent is killed and restarted")
    p.add_argument("--kill-at", type=float, default=300.0, help="log seconds")
    p.add_argument("--kill-for", type=float, default=60.0, help="log seconds")
    p.add_argument("--ack-timeout-s", type=float, default=60.0)
    return p


class Acks:
    """The agents' answers (MotionCommand ticks), waited on with a condition."""

    def __init__(self) -> None:
        self.cv = threading.Condition()
        self.last: dict[str, int] = {}

    def on_cmd(self, key: str, payload: bytes) -> None:
        msg = MotionCommand.decode(payload)
        with self.cv:
            self.last[msg.robot_id] = max(self.last.get(msg.robot_id, -2), msg.tick)
            self.cv.notify_all()

    def wait(self, rids: list[str], tick: int, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.cv:
            while not all(self.last.get(r, -2) >= tick for r in rids):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cv.wait(left)
        return True


class Replay:
    def __init__(self, args: argparse.Namespace):
        from evaluation.mrclam.data import load_dataset
        from evaluation.mrclam.runner import slice_log

        self.args = args
        data = load_dataset(args.dataset_dir, args.robots)
        if args.slice:
            data.robots.update({n: slice_log(lg, *args.slice) for n, lg in data.robots.items()})
        self.data = data
        self.ids = [f"robot{n}" for n in args.robots]
        self.run = args.out or REPO / "runs" / time.strftime("mrclam-%Y%m%d-%H%M%S")
        self.run.mkdir(parents=True, exist_ok=True)
        (self.run / "logs").mkdir(exist_ok=True)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.sec = make_run_security(self.run / "secrets", self.run, self.ids, self.endpoint)
        self.procs: dict[str, subprocess.Popen] = {}
        self.alive: set[str] = set()
        self.alive_cv = threading.Condition()
        self.acks = Acks()
        self.events: list[dict] = []
        logs = data.robots.values()
        self.t0 = min(float(lg.odom[0, 0]) for lg in logs)
        self.t_end = max(float(lg.odom[-1, 0]) for lg in logs)

    # -- agents -------------------------------------------------------------------------------
    def spawn(self, n: int) -> None:
        from evaluation.mrclam.runs import initial_pose

        rid = f"robot{n}"
        lg = self.data.robots[n]
        x, y, th = initial_pose(lg, lg.odom[0, 0])
        a = self.args
        cmd = [sys.executable, "-m", "services.robot_agent", "--robot-id", rid, "--log-sensors"]
        cmd += ["--start", repr(float(x)), repr(float(y)), repr(float(th))]
        cmd += ["--team", ",".join(str(m) for m in a.robots), "--drop", str(a.drop)]
        cmd += ["--seed", str(a.seed), "--out-dir", str(self.run), "--connect", self.endpoint]
        cmd += ["--zenoh-config", str(self.sec.client_configs[f"agent-{rid}"])]
        lines = ["[agent.coop]"]
        if a.single:
            lines.append("cooperative = false")
        if a.method:
            lines.append(f'method = "{a.method}"')
        if len(lines) > 1:
            cfg = self.run / "agent_coop.toml"
            cfg.write_text("\n".join(lines) + "\n")
            cmd += ["--config", str(cfg)]
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        log = open(self.run / "logs" / f"agent_{rid}.log", "a")  # noqa: SIM115 - the child's
        self.procs[rid] = subprocess.Popen(
            cmd,
            cwd=REPO,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )

    def on_alive(self, sample: zenoh.Sample) -> None:
        rid = keys.robot_of(str(sample.key_expr))
        with self.alive_cv:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(str(rid))
            else:
                self.alive.discard(str(rid))
            self.alive_cv.notify_all()

    def wait_alive(self, rids: list[str], timeout_s: float = 60.0) -> None:
        with self.alive_cv:
            if not self.alive_cv.wait_for(lambda: set(rids) <= self.alive, timeout_s):
                raise RuntimeError(f"agents not up after {timeout_s} s: {set(rids) - self.alive}")

    def kill(self, rid: str) -> None:
        p = self.procs[rid]
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)

    def stop_all(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)

    # -- replay -------------------------------------------------------------------------------
    def window(self, n: int, tick: int) -> tuple[VelocityLog, SightingLog]:
        w = self.args.window_s
        a, b = self.t0 + tick * w, self.t0 + (tick + 1) * w
        lg, rid = self.data.robots[n], f"robot{n}"
        o = lg.odom[(lg.odom[:, 0] >= a) & (lg.odom[:, 0] < b)]
        m = lg.meas[(lg.meas[:, 0] >= a) & (lg.meas[:, 0] < b)]
        vel = VelocityLog(rid, tick, b, [(float(t), float(v), float(x)) for t, v, x in o])
        sig = SightingLog(
            rid, tick, b, [(float(t), int(s), float(r), float(q)) for t, s, r, q in m]
        )
        return vel, sig

    def main(self) -> int:
        router = open_router([self.endpoint], str(self.sec.router_config))
        try:
            zc = ZenohConfig(
                connect=[self.endpoint], config_file=str(self.sec.client_configs["sim"])
            )
            with ServiceContext("mrclam-replay", zc, alive_key=keys.service_alive("sim")) as ctx:
                return self._run(ctx)
        finally:
            self.stop_all()
            router.close()

    def _run(self, ctx: ServiceContext) -> int:
        a = self.args
        s = ctx.session
        assert s is not None
        pubs = {
            (r, k): ctx.publisher(keys.sensor(r, k))
            for r in self.ids
            for k in keys.LOG_SENSOR_KINDS
        }
        clock = ctx.publisher(keys.clock())
        subs = [ctx.subscribe(keys.cmd(r), self.acks.on_cmd) for r in self.ids]
        watch = s.liveliness().declare_subscriber(keys.alive_all(), self.on_alive, history=True)
        ctx.announce()
        for n in a.robots:
            self.spawn(n)
        self.wait_alive(self.ids)
        n_ticks = int(np.ceil((self.t_end - self.t0) / a.window_s))
        wall0 = time.monotonic()
        active = list(self.ids)
        kill_rid = f"robot{a.kill}" if a.kill is not None else None
        killed_at: int | None = None
        for tick in range(n_ticks):
            t_log = (tick + 1) * a.window_s
            if kill_rid and killed_at is None and t_log >= a.kill_at and kill_rid in active:
                self.kill(kill_rid)
                active.remove(kill_rid)
                killed_at = tick
                self.events.append({"event": "killed", "robot": kill_rid, "log_s": t_log})
            if (
                kill_rid
                and killed_at is not None
                and kill_rid not in active
                and (t_log >= a.kill_at + a.kill_for)
            ):
                self._restart(kill_rid, tick, pubs)
                active.append(kill_rid)
                kill_rid = None
            bodies = []
            for n in a.robots:
                rid = f"robot{n}"
                vel, sig = self.window(n, tick)
                bodies += [vel.encode(), sig.encode()]
                pubs[(rid, "velocity")].put(bodies[-2])
                pubs[(rid, "sightings")].put(bodies[-1])
            final = tick == n_ticks - 1
            t_s = self.t0 + t_log
            tick_body = ClockTick(
                tick,
                t_log,
                a.window_s,
                robots=active,
                sensors=list(keys.LOG_SENSOR_KINDS),
                final=final,
            ).encode()
            clock.put(tick_body)
            msgs = [pubs[(f"robot{n}", k)] for n in a.robots for k in keys.LOG_SENSOR_KINDS]
            if not self._wait(active, tick, a.ack_timeout_s, msgs, bodies, clock, tick_body):
                late = [r for r in active if self.acks.last.get(r, -2) < tick]
                print(f"mrclam-replay: no answer for tick {tick} from {late}", file=sys.stderr)
                return 1
            if a.speed > 0:
                ahead = (t_s - self.t0) / a.speed - (time.monotonic() - wall0)
                if ahead > 0:
                    time.sleep(ahead)  # the --speed cap: real time is what it paces
        wall = time.monotonic() - wall0
        for p in self.procs.values():
            p.wait(60)  # the agents stop by themselves after the final tick
        del subs, watch
        from evaluation.mrclam.replay_eval import score_run

        extra = {
            "drop": a.drop,
            "single": a.single,
            "method": a.method,
            "window_s": a.window_s,
            "events": self.events,
        }
        m = score_run(self.run, self.data, a.robots, wall, extra)
        print(format_table(m))
        return 0

    def _wait(self, active, tick, timeout_s, pubs, bodies, clock, tick_body) -> bool:
        """Wait for every active agent's answer to ``tick``; every 2 s without one, send
        the window and the tick again (a publisher's first samples can go out before it
        has heard of a new subscriber; agents ignore windows they have)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.acks.wait(active, tick, min(2.0, deadline - time.monotonic())):
                return True
            for p, b in zip(pubs, bodies, strict=True):
                p.put(b)
            clock.put(tick_body)
        return False

    def _restart(self, rid: str, tick: int, pubs: dict) -> None:
        """Restart a killed agent; it answers with its checkpoint's tick, and gets every
        window after it up to the one before ``tick``."""
        n = int(rid[len("robot") :])
        with self.acks.cv:
            self.acks.last.pop(rid, None)
        self.spawn(n)
        self.wait_alive([rid])
        deadline = time.monotonic() + 60.0
        with self.acks.cv:
            while rid not in self.acks.last and time.monotonic() < deadline:
                self.acks.cv.wait(1.0)
        start = self.acks.last.get(rid, -1) + 1
        for k in range(start, tick):
            vel, sig = self.window(n, k)
            pubs[(rid, "velocity")].put(vel.encode())
            pubs[(rid, "sightings")].put(sig.encode())
        self.events.append(
            {
                "event": "restarted",
                "robot": rid,
                "log_s": (tick + 1) * self.args.window_s,
                "resumed_tick": start - 1,
                "windows_resent": max(0, tick - start),
            }
        )


def format_table(m: dict) -> str:
    cols = (
        "ate_rmse_m",
        "max_error_m",
        "final_error_m",
        "nees_pos",
        "team_bytes_per_s",
        "team_msgs_per_s",
        "cpu_s",
    )
    lines = [f"{'robot':<8}" + "".join(f"{c:>18}" for c in cols) + f"{'nees 95%':>16}"]
    for rid, r in m["robots"].items():
        lo, hi = r["nees_pos_bounds_95"]
        lines.append(
            f"{rid:<8}"
            + "".join(f"{(r.get(c) or float('nan')):>18.3f}" for c in cols)
            + f"{lo:>8.2f}-{hi:<7.2f}"
        )
    lines.append(
        f"mean ATE {m['mean_ate_rmse_m']:.3f} m; {m['realtime_factor']:.1f}x real time ({m['wall_s']:.1f} s)"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not 0.0 <= args.drop <= 1.0:
        print("mrclam-replay: --drop must be within [0, 1]", file=sys.stderr)
        return 2
    if args.kill is not None and args.kill not in args.robots:
        print("mrclam-replay: --kill must name one of --robots", file=sys.stderr)
        return 2
    try:
        rep = Replay(args)
    except (FileNotFoundError, ValueError) as exc:
        print(f"mrclam-replay: cannot load {args.dataset_dir}: {exc}", file=sys.stderr)
        return 2
    rc = rep.main()
    print(f"run folder: {rep.run}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
