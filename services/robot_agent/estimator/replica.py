"""Centralized-equivalent decentralized estimation: every agent runs a replica of the team
EKF-SLAM (team_ekf.py) fed with every robot's raw data (after Leung, Barfoot and Liu,
"Decentralized localization of sparsely-communicating robot networks: a
centralized-equivalent approach", IEEE T-RO 2010).

Each robot publishes only its own raw inputs, one packet per lockstep window (``RawWindow``:
its held commands that changed and its usable sightings of landmarks and robots, with the
window's sequence number and its start pose). Each agent's replica takes every robot's
windows in time order, so it computes what the centralized filter computes; nothing is
fused twice by construction: a window enters a replica once, keyed by (robot, sequence
number); duplicates are counted and ignored, and out-of-order packets wait in a bounded
buffer until their turn.

Horizon: the latest window for which the replica holds the window of every live robot
(its own and its teammates'); the replica runs up to it. Reported pose (what the agent
writes, and what its NEES is computed on): for each window, when it is reported, the
replica's records of the robot up to the horizon, then the replica's pose at the horizon
propagated with the robot's own commands (motion model and noise of the filter, on a copy;
own sightings newer than the horizon are not used there, they enter the replica in time
order once the teammates' windows are in). With every teammate's window on time the report
is the centralized filter's estimate; a late window costs one window of dead reckoning
from an exact state, and the replica itself is exact again once the window is repaired.

Gaps: a missing window (sequence numbers) is listed by :meth:`ReplicaSlam.missing`; the
agent gets it again in the teammate's next packet (each repeats the window before) or
fetches it from the teammate's history (a Zenoh queryable, services/robot_agent/
logged_replica.py, which says why both, by bytes).

Absence: a teammate silent for ``absent_after_s`` of log time (no window of it newer than
that behind the newest data held), or with a gap not repaired for ``gap_timeout_s``, is
absent: the horizon goes on without it and its slot is frozen (not moved; sightings
of it are not fused, since its motion is unknown). Its late windows (a restart from a
checkpoint, a long outage) are fused when they come, in its own order, if they are within
``lag_buffer_s`` of the horizon: its commands and its landmark sightings (landmarks are
static, so a late sighting is still a valid one against the current map, its noise widened
by the landmarks' random walk since its time); its sightings of
robots are discarded (their ends have moved on). Older ones are discarded and the robot's
pose variance is widened (``reanchor_std_m``, ``reanchor_std_rad``) for its next sightings
to pull it back. After such a catch-up the replicas differ (they fused different data);
until then they are identical.

Cost: the state grows with the team (6 per robot, 2 per landmark: 5 robots and 15
landmarks are 60 states, a 60 x 60 covariance per agent), every agent does the whole
team's filtering (CPU per agent = the centralized filter's), and bytes per robot grow with
its own data rate only (MR.CLAM: ~20 command changes and 2-7 sightings a second).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .slam import SlamConfig
from .team_ekf import MAX_ROBOT_SUBJECT, NB, RobotSlot, TeamFilter


@dataclass(frozen=True)
class RawWindow:
    """One robot's raw inputs over one lockstep window (what it publishes).

    cmds: (t_s, v_mps, w_radps) commands logged in the window (the changed ones: a repeat
    of the held command carries nothing); sights: (t_s, subject, range_m, bearing_rad)."""

    robot: int
    tick: int
    t_end_s: float
    start: tuple[float, float, float]  # the robot's start pose (its prior, every packet)
    cmds: list[tuple[float, float, float]] = field(default_factory=list)
    sights: list[tuple[float, int, float, float]] = field(default_factory=list)


@dataclass(frozen=True)
class ReplicaParams:
    """What the replica needs of the agent's configuration (estimator/coop.py CoopConfig)."""

    lag_s: float
    range_model: tuple[float, float, float]  # range std at 0 m, per m of range, bearing std
    min_range_m: float
    max_range_m: float
    turn_bias_std_radps: float
    landmark_rw_m2_per_s: float
    absent_after_s: float
    lag_buffer_s: float
    gap_timeout_s: float = 10.0
    max_pending_windows: int = 1200  # per robot, waiting for their turn (bounded memory)
    reanchor_std_m: float = 1.0
    reanchor_std_rad: float = 0.5


class ReplicaSlam:
    """One agent's replica of the team filter; ``own`` is the agent's robot."""

    def __init__(
        self, params: ReplicaParams, scfg: SlamConfig, team: list[int], own: int, t_begin: float
    ):
        self.p, self.scfg, self.own = params, scfg, own
        self.team = sorted(team)
        slots = {
            n: RobotSlot(NB * i, [], [], [], params.turn_bias_std_radps, params.range_model)
            for i, n in enumerate(self.team)
        }
        zero = {n: (0.0, 0.0, 0.0) for n in self.team}
        self.f = TeamFilter(slots, zero, scfg, params.landmark_rw_m2_per_s)
        self.started: set[int] = set()  # robots whose start pose is in the state
        self.pending: dict[int, dict[int, RawWindow]] = {n: {} for n in self.team}
        self.next_tick = {n: 0 for n in self.team}  # next window of each robot to fuse
        self.t_held = {n: t_begin for n in self.team}  # end time of its last fused window
        self.t_heard = {n: t_begin for n in self.team}  # end time of its newest window held
        self.done = -1  # last window of the horizon fused
        self.t_done = t_begin
        self.t_newest = t_begin  # newest window end held (any robot)
        self.absent: set[int] = set()
        self.gap: set[int] = set()  # absent robots with windows lost for good
        self.reported_t = -math.inf
        self.records: list[tuple] = []  # (t, x, y, th, xx, xy, xt, yy, yt, tt) reported
        self.counts = {
            "windows": 0,
            "duplicates": 0,
            "late_fused": 0,
            "late_discarded": 0,
            "overflow": 0,
            "skipped_absent": 0,
            "skipped_late_robot": 0,
            "became_absent": 0,
            "rejoined": 0,
            "lead_reports": 0,
        }

    # -- input ------------------------------------------------------------------------------
    def add(self, w: RawWindow) -> bool:
        """A window from the network (or the agent's own); False if already held/fused."""
        n = w.robot
        if n not in self.pending:
            return False
        if w.tick < self.next_tick[n] or w.tick in self.pending[n]:
            self.counts["duplicates"] += 1
            return False
        buf = self.pending[n]
        if len(buf) >= self.p.max_pending_windows:  # bounded: the oldest waiting window goes
            del buf[min(buf)]
            self.counts["overflow"] += 1
        buf[w.tick] = w
        self.counts["windows"] += 1
        self.t_newest = max(self.t_newest, w.t_end_s)
        self.t_heard[n] = max(self.t_heard[n], w.t_end_s)
        return True

    def contiguous(self, n: int) -> tuple[int, float]:
        """(last tick, its end time) up to which robot n's windows are all held or fused."""
        k, t = self.next_tick[n] - 1, self.t_held[n]
        buf = self.pending[n]
        while k + 1 in buf:
            k += 1
            t = buf[k].t_end_s
        return k, t

    def missing(self, n: int, up_to: int) -> list[int]:
        """Ticks of robot n not held, from its next one to ``up_to`` (to fetch again)."""
        k0 = self.next_tick[n]
        return [k for k in range(k0, up_to + 1) if k not in self.pending[n]]

    # -- the horizon ------------------------------------------------------------------------
    def advance(self, up_to: int) -> int:
        """Fuse every window up to the horizon (at most ``up_to``); late windows of robots
        that were absent are fused first (their own order). Returns the horizon."""
        self._late()
        self._update_absent()
        while self.done < up_to:
            k = self.done + 1
            live = [n for n in self.team if n not in self.absent]
            if not all(k in self.pending[n] for n in live):
                break
            self._fuse_tick(k, live)
        return self.done

    def _update_absent(self) -> None:
        """Absent: silent for absent_after_s (nothing newer held), or a gap in its windows
        not repaired for gap_timeout_s."""
        for n in self.team:
            if n == self.own:
                continue
            _, t = self.contiguous(n)
            silent = self.t_newest - self.t_heard[n] > self.p.absent_after_s
            stuck = self.t_newest - t > self.p.gap_timeout_s
            if n not in self.absent and (silent or stuck):
                self.absent.add(n)
                self.counts["became_absent"] += 1

    def _start(self, w: RawWindow) -> None:
        if w.robot not in self.started:
            b = self.f.robots[w.robot].base
            self.f.x[b : b + 3] = w.start
            self.started.add(w.robot)

    def _fuse_tick(self, k: int, live: list[int]) -> None:
        wins = [self.pending[n].pop(k) for n in live]
        here = {w.robot for w in wins}
        rows = []
        for w in wins:  # robot order: same-time sightings keep it (the centralized sort)
            self._start(w)
            slot = self.f.robots[w.robot]
            for t, v, om in w.cmds:
                slot.append(t + self.p.lag_s, v, om)
            rows += [(t, w.robot, s, r, b) for t, s, r, b in w.sights]
            self.next_tick[w.robot] = k + 1
            self.t_held[w.robot] = w.t_end_s
        rows.sort(key=lambda e: e[0])
        for t, n, s, r, b in rows:
            if not self._usable(r):
                continue
            if s <= MAX_ROBOT_SUBJECT and s in self.f.robots and s not in here:
                self.counts["skipped_absent"] += 1  # its motion up to t is not known
                continue
            self.f.observe(n, t, int(s), r, b)
        self.done = k
        self.t_done = wins[0].t_end_s if wins else self.t_done
        self._trim()

    def _usable(self, r: float) -> bool:
        return self.p.min_range_m <= r <= self.p.max_range_m

    def _late(self) -> None:
        """Absent robots' windows that came since: fused in their own order while they are
        behind the horizon; a robot that has caught up is live again."""
        for n in sorted(self.absent):
            buf = self.pending[n]
            while self.next_tick[n] <= self.done:
                k = self.next_tick[n]
                if k in buf:
                    w = buf.pop(k)
                    if n in self.gap or self.t_done - w.t_end_s > self.p.lag_buffer_s:
                        self.gap.discard(n)
                        self.counts["late_discarded"] += 1
                        self._reanchor(n, w)
                    else:
                        self._fuse_late(w)
                    self.next_tick[n] = k + 1
                    self.t_held[n] = w.t_end_s
                elif buf and self.t_done - self.t_held[n] > self.p.lag_buffer_s:
                    # Its windows after t_held never came and are past the buffer: go on
                    # from the next one held (its pose widened there).
                    self.next_tick[n] = min(buf)
                    self.gap.add(n)
                else:
                    break
            if self.next_tick[n] > self.done:
                self.absent.discard(n)
                self.counts["rejoined"] += 1

    def _fuse_late(self, w: RawWindow) -> None:
        self._start(w)
        slot = self.f.robots[w.robot]
        for t, v, om in w.cmds:
            slot.append(t + self.p.lag_s, v, om)
        for t, s, r, b in w.sights:
            if not self._usable(r):
                continue
            if s <= MAX_ROBOT_SUBJECT:
                self.counts["skipped_late_robot"] += 1
                continue
            # The map has random-walked since t (its landmarks are at t_map): that walk,
            # q I on the landmark, is q diag(1, 1 / r^2) in range and bearing.
            q = self.p.landmark_rw_m2_per_s * max((self.f.t_map or t) - t, 0.0)
            extra = np.diag([q, q / max(r * r, 1e-6)])
            self.f.observe(w.robot, t, int(s), r, b, extra)
        self.counts["late_fused"] += 1
        self._trim()

    def _reanchor(self, n: int, w: RawWindow) -> None:
        """Too late to fuse: its motion goes on from the window's commands, its pose
        widened (it lost the data in between)."""
        slot = self.f.robots[n]
        for t, v, om in w.cmds:
            slot.append(t + self.p.lag_s, v, om)
        self.f._advance(slot, w.t_end_s)
        self.f._sync(slot)
        b = slot.base
        self.f.P[b, b] += self.p.reanchor_std_m**2
        self.f.P[b + 1, b + 1] += self.p.reanchor_std_m**2
        self.f.P[b + 2, b + 2] += self.p.reanchor_std_rad**2

    def _trim(self) -> None:
        """Commands already applied are dropped (bounded memory)."""
        for slot in self.f.robots.values():
            if slot.k > 64:
                k = slot.k - 1
                del slot.ts[:k], slot.v[:k], slot.w[:k]
                slot.k -= k

    # -- reports ----------------------------------------------------------------------------
    def report(self, t_end: float) -> list[tuple]:
        """The robot's estimates for (last reported, t_end]: the replica's records up to
        the horizon, then its pose propagated on its own commands (see the module doc)."""
        slot = self.f.robots[self.own]
        out = []
        for t, x, y, th, xx, xy, yy in slot.rec:
            if self.reported_t < t <= t_end:
                out.append((t, x, y, th, xx, xy, math.nan, yy, math.nan, math.nan))
        slot.rec.clear()
        if self.done < 0 or self.t_done < t_end:
            self.counts["lead_reports"] += 1
        t_from = max(self.reported_t, slot.t)
        out += [r for r in self.lead(t_end) if r[0] > t_from]
        self.reported_t = max(self.reported_t, t_end)
        self.records += out
        return out

    def lead(self, t_end: float) -> list[tuple]:
        """The own pose propagated from the replica's (at its last time) to t_end on a copy:
        one record per command change and one at t_end."""
        r = self.f.robots[self.own]
        if not r.v or r.t >= t_end:
            return []
        b = r.base
        scratch = object.__new__(TeamFilter)
        scratch.scfg = self.scfg
        scratch.x = self.f.x[b : b + NB].copy()
        scratch.P = self.f.P[b : b + NB, b : b + NB].copy()
        s = RobotSlot(0, r.ts, r.v, r.w, r.turn_bias_std, r.range_model)
        s.k, s.t = r.k, r.t
        scratch._advance(s, t_end)
        x, P = scratch.x, scratch.P
        rows = [
            (t, a, c, d, xx, xy, math.nan, yy, math.nan, math.nan)
            for t, a, c, d, xx, xy, yy in s.rec
        ]
        rows.append((t_end, x[0], x[1], x[2], P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2]))
        return rows

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The own pose and 3x3 covariance in the replica (at its last time)."""
        b = self.f.robots[self.own].base
        return self.f.x[b : b + 3].copy(), self.f.P[b : b + 3, b : b + 3].copy()

    # -- checkpoint -------------------------------------------------------------------------
    def checkpoint(self) -> dict:
        f = self.f
        return {
            "x": f.x.tolist(),
            "P": f.P.tolist(),
            "slot": {str(k): v for k, v in f.slot.items()},
            "t_map": f.t_map,
            "counts": dict(f.counts),
            "robots": {
                str(n): {
                    "ts": list(r.ts),
                    "v": list(r.v),
                    "w": list(r.w),
                    "k": r.k,
                    "t": r.t,
                    "F": r.F.tolist(),
                    "pending": r.pending,
                }
                for n, r in f.robots.items()
            },
            "started": sorted(self.started),
            "pending": {
                str(n): [_win_dict(w) for w in buf.values()] for n, buf in self.pending.items()
            },
            "next_tick": {str(n): k for n, k in self.next_tick.items()},
            "t_held": {str(n): t for n, t in self.t_held.items()},
            "done": self.done,
            "t_done": self.t_done,
            "t_newest": self.t_newest,
            "t_heard": {str(n): t for n, t in self.t_heard.items()},
            "absent": sorted(self.absent),
            "reported_t": self.reported_t,
            "rcounts": dict(self.counts),
        }

    def restore(self, st: dict) -> None:
        f = self.f
        f.x = np.array(st["x"], float)
        f.P = np.array(st["P"], float).reshape(len(f.x), len(f.x))
        f.slot = {int(k): int(v) for k, v in st["slot"].items()}
        f.t_map = st["t_map"]
        f.counts.update(st["counts"])
        for n, d in st["robots"].items():
            r = f.robots[int(n)]
            r.ts, r.v, r.w = [float(a) for a in d["ts"]], list(d["v"]), list(d["w"])
            r.k, r.t = int(d["k"]), float(d["t"])
            r.F, r.pending = np.array(d["F"], float), bool(d["pending"])
        self.started = set(st["started"])
        for n, ws in st["pending"].items():
            self.pending[int(n)] = {w["tick"]: _win_of(w) for w in ws}
        self.next_tick = {int(n): int(k) for n, k in st["next_tick"].items()}
        self.t_held = {int(n): float(t) for n, t in st["t_held"].items()}
        self.done, self.t_done = int(st["done"]), float(st["t_done"])
        self.t_newest = float(st["t_newest"])
        self.t_heard = {int(n): float(t) for n, t in st["t_heard"].items()}
        self.absent = set(st["absent"])
        self.reported_t = float(st["reported_t"])
        self.counts.update(st["rcounts"])


def _win_dict(w: RawWindow) -> dict:
    return {
        "robot": w.robot,
        "tick": w.tick,
        "t_end_s": w.t_end_s,
        "start": list(w.start),
        "cmds": [list(c) for c in w.cmds],
        "sights": [list(s) for s in w.sights],
    }


def _win_of(d: dict) -> RawWindow:
    return RawWindow(
        int(d["robot"]),
        int(d["tick"]),
        float(d["t_end_s"]),
        tuple(d["start"]),
        [tuple(c) for c in d["cmds"]],
        [(c[0], int(c[1]), c[2], c[3]) for c in d["sights"]],
    )


def params_of(cfg) -> ReplicaParams:
    """ReplicaParams of the agent's CoopConfig (estimator/coop.py)."""
    return ReplicaParams(
        lag_s=cfg.lag_s,
        range_model=(cfg.range_std_m, cfg.range_std_per_m, cfg.bearing_std_rad),
        min_range_m=cfg.min_range_m,
        max_range_m=cfg.max_range_m,
        turn_bias_std_radps=cfg.turn_bias_std_radps,
        landmark_rw_m2_per_s=cfg.landmark_rw_m2_per_s,
        absent_after_s=cfg.absent_after_s,
        lag_buffer_s=cfg.lag_buffer_s,
    )


class WindowMaker:
    """The robot's own window packets from its logged rows: only commands that change the
    held one (the filter merges repeats anyway), only sightings in the usable range."""

    def __init__(self, robot: int, start: tuple[float, float, float], p: ReplicaParams):
        self.robot, self.start, self.p = robot, start, p
        self.last: tuple[float, float] | None = None

    def make(self, tick: int, t_end: float, odom, sights) -> RawWindow:
        cmds = []
        for t, v, w in odom:
            if (v, w) != self.last:
                cmds.append((float(t), float(v), float(w)))
                self.last = (v, w)
        rows = [
            (float(t), int(s), float(r), float(b))
            for t, s, r, b in sights
            if self.p.min_range_m <= r <= self.p.max_range_m
        ]
        return RawWindow(self.robot, tick, float(t_end), self.start, cmds, rows)

    def checkpoint(self) -> list | None:
        return None if self.last is None else list(self.last)

    def restore(self, last) -> None:
        self.last = None if last is None else (float(last[0]), float(last[1]))
