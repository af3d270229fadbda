"""The agent's logged-sensor mode (``--log-sensors``): one robot of a replayed data set
(MR.CLAM: commanded velocities and barcode sightings) instead of the simulator's sensors.

Same service shape as the sim-fed agent: the robot's own sensor keys, the lockstep clock
(``home/sim/clock``, answered with a MotionCommand per tick: the replay waits for every
agent, as the sim does), its own output keys only, a checkpoint to resume from. Its
estimator is :class:`~services.robot_agent.estimator.coop.CoopSlam`; it publishes its pose
estimate and landmark map on its team keys and fuses its teammates' (``--drop P`` loses
that fraction of the received ones, seeded: the faulty network of ``mrclam-replay``).

Robot ids are ``robot<N>`` with N the data set's subject number (MR.CLAM: 1-5), which is
how the sightings name robots. The start pose is given on the command line (as the plan
gives the sim-fed agent its start); the agent never sees ground truth.
"""

from __future__ import annotations

import json
import logging
import queue
import random
import re
import time
from pathlib import Path

import numpy as np

from services.robot_agent.estimator.coop import CoopConfig, CoopSlam, TeammateEstimate
from shared import keys
from shared.codec import DecodeError
from shared.messages import (
    ClockTick,
    MotionCommand,
    SightingLog,
    TeamLandmarks,
    TeamPoseEstimate,
    VelocityLog,
)
from shared.session import ServiceContext
from shared.tum import tum_line

log = logging.getLogger("nao_home.agent.logged")

CHECKPOINT_PERIOD_S = 10.0  # checkpoints, log seconds
_ROBOT_ID = re.compile(r"^robot(\d+)$")


def subject_of(robot_id: str) -> int:
    m = _ROBOT_ID.match(robot_id)
    if m is None:
        raise ValueError(f"{robot_id!r}: logged-sensor robots are named robot<N>")
    return int(m.group(1))


def _r(v: float) -> float:
    """Six significant digits on the wire (a third of the bytes of 17)."""
    return float(f"{v:.6g}")


class LoggedAgent:
    """The agent loop of the logged-sensor mode."""

    def __init__(
        self,
        ctx: ServiceContext,
        robot_id: str,
        cfg: CoopConfig,
        start: tuple[float, float, float],
        team: list[int],
        out_dir: Path | None,
        drop: float = 0.0,
        seed: int = 0,
    ):
        self.ctx, self.rid, self.cfg = ctx, robot_id, cfg
        self.subject = subject_of(robot_id)
        self.est = CoopSlam(cfg, start, frozenset(team), self.subject)
        self.out_dir = out_dir
        self.drop = drop
        self.rng = random.Random(seed * 1000 + self.subject)
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.windows: dict[int, dict] = {}  # tick -> {"velocity": msg, "sightings": msg}
        self.done_tick = -1  # last window processed
        self.clock: ClockTick | None = None
        self.next_pub = self.next_map = self.next_ckpt = -np.inf
        self.n_rec = 0
        self.sent = {"estimate_bytes": 0, "estimate_msgs": 0, "map_bytes": 0, "map_msgs": 0}
        self.received = {"estimate": 0, "landmarks": 0, "dropped": 0}
        self.t_first: float | None = None
        self.t_last = 0.0
        self.resumed_from: float | None = None
        self.cpu0 = time.process_time()
        self.cpu_base = 0.0  # CPU of the processes before a restart (from the checkpoint)
        self._sizes: dict[str, int] = {}
        self._heard = False  # a window came since this process started
        self._hello_at = -1e9

    # -- wiring -------------------------------------------------------------------------------
    def start(self) -> None:
        ctx, rid = self.ctx, self.rid
        self.pub_cmd = ctx.publisher(keys.cmd(rid))
        self.pub_est = ctx.publisher(keys.team_estimate(rid))
        self.pub_map = ctx.publisher(keys.team_landmarks(rid))

        def on_sensor(key: str, payload: bytes) -> None:
            kind = key.rsplit("/", 1)[-1]
            if kind == "velocity":
                msg: VelocityLog | SightingLog = VelocityLog.decode(payload)
            elif kind == "sightings":
                msg = SightingLog.decode(payload)
            else:
                raise DecodeError("key", f"{kind!r} is no logged sensor")
            if msg.robot_id != rid:
                raise DecodeError("robot_id", f"{msg.robot_id!r} on {rid}'s key")
            self.inbox.put((kind, msg))

        def on_team(key: str, payload: bytes) -> None:
            sender = keys.robot_of(key)
            if sender == rid or sender is None:
                return
            kind = key.rsplit("/", 1)[-1]
            if kind == "estimate":
                msg: TeamPoseEstimate | TeamLandmarks = TeamPoseEstimate.decode(payload)
            elif kind == "landmarks":
                msg = TeamLandmarks.decode(payload)
            else:
                return  # the other team messages (claims, coverage) are not for this mode
            if msg.robot_id != sender:
                raise DecodeError("robot_id", f"{msg.robot_id!r} on {sender}'s key")
            self.inbox.put((kind, msg))

        # On the receive thread: a window's sensors and its clock tick keep their order.
        ctx.subscribe(keys.sensors_of(rid), on_sensor, indirect=False)
        ctx.subscribe(
            keys.clock(),
            lambda k, p: self.inbox.put(("clock", ClockTick.decode(p))),
            indirect=False,
        )
        ctx.subscribe(keys.team_estimate_all(), on_team)
        ctx.subscribe(keys.team_landmarks_all(), on_team)
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            ck = self._ckpt_path()
            resumed = ck.is_file()
            if resumed:
                self._restore(json.loads(ck.read_text()))
            mode = "a" if resumed else "w"
            if resumed:
                # Rows written after the checkpoint (perhaps half a line at a SIGKILL) go:
                # the windows after it are processed again.
                for name, size in self._sizes.items():
                    with open(self.out_dir / name, "r+b") as f:
                        f.truncate(size)
            self._tum = open(self.out_dir / f"{rid}_est.tum", mode)  # noqa: SIM115
            self._cov = open(self.out_dir / f"{rid}_est_cov.csv", mode)  # noqa: SIM115
            if not resumed:
                self._cov.write("t_s,xx,xy,xt,yy,yt,tt\n")
        ctx.announce()
        self._hello()

    def _hello(self) -> None:
        """After a restart, tell the replay where we resume (it sends the windows after
        that one); repeated until a window comes, since a publisher's first samples can go
        before it has heard of the replay's subscription."""
        if self.resumed_from is not None and self.done_tick >= 0 and not self._heard:
            now = time.monotonic()
            if now - self._hello_at >= 1.0:
                self._hello_at = now
                self.pub_cmd.put(MotionCommand(self.rid, self.done_tick, "Stop").encode())

    # -- loop ---------------------------------------------------------------------------------
    def run(self) -> None:
        while not self.ctx.stop_event.is_set():
            try:
                kind, msg = self.inbox.get(timeout=0.1)
            except queue.Empty:
                self._hello()
                continue
            if kind in ("velocity", "sightings"):
                self._heard = True
                if msg.tick > self.done_tick:
                    self.windows.setdefault(msg.tick, {})[kind] = msg
                    self._process_ready()
            elif kind == "clock":
                self.clock = msg
            elif kind in ("estimate", "landmarks", "raw", "reply"):
                self._teammate(kind, msg)
            self._maybe_answer()
            if self.clock is not None and self.clock.final and self.done_tick >= self.clock.tick:
                break

    def _teammate(self, kind: str, msg) -> None:
        if self.drop > 0.0 and self.rng.random() < self.drop:
            self.received["dropped"] += 1
            return
        self.received[kind] += 1
        try:
            subj = subject_of(msg.robot_id)
        except ValueError as exc:
            raise DecodeError("robot_id", str(exc)) from None
        if kind == "estimate":
            xx, xy, xt, yy, yt, tt = msg.cov
            cov = np.array([[xx, xy, xt], [xy, yy, yt], [xt, yt, tt]])
            self.est.on_teammate(
                subj,
                TeammateEstimate(
                    msg.t_s, msg.x_m, msg.y_m, msg.theta_rad, cov, msg.v_mps, msg.w_radps
                ),
            )
        else:
            rows = np.array([r[1:] for r in msg.rows], float).reshape(-1, 8)
            cov = np.stack([rows[:, 2], rows[:, 3], rows[:, 3], rows[:, 4]], 1).reshape(-1, 2, 2)
            own = np.stack([rows[:, 5], rows[:, 6], rows[:, 6], rows[:, 7]], 1).reshape(-1, 2, 2)
            self.est.on_teammate_map([int(r[0]) for r in msg.rows], rows[:, :2], cov, own)

    def _process_ready(self) -> None:
        """Feed every complete window in tick order."""
        while self.windows:
            tick = min(self.windows)
            w = self.windows[tick]
            if "velocity" not in w or "sightings" not in w:
                return
            del self.windows[tick]
            vel, sig = w["velocity"], w["sightings"]
            if self.t_first is None:
                self.t_first = vel.t_s
            self.est.feed_window(vel.rows, sig.rows, vel.t_s)
            self.done_tick, self.t_last = tick, vel.t_s
            self._after_window(vel.t_s)

    def _after_window(self, t: float) -> None:
        if self.cfg.cooperative:  # a robot without teammates has nobody to tell
            self._publish(t)
        self._write_records()
        if t >= self.next_ckpt:
            self.next_ckpt = t + CHECKPOINT_PERIOD_S
            self._save()

    def _publish(self, t: float) -> None:
        if t >= self.next_pub:
            self.next_pub = t + self.cfg.publish_period_s
            e = self.est.estimate(t)
            c = e.cov
            body = TeamPoseEstimate(
                self.rid,
                t,
                _r(e.x_m),
                _r(e.y_m),
                _r(e.theta_rad),
                (_r(c[0, 0]), _r(c[0, 1]), _r(c[0, 2]), _r(c[1, 1]), _r(c[1, 2]), _r(c[2, 2])),
                _r(e.v_mps),
                _r(e.w_radps),
            ).encode()
            self.pub_est.put(body)
            self.sent["estimate_bytes"] += len(body)
            self.sent["estimate_msgs"] += 1
        if t >= self.next_map:
            self.next_map = t + self.cfg.map_period_s
            ks, xy, C = self.est.map_summary()
            O = self.est.last_conditional
            rows = [
                (k, _r(m[0]), _r(m[1]), _r(M[0, 0]), _r(M[0, 1]), _r(M[1, 1]))
                + (_r(Q[0, 0]), _r(Q[0, 1]), _r(Q[1, 1]))
                for k, m, M, Q in zip(ks, xy, C, O, strict=True)
            ]
            if rows:
                body = TeamLandmarks(self.rid, t, rows).encode()
                self.pub_map.put(body)
                self.sent["map_bytes"] += len(body)
                self.sent["map_msgs"] += 1

    def _maybe_answer(self) -> None:
        c = self.clock
        if c is not None and self.done_tick >= c.tick:
            self.pub_cmd.put(MotionCommand(self.rid, c.tick, "Stop").encode())
            self.clock = None if not c.final else c

    # -- outputs ------------------------------------------------------------------------------
    def _write_records(self) -> None:
        recs = self.pending_records()
        if self.out_dir is not None:
            for t, x, y, th, xx, xy, xt, yy, yt, tt in recs:
                self._tum.write(tum_line(t, x, y, th))
                self._cov.write(f"{t:.4f},{xx:.6e},{xy:.6e},{xt:.6e},{yy:.6e},{yt:.6e},{tt:.6e}\n")
        self.n_rec += len(recs)
        recs.clear()

    def _ckpt_path(self) -> Path:
        assert self.out_dir is not None
        return self.out_dir / f"agent_{self.rid}_state.json"

    def _save(self) -> None:
        if self.out_dir is None:
            return
        self._tum.flush()
        self._cov.flush()
        state = {
            "sizes": {
                f"{self.rid}_est.tum": self._tum.tell(),
                f"{self.rid}_est_cov.csv": self._cov.tell(),
            },
            "tick": self.done_tick,
            "t_s": self.t_last,
            "t_first": self.t_first,
            "next": [self.next_pub, self.next_map],
            "sent": self.sent,
            "cpu_s": self.cpu_s(),
            "received": self.received,
            "estimator": self.checkpoint_estimator(),
        }
        tmp = self._ckpt_path().with_suffix(".tmp")
        tmp.write_text(json.dumps(state))
        tmp.replace(self._ckpt_path())

    def _restore(self, state: dict) -> None:
        self.restore_estimator(state["estimator"])
        self._sizes = state["sizes"]
        self.done_tick, self.t_last = int(state["tick"]), float(state["t_s"])
        self.t_first = state["t_first"]
        self.next_pub, self.next_map = state["next"]
        self.next_ckpt = self.t_last + CHECKPOINT_PERIOD_S
        self.sent.update(state["sent"])
        self.received.update(state["received"])
        self.resumed_from = self.t_last
        self.cpu_base = float(state.get("cpu_s", 0.0))
        log.warning(
            "%s: resumed from checkpoint at t=%.2f (tick %d)", self.rid, self.t_last, self.done_tick
        )

    # -- what the replica method (logged_replica.py) replaces -------------------------------
    def checkpoint_estimator(self) -> dict:
        return self.est.checkpoint()

    def restore_estimator(self, state: dict) -> None:
        self.est.restore(state)

    def team_totals(self) -> tuple[int, int]:
        """(bytes, messages) published for the team."""
        s = self.sent
        return s["estimate_bytes"] + s["map_bytes"], s["estimate_msgs"] + s["map_msgs"]

    def estimator_counts(self) -> dict:
        return dict(self.est.counts)

    def pending_records(self) -> list:
        """The estimator's records not yet written (the list is cleared once written)."""
        return self.est.records

    def cpu_s(self) -> float:
        return self.cpu_base + time.process_time() - self.cpu0

    def close(self) -> None:
        if self.out_dir is None:
            return
        self._write_records()
        self._tum.close()
        self._cov.close()
        span = max(self.t_last - (self.t_first or self.t_last), 1e-9)
        stats = {
            "robot_id": self.rid,
            "mode": "log-sensors",
            "cpu_s": self.cpu_s(),
            "log_span_s": span,
            "team_sent": dict(self.sent),
            "team_bytes_per_s": self.team_totals()[0] / span,
            "team_msgs_per_s": self.team_totals()[1] / span,
            "team_received": dict(self.received),
            "estimator_counts": self.estimator_counts(),
            "resumed_from_s": self.resumed_from,
            "bad_input": self.ctx.bad_input.counts,
        }
        (self.out_dir / f"agent_{self.rid}_stats.json").write_text(json.dumps(stats, indent=2))


def run_logged(
    ctx: ServiceContext,
    robot_id: str,
    cfg: CoopConfig,
    start: tuple[float, float, float],
    team: list[int],
    out_dir: Path | None,
    drop: float,
    seed: int,
) -> None:
    if cfg.method == "replica" and cfg.cooperative:  # without teammates: the own EKF-SLAM
        from .logged_replica import ReplicaAgent

        agent: LoggedAgent = ReplicaAgent(ctx, robot_id, cfg, start, team, out_dir, drop, seed)
    else:
        agent = LoggedAgent(ctx, robot_id, cfg, start, team, out_dir, drop, seed)
    ctx.on_close(agent.close)
    agent.start()
    agent.run()
