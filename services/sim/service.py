"""``python -m services.sim``: the simulator service. Wires :class:`engine.Simulation` to
Zenoh keys following the lockstep protocol:

tick k: publish each robot's sensors (imu, odometry; sonar and camera on their ticks), its
truth pose (and the truth objects once per ``truth_objects_period_s``), then ClockTick(k);
wait (bounded) for the command of tick k from every live agent; apply; step; k+1.

Each robot's sensors go out as soon as they exist (robot by robot), so an agent starts on its
camera frame while the sim renders the next robot's: on a small machine that overlap is a
large part of the lockstep speed. In realtime mode the tick start error against the wall
clock is recorded (``tick_start_error_ms`` in sim_stats.json).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from pathlib import Path
from typing import Literal

import zenoh

from services.sim.config import SimConfig
from services.sim.engine import RobotSensors, Simulation
from services.sim.lockstep import CommandInbox
from services.sim.output import Timings, TruthLog, jitter_ms, summary_ms, write_stats
from services.sim.realism import PROFILES, for_scenario
from shared import keys
from shared.codec import DecodeError
from shared.config import ConfigError, load, with_overrides
from shared.messages import CAMERA_ENCODING, ClockTick, MotionCommand
from shared.profiling import profiled
from shared.scenario import DEFAULT_SCENARIO, ScenarioError, load_scenario
from shared.session import ServiceContext, add_zenoh_args, setup_logging, zenoh_config_from_args

log = logging.getLogger("nao_home.sim")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m services.sim", description="nao-home MuJoCo simulator"
    )
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario TOML file")
    p.add_argument(
        "--robots", type=int, default=None, help="use the first N robot starts (default: all)"
    )
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: the scenario's)")
    p.add_argument(
        "--duration", type=float, default=60.0, help="sim seconds to run (0: until stopped)"
    )
    p.add_argument(
        "--realtime", action="store_true", help="pace to the wall clock, apply the latest commands"
    )
    p.add_argument(
        "--out-dir",
        default=None,
        help="write truth_<id>.tum (as the run goes) and sim_stats.json (at the end) here",
    )
    p.add_argument("--resolution", default=None, help="camera WxH (default 320x240)")
    p.add_argument(
        "--no-wait", action="store_true", help="start at once, without waiting for agents"
    )
    p.add_argument(
        "--realism",
        choices=sorted(PROFILES),
        default=None,
        help="realism profile (default: the scenario's, else ideal; services/sim/realism.py)",
    )
    add_zenoh_args(p)
    return p.parse_args(argv)


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--resolution: {text!r} is not WxH like 320x240") from None
    return w, h


class SimService:
    """The loop; ``ctx`` is an entered ServiceContext."""

    def __init__(
        self,
        ctx: ServiceContext,
        sim: Simulation,
        cfg: SimConfig,
        n_ticks: int | None,
        realtime: bool,
        wait_agents: bool,
        truth_dir: Path | None = None,
    ):
        self.ctx, self.sim, self.cfg = ctx, sim, cfg
        self.n_ticks, self.realtime, self.wait_agents = n_ticks, realtime, wait_agents
        self.inbox = CommandInbox(sim.ids)
        self.timeouts = 0
        keep = cfg.timing_keep_ticks  # the newest ticks' timings; summaries count them all
        self.tick_ms = Timings(keep)
        self.tick_start_s = Timings(keep)  # time.monotonic() at each tick's start
        self.publish_ms = Timings(keep)  # sense (render included) + publish, per tick
        self.wait_ms = Timings(keep)  # lockstep wait for the commands, or realtime sleep
        self.start_err_ms = Timings(keep)  # realtime: tick start minus its wall-clock slot
        self.overruns = 0  # realtime: ticks that started over a tick late (schedule restarted)
        self.slip_s = 0.0  # realtime: wall time given up by those restarts
        # Written to truth_dir as it comes (a run of days would hold millions of rows).
        self.truth = TruthLog(truth_dir, list(sim.ids))
        self.final_published = False
        self.camera_frames = 0
        self._outage = False  # lockstep: every agent vanished and we waited once already
        self.reconnect_waits = 0
        s = ctx.session
        assert s is not None
        self.pub = {
            (rid, kind): ctx.publisher(
                keys.sensor(rid, kind), CAMERA_ENCODING if kind == "camera" else "application/json"
            )
            for rid in sim.ids
            for kind in keys.SENSOR_KINDS
        }
        self.truth_pub = {rid: ctx.publisher(keys.truth_pose(rid)) for rid in sim.ids}
        self.objects_pub = ctx.publisher(keys.truth_objects())
        self.clock_pub = ctx.publisher(keys.clock())
        # One subscription per robot on its exact key, not keys.cmd_all(): under the router's
        # access control an agent's publisher only learns of subscriptions within its own
        # keys, and Zenoh publishers drop samples nobody (they know of) subscribes to.
        self._subs = [ctx.subscribe(keys.cmd(rid), self._on_cmd) for rid in sim.ids]
        self._subs.append(
            s.liveliness().declare_subscriber(keys.alive_all(), self._on_alive, history=True)
        )

    # --- callbacks --------------------------------------------------------------------------
    def _on_cmd(self, key: str, payload: bytes) -> None:
        cmd = MotionCommand.decode(payload)
        if keys.robot_of(key) != cmd.robot_id:
            raise DecodeError("robot_id", f"command for {cmd.robot_id!r} arrived on {key}")
        self.inbox.put(cmd)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        rid = keys.robot_of(str(sample.key_expr))
        if rid is not None:
            alive = sample.kind == zenoh.SampleKind.PUT
            self.inbox.set_alive(rid, alive)
            # The lockstep's policy changes here: a robot without a token is stopped, not
            # waited for (a dead agent, or one whose link is down once its lease ran out).
            log.info("agent %s %s", rid, "alive: waited for" if alive else "gone: robot stopped")

    # --- loop ------------------------------------------------------------------------------
    def publish_robot(self, rid: str, rs: RobotSensors, t_s: float) -> None:
        pub = self.pub
        pub[(rid, "imu")].put(rs.imu.encode())
        pub[(rid, "odometry")].put(rs.odometry.encode())
        if rs.sonar is not None:
            pub[(rid, "sonar")].put(rs.sonar.encode())
        if rs.camera is not None:
            pub[(rid, "camera")].put(rs.camera.encode())
            self.camera_frames += 1
        self.truth_pub[rid].put(rs.truth.encode())
        t = rs.truth
        self.truth.add(rid, t_s, t.x_m, t.y_m, t.z_m, t.theta_rad)

    def publish(self, final: bool) -> None:
        """Sense and publish tick k: robot by robot, then the truth objects, then the clock."""
        sim = self.sim
        k, t_s = sim.tick, sim.t_s
        kinds = sim.begin_sense()
        for rid in sim.ids:
            self.publish_robot(rid, sim.sense_robot(rid), t_s)
        period = max(1, round(self.cfg.truth_objects_period_s / self.cfg.dt_s))
        if k % period == 0:
            self.objects_pub.put(sim.truth_objects().encode())
        mode: Literal["lockstep", "realtime"] = "realtime" if self.realtime else "lockstep"
        self.clock_pub.put(
            ClockTick(k, t_s, self.cfg.dt_s, mode, list(sim.ids), kinds, final).encode()
        )
        self.final_published = final

    def run(self) -> None:
        stop, cfg, sim = self.ctx.stop_event, self.cfg, self.sim
        self.ctx.announce()
        if self.wait_agents:
            if self.inbox.wait_alive(cfg.startup_wait_s, stop):
                log.info("all agents alive: %s", ", ".join(sim.ids))
            else:
                log.warning(
                    "starting without %s (waited %.1f s)",
                    sorted(set(sim.ids) - self.inbox.alive()),
                    cfg.startup_wait_s,
                )
        # Nobody came at all: not an outage to wait out again at tick 0.
        self._outage = self.wait_agents and not self.inbox.alive()
        progress_every = max(1, round(cfg.progress_period_s / cfg.dt_s))
        self.wall_start = anchor = time.monotonic()  # realtime: tick k's slot is anchor + k * dt
        while True:
            t0 = time.perf_counter()
            self.tick_start_s.append(time.monotonic())
            k = sim.tick
            if self.realtime:
                err = time.monotonic() - (anchor + k * cfg.dt_s)
                self.start_err_ms.append(err * 1e3)
                if err > cfg.dt_s:
                    # Over a tick behind: restart the schedule here instead of bursting ticks
                    # back to back to catch up (agents would get a flood of stale sensors).
                    anchor += err
                    self.overruns += 1
                    self.slip_s += err
            final = stop.is_set() or (self.n_ticks is not None and k >= self.n_ticks)
            if not self.realtime and self.wait_agents and not final:
                self._wait_reconnect()
            self.publish(final)
            t1 = time.perf_counter()
            self.publish_ms.append((t1 - t0) * 1e3)
            if final:
                break
            if k % progress_every == 0 and k > 0:
                self._progress()
            if self.realtime:
                delay = anchor + (k + 1) * cfg.dt_s - time.monotonic()
                if delay > 0:
                    stop.wait(delay)
                self.wait_ms.append((time.perf_counter() - t1) * 1e3)
            else:
                missing = self.inbox.wait_commands(k, cfg.command_timeout_s, stop)
                self.wait_ms.append((time.perf_counter() - t1) * 1e3)
                if missing and not stop.is_set():
                    self.timeouts += 1
                    if self.timeouts <= 5 or self.timeouts % 100 == 0:
                        log.warning(
                            "tick %d: lockstep timeout #%d waiting for %s",
                            k,
                            self.timeouts,
                            missing,
                        )
            latest, alive = self.inbox.latest(), self.inbox.alive()
            for rid in sim.ids:
                cmd = latest.get(rid)
                if rid not in alive:
                    # No live controller (crashed, or the router is gone): the walk stops, as
                    # NAO's motion does when its caller dies, instead of walking on blind.
                    cmd = MotionCommand(rid, k, "Stop") if cmd is not None else None
                if cmd is not None:
                    sim.apply(rid, cmd)
            sim.advance()
            self.tick_ms.append((time.perf_counter() - t0) * 1e3)
        self.wall_s = time.monotonic() - self.wall_start

    def _wait_reconnect(self) -> None:
        """Every agent gone at once: wait for them to come back, once per outage, so that
        a router restart does not let the lockstep run on with nobody to answer."""
        if self.inbox.alive():
            self._outage = False
            return
        if self._outage:
            return  # waited already: they are really gone, the ticks go on
        self._outage = True
        self.reconnect_waits += 1
        cfg, k = self.cfg, self.sim.tick
        log.warning(
            "tick %d: no agent alive, waiting up to %.0f s for them", k, cfg.reconnect_wait_s
        )
        t0 = time.monotonic()
        back = self.inbox.wait_alive(cfg.reconnect_wait_s, self.ctx.stop_event)
        log.log(
            logging.INFO if back else logging.WARNING,
            "tick %d: %s after %.1f s",
            k,
            "every agent is back" if back else f"going on with {sorted(self.inbox.alive())}",
            time.monotonic() - t0,
        )

    def _progress(self) -> None:
        sim = self.sim
        poses = ", ".join(
            f"{rid} ({x:.2f}, {y:.2f})" for rid in sim.ids for x, y, _ in [sim.truth_pose(rid)]
        )
        rtf = sim.t_s / max(time.monotonic() - self.wall_start, 1e-9)
        self.ctx.console(
            keys.service_log("sim"),
            sim.tick,
            sim.t_s,
            "INFO",
            f"[sim] t={sim.t_s:.0f} s tick={sim.tick} rtf={rtf:.1f} timeouts={self.timeouts} {poses}",
        )

    def stats(self) -> dict:
        sim = self.sim
        wall = getattr(self, "wall_s", 0.0)
        return {
            "ticks": sim.tick + 1,
            "sim_time_s": sim.t_s,
            "wall_time_s": round(wall, 4),
            "real_time_factor": round(sim.t_s / wall, 3) if wall > 0 else 0.0,
            "mode": "realtime" if self.realtime else "lockstep",
            "robots": list(sim.ids),
            "lockstep_timeouts": self.timeouts,
            "collisions": sim.collisions(),
            "robot_collisions": sim.robot_collisions(),  # with another robot (both count it)
            "other_collisions": sim.other_collisions(),  # with walls, furniture, objects
            "contact_ticks": {rid: st.contact_ticks for rid, st in sim.state.items()},
            "bad_commands": self.ctx.bad_input.total,
            "ignored_commands": self.inbox.ignored,
            "final_tick_published": self.final_published,
            "camera_frames": self.camera_frames,  # published, whoever rendered them
            "reconnect_waits": self.reconnect_waits,  # outages with every agent gone at once
            # Robots whose cameras a render helper drew, and helpers lost (their robots then
            # rendered by the sim itself).
            "render_helpers": {
                "robots": [r for r in sim.ids if sim.render_pool and sim.render_pool.owns(r)],
                "dropped": sim.render_pool.dropped if sim.render_pool else 0,
            },
            "resolution": [self.cfg.width_px, self.cfg.height_px],
            "realism": sim.realism_stats(),
            "step_ms": summary_ms(sim.step_ms),
            "render_ms": summary_ms(sim.render_ms),
            "tick_ms": summary_ms(self.tick_ms),
            "publish_ms": summary_ms(self.publish_ms),
            "wait_ms": summary_ms(self.wait_ms),
            # Realtime only: when each tick started, minus k * dt after the first (ms; > 0 late).
            "tick_start_error_ms": jitter_ms(self.start_err_ms) if self.realtime else None,
            "realtime_overruns": self.overruns,
            "realtime_slip_s": round(self.slip_s, 4),
            "per_tick_step_ms": sim.step_ms.rounded(3),
            # Wall time of each tick (sense, publish, lockstep wait, step; the newest
            # timing_keep_ticks of them) and when it started
            # on the machine's monotonic clock, which every process shares: lines the ticks
            # up with what another process did meanwhile (benchmarks/viewer_duty.py).
            "per_tick_ms": self.tick_ms.rounded(3),
            "per_tick_start_monotonic_s": self.tick_start_s.rounded(4),
            "per_frame_render_ms": sim.render_ms.rounded(3),
            "per_tick_start_error_ms": self.start_err_ms.rounded(3) if self.realtime else None,
        }

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.inbox.wake()
        self.truth.close()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    setup_logging(args.log_level)
    try:
        cfg = load(SimConfig, args.config, "sim")
        if args.resolution:
            w, h = _resolution(args.resolution)
            cfg = with_overrides(cfg, width_px=w, height_px=h)
        zcfg = zenoh_config_from_args(args)
        sc = load_scenario(args.scenario)
        realism = for_scenario(sc, args.realism, args.scenario)
    except (ConfigError, ScenarioError, DecodeError) as exc:
        print(f"sim: {exc}", file=sys.stderr)
        return 2
    n = len(sc.robots) if args.robots is None else args.robots
    if not 1 <= n <= len(sc.robots):
        print(
            f"sim: --robots {n}: the scenario {sc.name!r} has {len(sc.robots)} robot start(s)",
            file=sys.stderr,
        )
        return 2
    if args.duration < 0:
        print("sim: --duration must be >= 0", file=sys.stderr)
        return 2
    seed = sc.seed if args.seed is None else args.seed
    ids = [r.id for r in sc.robots[:n]]
    sim = Simulation(sc, ids, cfg, seed, realism=realism)
    log.info("realism profile %s", realism.name)
    if sim.render_pool is not None:
        log.info(
            "cameras: the sim renders %s, %d helper process(es) the rest in parallel",
            ", ".join(sim.render_pool.local),
            sim.render_pool.helpers,
        )
    n_ticks = round(args.duration / cfg.dt_s) if args.duration > 0 else None
    with profiled("sim"), ServiceContext("sim", zcfg) as ctx:
        out_dir = Path(args.out_dir) if args.out_dir else None
        svc = SimService(ctx, sim, cfg, n_ticks, args.realtime, not args.no_wait, out_dir)

        # ServiceContext's handler sets the stop event; also wake the lockstep wait at once.
        def _on_signal(*_: object) -> None:
            ctx.stop_event.set()
            svc.inbox.wake()

        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, _on_signal)
        ctx.on_close(svc.close)
        try:
            svc.run()
        finally:
            stats = svc.stats()
            svc.truth.close()
            if out_dir is not None:
                write_stats(out_dir, stats)
            log.info(
                "sim done: %d ticks, %.1f s sim, rtf %.2f, %d lockstep timeouts, collisions %s",
                stats["ticks"],
                stats["sim_time_s"],
                stats["real_time_factor"],
                stats["lockstep_timeouts"],
                stats["collisions"],
            )
    sim.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
