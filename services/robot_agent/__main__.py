"""``python -m services.robot_agent --robot-id nao1``: one robot's stack as a Zenoh service.

Zenoh callbacks only decode and enqueue; one main thread runs the :class:`AgentCore`, so
the algorithms never see concurrency. The agent subscribes to its own sensors, the clock,
the registry's merged hazards, its alert acknowledgements and the other robots' pose
estimates — never to ``home/truth/**``. Keys, rates, the pipeline and the config:
services/robot_agent/README.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import queue
import sys
import time
from pathlib import Path
from typing import IO, cast

import zenoh

from services.robot_agent.config import AgentConfig
from services.robot_agent.core import AgentCore
from services.robot_agent.team import decode_seen
from shared import keys
from shared.codec import DecodeError
from shared.config import ConfigError, load
from shared.messages import (
    AlertAck,
    CameraFrame,
    ClockTick,
    DetectionBox,
    FeatureMap,
    FrameDetections,
    Hazard,
    ImuBatch,
    LogLevel,
    LogLine,
    OccupancyGrid,
    OdometryIncrement,
    PoseEstimate,
    SonarReading,
    TeamClaim,
    TeamCoverage,
)
from shared.outbox import AlertOutbox
from shared.priority import lower_session_group
from shared.profiling import profiled
from shared.scenario import ScenarioError, load_plan
from shared.session import ServiceContext, add_zenoh_args, setup_logging, zenoh_config_from_args
from shared.tum import tum_line

log = logging.getLogger("nao_home.agent")

DATALOG_FIELDS = [
    "t_s",
    "x_m",
    "y_m",
    "heading_deg",
    "imu_roll_deg",
    "imu_pitch_deg",
    "imu_yaw_deg",
    "sonar_left_m",
    "sonar_right_m",
    "info",
]

_SENSOR_TYPES: dict[str, type[ImuBatch] | type[SonarReading] | type[OdometryIncrement]] = {
    "imu": ImuBatch,
    "sonar": SonarReading,
    "odometry": OdometryIncrement,
}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="nao-home-agent", description=__doc__)
    p.add_argument("--robot-id", required=True, help="this robot's id (a key chunk, e.g. nao1)")
    p.add_argument("--plan", help="the home's plan (TOML written by the supervisor)")
    g = p.add_argument_group("logged sensors (nao-home mrclam-replay)")
    g.add_argument(
        "--log-sensors",
        action="store_true",
        help="read a replayed data set's velocities and sightings instead of the sim's sensors "
        "(services/robot_agent/logged.py); the robot id is robot<N>",
    )
    g.add_argument("--start", type=float, nargs=3, metavar=("X_M", "Y_M", "THETA_RAD"))
    g.add_argument("--team", default="1,2,3,4,5", help="subject numbers of the team's robots")
    g.add_argument("--drop", type=float, default=0.0, help="fraction of teammates' messages lost")
    g.add_argument("--seed", type=int, default=0, help="seed of the message losses")
    p.add_argument(
        "--out-dir", help="run folder: data log CSV and estimated TUM trajectory go here"
    )
    add_zenoh_args(p)
    return p.parse_args(argv)


class AgentService:
    def __init__(self, ctx: ServiceContext, core: AgentCore, out_dir: Path | None, resend_s: float):
        self.ctx = ctx
        self.core = core
        self.rid = core.robot_id
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()  # C queue: less per-message overhead
        self.outbox = AlertOutbox(core.robot_id, first_backoff_s=resend_s)
        self.out_dir = out_dir
        self._datalog: tuple[IO[str], csv.DictWriter[str]] | None = None
        self._tum: IO[str] | None = None
        self._odom_tum: IO[str] | None = None
        self._cov_log: IO[str] | None = None
        self._clock: ClockTick | None = None
        self._clock_wall = 0.0
        self.ticks = 0
        self.sensor_timeouts = 0
        self._last_map_t = -1e9
        self._last_tick = (0, 0.0)

    # --- wiring ---------------------------------------------------------------------------
    def start(self) -> None:
        ctx, rid = self.ctx, self.rid
        self.pub_cmd = ctx.publisher(keys.cmd(rid))
        self.pub_pose = ctx.publisher(keys.pose(rid))
        self.pub_map = ctx.publisher(keys.feature_map(rid))
        self.pub_alert = ctx.publisher(keys.alert(rid))
        self.pub_log = ctx.publisher(keys.log(rid))
        self.pub_det = ctx.publisher(keys.detections(rid), reliable=False)
        self.pub_grid = ctx.publisher(keys.grid(rid))
        self.pub_claim = ctx.publisher(keys.team_claim(rid))
        self.pub_coverage = ctx.publisher(keys.team_coverage(rid))
        self.team_bytes = {"claim": 0, "coverage": 0, "claims": 0, "coverages": 0}

        def on_sensor(key: str, payload: bytes) -> None:
            kind = key.rsplit("/", 1)[-1]
            msg = (
                CameraFrame.decode(payload)
                if kind == "camera"
                else _SENSOR_TYPES[kind].decode(payload)
            )
            if msg.robot_id != rid:
                raise DecodeError("robot_id", f"{msg.robot_id!r} on {rid}'s key")
            self.inbox.put((kind, msg))

        ctx.subscribe(keys.sensors_of(rid), on_sensor)
        ctx.subscribe(keys.clock(), lambda k, p: self.inbox.put(("clock", ClockTick.decode(p))))
        ctx.subscribe(
            keys.hazards_all(),
            lambda k, p: self.inbox.put(("hazard", Hazard.decode(p))),
        )
        ctx.subscribe(
            keys.hazard_ack(rid), lambda k, p: self.inbox.put(("ack", AlertAck.decode(p)))
        )

        def on_pose(key: str, payload: bytes) -> None:
            msg = PoseEstimate.decode(payload)
            if msg.robot_id != rid:  # our own pose comes back too: not a teammate
                self.inbox.put(("teammate", msg))

        ctx.subscribe(keys.pose_all(), on_pose)

        # The team protocol: teammates' claims and coverage summaries, and their liveliness
        # (a dead robot's claim is released when its token goes away).
        def on_team(key: str, payload: bytes) -> None:
            kind = key.rsplit("/", 1)[-1]
            sender = keys.robot_of(key)
            if sender == rid:
                return
            msg = TeamClaim.decode(payload) if kind == "claim" else TeamCoverage.decode(payload)
            if msg.robot_id != sender:
                raise DecodeError("robot_id", f"{msg.robot_id!r} on {sender}'s key")
            if isinstance(msg, TeamCoverage):
                try:  # the packed cells must fit the stated shape (else: bad input, dropped)
                    decode_seen(msg.seen_b64, msg.height, msg.width)
                except ValueError as exc:
                    raise DecodeError("seen_b64", str(exc)) from None
            self.inbox.put((f"team_{kind}", msg))

        ctx.subscribe(keys.team_claim_all(), on_team)
        ctx.subscribe(keys.team_coverage_all(), on_team)

        def on_alive(sample) -> None:
            other = keys.robot_of(str(sample.key_expr))
            if other is not None and other != rid:
                self.inbox.put(("alive", (other, sample.kind == zenoh.SampleKind.PUT)))

        assert ctx.session is not None
        self._alive_sub = ctx.session.liveliness().declare_subscriber(
            keys.alive_all(), on_alive, history=True
        )
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            ckpt = self.checkpoint_path()
            assert ckpt is not None  # there is an out_dir
            resumed = ckpt.is_file()
            if resumed:
                # A restart after a crash: resume from the last checkpoint, append to the logs.
                state = json.loads(ckpt.read_text())
                self.core.restore(state)
                log.warning("%s: resumed from checkpoint at t=%.2f s", rid, state.get("t_s", 0.0))
            mode = "a" if resumed else "w"
            f = open(self.out_dir / f"datalog_{rid}.csv", mode, newline="")  # noqa: SIM115
            self._datalog = (f, csv.DictWriter(f, fieldnames=DATALOG_FIELDS))
            if not resumed:
                self._datalog[1].writeheader()
            self._tum = open(self.out_dir / f"{rid}_est.tum", mode)  # noqa: SIM115
            self._odom_tum = open(self.out_dir / f"{rid}_odom.tum", mode)  # noqa: SIM115
            # The pose covariance beside the TUM file, so evaluation can compute the NEES.
            self._cov_log = open(self.out_dir / f"{rid}_est_cov.csv", mode)  # noqa: SIM115
            if not resumed:
                self._cov_log.write(COV_LOG_HEADER + "\n")
        ctx.announce()

    def close(self) -> None:
        self.write_features()
        self.write_grid()
        if self._datalog:
            self._datalog[0].close()
        for f in (self._tum, self._odom_tum, self._cov_log):
            if f:
                f.close()
        stats = {
            "robot_id": self.rid,
            "ticks": self.ticks,
            "sensor_wait_timeouts": self.sensor_timeouts,
            "camera_frames": self.core.frames,
            "bad_input": self.ctx.bad_input.counts,
            "alerts_unacked": len(self.outbox),
        }
        sf = self.core.start_fix
        if sf is not None:  # a rough start: what its match against the plan found
            fix = sf.fix
            stats["start_fix"] = {
                "fixed": fix is not None,
                "attempts": sf.attempts,
                "reason": sf.last_reason,
                "moved_m": None if fix is None else round(math.hypot(fix.dx_m, fix.dy_m), 3),
                "turned_deg": None if fix is None else round(math.degrees(fix.dtheta_rad), 2),
                "points": None if fix is None else fix.points,
            }
        ex = self.core.explorer
        if ex is not None:
            stats["explorer"] = {
                "mode": ex.mode,
                "room_covered_at_s": ex.covered_at_s,
                "patrol_laps": ex.patrol_laps,
                "plans": ex.plans,
                "obstacle_stops": self.core.motion.obstacle_stops,
                "narrow_resumes": self.core.motion.narrow_resumes,
                "plan_time_mean_ms": round(1000 * ex.plan_time_s / max(1, ex.plans), 2),
                "plan_time_max_ms": round(1000 * ex.plan_time_max_s, 2),
                "relaxed_plans": ex.relaxed_plans,
                "escape_plans": ex.escape_plans,
                "stuck_spots": ex.stuck_found,
                "inspected": list(ex.inspected),
                "other_floor_points": self.core.stages.floor.other_floor_points,
            }
            if self.core.placement is not None:
                stats["placement"] = self.core.placement.evidence()
            t_end = self.core._now
            stats["team"] = {
                **self.core.team_stats(),
                "bytes_sent": dict(self.team_bytes),
                "bytes_per_s": round(
                    (self.team_bytes["claim"] + self.team_bytes["coverage"]) / max(t_end, 1e-9), 1
                ),
            }
        if self.out_dir is not None:
            (self.out_dir / f"agent_{self.rid}_stats.json").write_text(json.dumps(stats, indent=2))

    def console(self, tick: int, t_s: float, level: LogLevel, text: str) -> None:
        print(f"[{self.rid}] {text}", flush=True)
        self.pub_log.put(LogLine(self.rid, tick, t_s, level, text).encode())

    # --- main loop -------------------------------------------------------------------------
    def run(self) -> None:
        while not self.ctx.stop_event.is_set():
            try:
                kind, msg = self.inbox.get(timeout=0.1)
            except queue.Empty:
                self._maybe_answer(force=False)
                self._resend()
                continue
            self.handle(kind, msg)
            self._maybe_answer(force=False)
            if self._clock is not None and self._clock.final:
                break
        self._drain_outbox(self.core.cfg.final_ack_timeout_s)

    def _drain_outbox(self, timeout_s: float) -> None:
        """At the end: wait for the acknowledgements of the alerts still held (resent as
        due), up to ``timeout_s``; everything but acknowledgements is dropped by then."""
        deadline = time.monotonic() + timeout_s
        while len(self.outbox) and time.monotonic() < deadline:
            self._resend()
            try:
                kind, msg = self.inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            if kind == "ack" and msg.robot_id == self.rid:
                self.outbox.ack(msg)

    def handle(self, kind: str, msg) -> None:
        core = self.core
        if kind == "clock":
            if self._clock is not None and self._clock.tick < msg.tick:
                # A new tick arrived before the old one was answered: answer the old one now.
                self._maybe_answer(force=True)
            self._clock, self._clock_wall = msg, time.monotonic()
            self._last_tick = (msg.tick, msg.t_s)
        elif kind == "odometry":
            core.on_odometry(msg)
        elif kind == "imu":
            core.on_imu(msg)
        elif kind == "sonar":
            core.on_sonar(msg)
        elif kind == "camera":
            for alert in core.on_camera(msg):
                self.outbox.add(alert, time.monotonic())
                self.pub_alert.put(alert.encode())
            boxes = []
            for d in core.last_detections:
                x, y, w, h = (float(v) for v in d.bbox)
                boxes.append(DetectionBox(d.kind, x, y, w, h, float(d.score)))
            self.pub_det.put(FrameDetections(self.rid, msg.tick, msg.t_s, boxes).encode())
        elif kind == "hazard":
            line = core.on_hazard(msg)
            if line and self._clock is not None:
                self.console(self._clock.tick, self._clock.t_s, "INFO", line)
        elif kind == "teammate":
            core.on_teammate_pose(msg)
        elif kind == "team_claim":
            self._say(core.on_team_claim(msg))
        elif kind == "team_coverage":
            core.on_team_coverage(msg)
        elif kind == "alive":
            self._say(core.on_teammate_alive(*msg))
        elif kind == "ack" and msg.robot_id == self.rid:  # the last branch: nothing falls through
            self.outbox.ack(msg)

    def _say(self, line: str | None) -> None:
        """A console line between ticks, stamped with the last tick seen."""
        if line:
            self.console(self._last_tick[0], self._last_tick[1], "INFO", line)

    def _resend(self) -> None:
        for alert in self.outbox.due(time.monotonic()):
            self.pub_alert.put(alert.encode())

    def _maybe_answer(self, force: bool) -> None:
        clock = self._clock
        if clock is None or clock.final:
            return
        if not self.core.sync.ready(clock):
            waited = time.monotonic() - self._clock_wall
            if not force and waited < self.core.cfg.sensor_wait_timeout_s:
                return
            self.sensor_timeouts += 1
            log.warning(
                "%s: tick %d answered without all sensors after %.2fs", self.rid, clock.tick, waited
            )
        out = self.core.tick(clock)
        self.pub_cmd.put(out.command.encode())
        self._clock = None
        self.ticks += 1
        if out.pose is not None:
            self.pub_pose.put(out.pose.encode())
            if self._tum is not None and self._odom_tum is not None and self._cov_log is not None:
                p = out.pose
                self._tum.write(tum_line(p.t_s, p.x_m, p.y_m, p.theta_rad))
                self._odom_tum.write(tum_line(p.t_s, *self.core.dead_reckoning))
                c = p.cov
                self._cov_log.write(
                    f"{p.t_s:.3f},{c[0]:.6e},{c[1]:.6e},{c[2]:.6e},{c[4]:.6e},{c[5]:.6e},{c[8]:.6e}\n"
                )
        for level, text in out.logs:
            # The core's levels are LogLevel strings (tracker.console_level, "INFO").
            self.console(clock.tick, clock.t_s, cast(LogLevel, level), text)
        if out.claim is not None:
            body = out.claim.encode()
            self.pub_claim.put(body)
            self.team_bytes["claim"] += len(body)
            self.team_bytes["claims"] += 1
        if out.coverage is not None:
            body = out.coverage.encode()
            self.pub_coverage.put(body)
            self.team_bytes["coverage"] += len(body)
            self.team_bytes["coverages"] += 1
        if self._datalog:
            for row in out.datalog:
                self._datalog[1].writerow(row)
        if clock.t_s - self._last_map_t >= self.core.cfg.map_period_s:
            self._last_map_t = clock.t_s
            self.publish_map(clock)
            self.publish_grid(clock)
            self.save_checkpoint(clock)
        self._resend()

    def checkpoint_path(self) -> Path | None:
        return None if self.out_dir is None else self.out_dir / f"agent_{self.rid}_state.json"

    def save_checkpoint(self, clock: ClockTick) -> None:
        """Atomically replace the checkpoint a restarted agent resumes from."""
        path = self.checkpoint_path()
        if path is None:
            return
        state = {"tick": clock.tick, "t_s": clock.t_s, **self.core.checkpoint()}
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state))
        tmp.replace(path)

    def publish_map(self, clock: ClockTick) -> None:
        points = self.core.map_points()
        self.pub_map.put(
            FeatureMap(
                self.rid, clock.tick, clock.t_s, points, sorted(self.core.known_hazards)
            ).encode()
        )

    def publish_grid(self, clock: ClockTick) -> None:
        grid, ex = self.core.grid, self.core.explorer
        if grid is None:
            return
        msg = OccupancyGrid.from_cells(
            self.rid,
            clock.tick,
            clock.t_s,
            grid.origin,
            grid.res,
            grid.cells_uint8(),
            mode="" if ex is None else ex.mode,
            room=self.core.room_name or "",
        )
        self.pub_grid.put(msg.encode())

    def write_grid(self) -> None:
        """grid_<id>.npz in the run folder: log-odds, observation counts, first-free times."""
        if self.out_dir is None or self.core.grid is None:
            return
        (self.out_dir / f"grid_{self.rid}.npz").write_bytes(self.core.grid.to_npz_bytes())

    def write_features(self) -> None:
        if self.out_dir is None:
            return
        with open(self.out_dir / f"features_{self.rid}.csv", "w") as f:
            f.write("x_m,y_m\n")
            for p in self.core.map_points():
                f.write(f"{p.x_m:.4f},{p.y_m:.4f}\n")


# Columns of <robot>_est_cov.csv: the upper triangle of the (x, y, theta) covariance.
COV_LOG_HEADER = "t_s,xx,xy,xt,yy,yt,tt"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    setup_logging(args.log_level)
    if args.log_sensors:
        return _main_logged(args)
    if not args.plan:
        print("nao-home-agent: --plan is required (unless --log-sensors)", file=sys.stderr)
        return 2
    try:
        zcfg = zenoh_config_from_args(args)
        cfg = load(AgentConfig, args.config, "agent")
        plan = load_plan(args.plan)
    except (ConfigError, ScenarioError) as exc:
        print(f"nao-home-agent: {exc}", file=sys.stderr)
        return 2
    starts = [r for r in plan.robots if r.id == args.robot_id]
    if not starts:
        print(
            f"nao-home-agent: the plan has no start pose for robot {args.robot_id!r}",
            file=sys.stderr,
        )
        return 2
    start = starts[0]
    core = AgentCore(args.robot_id, cfg, start.start_m, math.radians(start.start_yaw_deg), plan)
    out_dir = Path(args.out_dir) if args.out_dir else None
    with (
        profiled(f"agent-{args.robot_id}"),
        ServiceContext(f"agent-{args.robot_id}", zcfg, alive_key=keys.alive(args.robot_id)) as ctx,
    ):
        if lower_session_group(cfg.session_nice):
            log.info("%s: session scheduler group at nice %d", args.robot_id, cfg.session_nice)
        svc = AgentService(ctx, core, out_dir, cfg.alert_resend_s)
        ctx.on_close(svc.close)
        svc.start()
        svc.run()
    return 0


def _main_logged(args: argparse.Namespace) -> int:
    from services.robot_agent.logged import run_logged, subject_of

    try:
        zcfg = zenoh_config_from_args(args)
        cfg = load(AgentConfig, args.config, "agent")
        subject_of(args.robot_id)
        team = [int(a) for a in args.team.split(",") if a]
        if args.start is None or not all(math.isfinite(v) for v in args.start):
            raise ConfigError("--start: three finite numbers are required with --log-sensors")
        if not 0.0 <= args.drop <= 1.0:
            raise ConfigError(f"--drop: {args.drop} is not within [0, 1]")
    except (ConfigError, ValueError) as exc:
        print(f"nao-home-agent: {exc}", file=sys.stderr)
        return 2
    out_dir = Path(args.out_dir) if args.out_dir else None
    with ServiceContext(f"agent-{args.robot_id}", zcfg, alive_key=keys.alive(args.robot_id)) as ctx:
        run_logged(
            ctx, args.robot_id, cfg.coop, tuple(args.start), team, out_dir, args.drop, args.seed
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
