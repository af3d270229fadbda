"""Team EKF-SLAM on MR.CLAM: one filter over every robot's pose and odometry calibration
and the landmark map they share, fed with all robots' sightings in time order.

Why: a single robot's map is built in the frame of its first minute. Its heading error
before the landmarks are mapped rotates the whole map, and nothing it sees later undoes
that (Dataset 6: the single-robot EKF-SLAM maps have the right shape, 0.07-0.14 m after a
rigid fit, but are rotated by 0.02-0.16 rad; given ground-truth poses for its first 30 or
60 s the single-robot ATE drops from 0.44 to 0.29 or 0.24 m). The five robots start at
known poses and their early heading errors are independent; a shared map averages them,
and the robots' sightings of each other (15-28 % of the rows) tie their frames together
all the time. Causal: each sighting is used once, at its time; ground truth only gives
the start poses (as for every method) and the scores.

State per robot: x, y, theta, k_v (speed scale), k_w (turn-rate scale), bias (turn rate
added while moving, rad/s); then two entries per landmark, added at its first sighting
by any robot. Prediction: each robot's lagged, held commands (``segments``), runs of
identical commands merged into one exact arc. Motion noise grows with time while the
robot moves (none at standstill). Robots move independently, so each one's motion is
applied lazily, when one of its sightings (or a sighting of it) arrives: its own block
step by step, its cross terms with the rest of the state in one product per sighting.
Sightings: range-bearing to a landmark or to another robot's position, Huber-weighted,
gated, Joseph-form update. Unknown correspondences: a robot is still named by its barcode;
the landmark sightings of one robot at one instant are associated jointly, landmarks start
from confirmed candidates, duplicates merge and a lost robot cannot move the map
(team_assoc.py).
"""

from __future__ import annotations

import time

import numpy as np

from services.robot_agent.estimator.slam import SlamConfig
from services.robot_agent.estimator.team_ekf import (
    NB,
    RobotSlot,
    TeamFilter,
    range_model_of,
)
from shared.geometry import wrap, wrap_angle

from .data import RobotLog
from .rts import BlockTransition, rts_smooth
from .runs import (
    N_ROBOTS,
    MrclamConfig,
    Trajectory,
    initial_pose,
    segments,
    usable_measurements,
)
from .team_assoc import UnknownAssociation


def command_runs(log: RobotLog, lag_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(start times, v, w) of the held commands with consecutive identical ones merged;
    the last one acts for 0.015 s (as in ekf_slam). Returns one more time than commands."""
    ts, v, w = segments(log, lag_s)
    keep = np.r_[True, (v[1:] != v[:-1]) | (w[1:] != w[:-1])]
    return np.r_[ts[keep], ts[-1] + 0.015], v[keep], w[keep]


def _slot(base: int, log: RobotLog, cfg: MrclamConfig) -> RobotSlot:
    """One robot's slot with its whole command stream (the centralized filter has the logs)."""
    ts, v, w = command_runs(log, cfg.lag_s)
    return RobotSlot(base, ts, v, w, cfg.turn_bias_std_radps, range_model_of(cfg))


class TeamEkf(TeamFilter, UnknownAssociation):
    """The filter core (estimator/team_ekf.py) on whole logs, with the RTS store mode and
    unknown correspondences; ``_run`` drives it over a set of robot logs."""

    def __init__(
        self,
        logs: dict[int, RobotLog],
        cfgs: dict[int, MrclamConfig],
        scfg: SlamConfig,
        known: bool = True,
        landmark_rw_m2_per_s: float = 0.0,
        store: bool = False,
    ):
        self.ids = sorted(logs)
        robots = {n: _slot(NB * i, logs[n], cfgs[n]) for i, n in enumerate(self.ids)}
        starts = {n: tuple(initial_pose(logs[n], logs[n].odom[0, 0])) for n in self.ids}
        super().__init__(robots, starts, scfg, landmark_rw_m2_per_s, known)
        self._next_key = 1_000_000  # keys of landmarks found with unknown correspondences
        self.dead: list[int] = []  # state indices of merged-away landmarks (team_assoc.py)
        if not known:
            self._init_association()
        # store: keep what the RTS backward pass needs (see smooth); every cross term is
        # then kept current (not lazily), so that each stored instant holds a consistent
        # covariance (the estimates are the lazy filter's: same to the last digit here).
        self.store = store
        self._map_q = 0.0  # landmark variance added since the last stored instant
        if store:
            self.rec_x_pred: list = []
            self.rec_x_post: list = []
            self.rec_P_post: list = []
            self.rec_trans: list = []
            self.rec_robot_t: list = []
            self._open_instant(None)

    # -- stored instants (RTS) --------------------------------------------------------------
    def _open_instant(self, trans) -> None:
        """A new instant, predicted mean = the current state; its posterior is committed
        (_commit) when the next motion or augmentation is about to change the state."""
        self.rec_x_pred.append(self.x.copy())
        self.rec_trans.append(trans)
        self.rec_robot_t.append([r.t for r in self.robots.values()])

    def _commit(self) -> None:
        self.rec_x_post.append(self.x.copy())
        self.rec_P_post.append(self.P.copy())

    def _move(self, t: float, robots: list[RobotSlot]) -> None:
        """Store mode: the map's random walk to t and ``robots`` (the sighting's ends) to
        time t, every robot's cross terms applied, in a new instant (the open one committed
        first) if anything is to change. The other robots stay at their own last times, as
        in the lazy filter (same estimates): each instant holds every robot's pose at that
        robot's time."""
        active = [r for r in robots if r.t_first <= t <= r.t_last and r.t < t]
        ages = self.landmark_rw > 0.0 and self.slot and self.t_map is not None and t > self.t_map
        if not active and not ages:
            self._age_map(t)  # only starts the map's clock
            return
        self._commit()
        self._age_map(t)
        for r in active:
            self._advance(r, t)
        self._open_after_motion()

    def _open_after_motion(self) -> None:
        """The transition since the committed posterior: each moved robot's composite
        Jacobian and the noise it added (its predicted block minus the propagated posterior
        one), and the landmarks' random walk."""
        moved = {r.base: r.F.copy() for r in self.robots.values() if r.pending}
        self._sync_all(moved)
        P0 = self.rec_P_post[-1]
        Q = {}
        for b, F in moved.items():
            blk = slice(b, b + NB)
            Q[b] = self.P[blk, blk] - F @ P0[blk, blk] @ F.T
        self._open_instant(("motion", moved, Q, self._map_q))
        self._map_q = 0.0

    def transition(self, k: int) -> tuple[np.ndarray, np.ndarray] | BlockTransition:
        """(F, Q) from stored instant k - 1's posterior to instant k's prediction."""
        n0, n = len(self.rec_x_post[k - 1]), len(self.rec_x_pred[k])
        trans = self.rec_trans[k]
        if trans[0] == "aug":
            _, b, Jp, Qz = trans
            F = np.zeros((n, n0))
            F[:n0, :n0] = np.eye(n0)
            F[n0:, b : b + 3] = Jp
            Q = np.zeros((n, n))
            Q[n0:, n0:] = Qz
            return F, Q
        _, moved, Qr, map_q = trans
        return BlockTransition(moved, Qr, np.arange(NB * len(self.ids), n0), map_q)

    def _merge_states(self, a: int, b: int) -> None:
        """The landmarks at state indices a and b are one point: exact update x_a = x_b."""
        idx = np.array([a, a + 1, b, b + 1])
        H = np.hstack([np.eye(2), -np.eye(2)])
        P = self.P
        C = P[:, idx] @ H.T
        S = H @ C[idx] + 1e-9 * np.eye(2)
        K = C @ np.linalg.inv(S)
        self.x += K @ (self.x[idx[2:]] - self.x[idx[:2]])
        for r in self.robots.values():
            self.x[r.base + 2] = wrap(self.x[r.base + 2])
        KC = K @ C.T
        P += K @ S @ K.T - KC - KC.T
        P[...] = 0.5 * (P + P.T)

    def observe_frame(self, n: int, t: float, rows) -> None:
        """Unknown correspondences: robot n's landmark sightings ``rows`` ((barcode, range,
        bearing); the barcode is only recorded for scoring) at time t (team_assoc.py)."""
        r = self.robots[n]
        if not r.t_first <= t <= r.t_last:
            self.counts["skipped"] += len(rows)
            return
        self._before_event(t, [r])
        self._advance(r, t)
        self._sync(r)
        self.observe_landmarks(r, n, t, rows, r.meas_cov)
        self._record(r)

    # -- hooks of the core (estimator/team_ekf.py) --------------------------------------
    def _before_event(self, t: float, ends: list[RobotSlot]) -> None:
        if self.store:
            self._move(t, ends)
        else:
            self._age_map(t)

    def _before_augment(self, b: int, Jp: np.ndarray, Qz: np.ndarray):
        if not self.store:
            return None
        self._commit()  # augmentation is a transition of its own: [I; Jp] and Jz R Jz^T
        return ("aug", b, Jp, Qz)

    def _after_augment(self, trans) -> None:
        if self.store:
            self._open_instant(trans)

    def _robot_only(self, n: int, m: int):
        return self._lost_only(n, m)

    def _after_robot_sighting(self, n: int, m: int, t: float, ok: bool) -> None:
        if not self.known:  # an innovation of both poses (a refused one cannot say
            for k in (n, m):  # which of the two is wrong: both are told)
                if self.monitors[k].add(t, "accepted" if ok else "refused", self.last_nis):
                    self.robots[k].inflate = True

    def observe(self, n: int, t: float, subj: int, rng: float, brg: float, r_extra=None) -> None:
        r = self.robots[n]
        if subj > N_ROBOTS and not self.known and r.t_first <= t <= r.t_last:
            self._before_event(t, [r])
            self._advance(r, t)
            self._sync(r)
            R = r.meas_cov(rng)
            self.observe_landmarks(r, n, t, [(subj, rng, brg)], lambda _: R)
            self._record(r)
            return
        super().observe(n, t, subj, rng, brg, r_extra)

    def _lost_only(self, n: int, m: int):
        """A sighting between robots n and m when one of them is lost moves only the lost
        one(s): its pose must not pull a teammate or, through it, the map."""
        if self.known:
            return None
        lost = [k for k in (n, m) if self.monitors[k].lost]
        if not lost:
            return None
        return np.concatenate(
            [np.arange(self.robots[k].base, self.robots[k].base + 3) for k in lost]
        )

    def _landmark_d2(self, r: RobotSlot, obs) -> np.ndarray:
        """Squared Mahalanobis distance of each sighting ``obs`` ((range, bearing, R)) from
        robot r to every landmark (k x m); the predicted covariance is shared by the
        sightings of one instant, only R differs."""
        if not self.slot:
            return np.zeros((len(obs), 0))
        x, P, b = self.x, self.P, r.base
        j = np.fromiter(self.slot.values(), int)
        d = np.column_stack([x[j] - x[b], x[j + 1] - x[b + 1]])
        q = np.maximum(np.sum(d * d, axis=1), 1e-12)
        rr = np.sqrt(q)
        m = len(j)
        Hl = np.empty((m, 2, 2))
        Hl[:, 0, 0], Hl[:, 0, 1] = d[:, 0] / rr, d[:, 1] / rr
        Hl[:, 1, 0], Hl[:, 1, 1] = -d[:, 1] / q, d[:, 0] / q
        Hp = np.zeros((m, 2, 3))
        Hp[:, :, :2] = -Hl
        Hp[:, 1, 2] = -1.0
        Prl = np.stack([P[b : b + 3, j], P[b : b + 3, j + 1]], axis=2).transpose(1, 0, 2)
        Pll = np.empty((m, 2, 2))
        Pll[:, 0, 0], Pll[:, 0, 1] = P[j, j], P[j, j + 1]
        Pll[:, 1, 0], Pll[:, 1, 1] = P[j + 1, j], P[j + 1, j + 1]
        B = Hp @ Prl @ Hl.transpose(0, 2, 1)
        S0 = Hp @ P[b : b + 3, b : b + 3] @ Hp.transpose(0, 2, 1) + B + B.transpose(0, 2, 1)
        S0 += Hl @ Pll @ Hl.transpose(0, 2, 1)
        bear = np.arctan2(d[:, 1], d[:, 0]) - x[b + 2]
        out = np.empty((len(obs), m))
        self.last_logdet = np.empty((len(obs), m))  # log det S, for the one-sighting path
        for i, (rng, brg, R) in enumerate(obs):
            y = np.column_stack([rng - rr, (brg - bear + np.pi) % (2 * np.pi) - np.pi])
            S = S0 + R
            out[i] = np.einsum("mi,mi->m", y, np.linalg.solve(S, y[:, :, None])[:, :, 0])
            self.last_logdet[i] = np.log(S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0])
        return out

    def finish(self) -> None:
        if self.store:
            self._commit()
        for r in self.robots.values():
            self._advance(r, r.t_last)
            if not self.store:
                self._sync(r)
        if self.store:
            self._open_after_motion()
            self._commit()


def smooth(ekf: TeamEkf, filtered: dict[int, Trajectory]) -> dict[int, np.ndarray]:
    """RTS backward pass over a finished store-mode filter; returns each robot's smoothed
    records (t, x, y, theta, cxx, cxy, cyy) at the filter's record times.

    The pass runs over the stored instants (every sighting time with a change); a robot's
    pose in them is sampled at its own times (its sightings and those of it). Between two
    of them the records are the filter's prediction from the first; their smoothed value
    is that prediction plus the correction interpolated in time from (smoothed - posterior)
    at the first to (smoothed - predicted) at the second: exact at both ends, linear in
    between (for a heading random walk between two fixes, the smoothed correction is linear
    in time). Why not the same recursion per record: it needs each record's full
    cross-covariance row (n x n work for ~60 records a second per robot). Measured on
    Dataset 6: moving every robot to every sighting's time instead (denser samples, +1.5 s
    forward) gives the same smoothed ATE to 0.002 m. The smoothed covariance is interpolated
    the same way."""
    idx = {n: i for i, n in enumerate(ekf.ids)}
    n_inst = len(ekf.rec_x_post)
    xs = np.empty((n_inst, len(ekf.ids), 3))
    cs = np.empty((n_inst, len(ekf.ids), 3))
    bases = [ekf.robots[n].base for n in ekf.ids]

    def keep(k, x, P):
        for i, b in enumerate(bases):
            xs[k, i] = x[b : b + 3]
            cs[k, i] = P[b, b], P[b, b + 1], P[b + 1, b + 1]

    angles = np.array([b + 2 for b in bases])
    rts_smooth(ekf.rec_x_post, ekf.rec_P_post, ekf.rec_x_pred, ekf.transition, angles, keep)
    T = np.array(ekf.rec_robot_t)
    out = {}
    for n in ekf.ids:
        i, b = idx[n], ekf.robots[n].base
        post = np.array([x[b : b + 3] for x in ekf.rec_x_post])
        pred = np.array([x[b : b + 3] for x in ekf.rec_x_pred])
        tu, first = np.unique(T[:, i], return_index=True)
        last = np.r_[first[1:] - 1, n_inst - 1]
        dl = xs[last, i] - post[last]
        dr = xs[first, i] - pred[first]
        dl[:, 2], dr[:, 2] = wrap_angle(dl[:, 2]), wrap_angle(dr[:, 2])
        tr = filtered[n]
        t = tr.t
        j = np.clip(np.searchsorted(tu, t, side="right") - 1, 0, len(tu) - 1)
        j1 = np.minimum(j + 1, len(tu) - 1)
        span = tu[j1] - tu[j]
        w = np.where(span > 0, (t - tu[j]) / np.where(span > 0, span, 1.0), 0.0)
        w = np.clip(w, 0.0, 1.0)[:, None]
        inside = (t > tu[j]) & (j1 > j)
        d = np.where(inside[:, None], dl[j] + w * (dr[j1] - dl[j]), dl[j])
        c = np.where(
            inside[:, None],
            cs[last[j], i] + w * (cs[first[j1], i] - cs[last[j], i]),
            cs[last[j], i],
        )
        est = np.column_stack([tr.x, tr.y, tr.theta]) + d
        est[:, 2] = wrap_angle(est[:, 2])
        out[n] = np.column_stack([t, est, c])
    return out


def team_ekf_slam_rts(
    logs: dict[int, RobotLog],
    cfgs: dict[int, MrclamConfig],
    scfg: SlamConfig,
    known: bool = True,
    landmark_rw_m2_per_s: float = 0.0,
) -> tuple[dict[int, Trajectory], dict[int, Trajectory]]:
    """The team filter (as team_ekf_slam, in store mode) and its RTS smoothing: returns
    (filtered, smoothed) trajectories. The filtered ones' runtime is the forward pass; the
    smoothed ones' is forward + backward, and ``extra`` has the backward pass alone
    (``rts_s``, ``rts_cpu_s``), the stored instants and their bytes."""
    filtered, ekf = _run(logs, cfgs, scfg, known, landmark_rw_m2_per_s, store=True)
    t0, c0 = time.perf_counter(), time.thread_time()
    rows = smooth(ekf, filtered)
    cpu, wall = time.thread_time() - c0, time.perf_counter() - t0
    stored = sum(P.nbytes for P in ekf.rec_P_post) + sum(
        x.nbytes for x in (*ekf.rec_x_post, *ekf.rec_x_pred)
    )
    out = {}
    for n, tr in filtered.items():
        r = rows[n]
        extra = dict(tr.extra)
        extra.update(
            cpu_s=tr.extra["cpu_s"] + cpu,
            rts_s=wall,
            rts_cpu_s=cpu,
            instants=len(ekf.rec_x_post),
            stored_bytes=int(stored),
        )
        out[n] = Trajectory(
            r[:, 0], r[:, 1], r[:, 2], r[:, 3], tr.runtime_s + wall, extra, r[:, 4:7]
        )
    return filtered, out


def team_ekf_slam(
    logs: dict[int, RobotLog],
    cfgs: dict[int, MrclamConfig],
    scfg: SlamConfig,
    known: bool = True,
    landmark_rw_m2_per_s: float = 0.0,
) -> dict[int, Trajectory]:
    """Run the team filter over ``logs``; returns each robot's trajectory. Barcodes name
    the robots; ``known``: they name the landmarks too, else landmark sightings are
    associated by Mahalanobis distance (``scfg``'s gates, e.g. slam_config(False)).
    ``runtime_s`` and ``extra["cpu_s"]`` are the whole team's cost (every robot's entry
    carries the same numbers).

    ``landmark_rw_m2_per_s``: the landmarks' positions random-walk at this rate. The
    landmarks do not move; the walk stands in for sighting errors that are correlated over
    time (range and bearing biased per robot and landmark), which a filter that takes
    thousands of sightings as independent averages into a map far more certain than it is
    (Dataset 6: the landmarks' NEES is 12 at the end for 2 expected)."""
    return _run(logs, cfgs, scfg, known, landmark_rw_m2_per_s)[0]


def _run(logs, cfgs, scfg, known, landmark_rw_m2_per_s, store=False):
    t0, c0 = time.perf_counter(), time.thread_time()
    ekf = TeamEkf(logs, cfgs, scfg, known, landmark_rw_m2_per_s, store)
    rows = [
        (float(t), n, int(s), float(rg), float(bg))
        for n in ekf.ids
        for t, s, rg, bg in usable_measurements(logs[n], cfgs[n], cooperative=True)
    ]
    rows.sort(key=lambda e: e[0])  # stable: same-time rows keep robot order
    i = 0
    while i < len(rows):
        t, n, s, rg, bg = rows[i]
        if known or s <= N_ROBOTS:
            ekf.observe(n, t, s, rg, bg)
            i += 1
            continue
        j = i + 1  # one robot's landmark sightings at one instant are associated together
        while j < len(rows) and rows[j][0] == t and rows[j][1] == n and rows[j][2] > N_ROBOTS:
            j += 1
        ekf.observe_frame(n, t, [(e[2], e[3], e[4]) for e in rows[i:j]])
        i = j
    ekf.finish()
    cpu, wall = time.thread_time() - c0, time.perf_counter() - t0
    lm = {int(k): [float(a) for a in ekf.x[j : j + 2]] for k, j in ekf.slot.items()}
    out = {}
    for n, r in ekf.robots.items():
        rec = np.array(r.rec)
        b = r.base
        kv, kw, bias = (float(a) for a in ekf.x[b + 3 : b + 6])
        extra = {
            "cpu_s": cpu,
            "speed_scale": kv,
            "turn_scale": kw,
            "calibration": (kv, kw, bias),
            "landmarks": len(lm),
            "counts": dict(ekf.counts),
            "robot_sightings": {
                "used": ekf.counts["robot"],
                "rejected": ekf.counts["robot_rejected"],
            },
            "landmark_map": lm,
            "team": list(ekf.ids),
            "nll_per_sighting": ekf.nll / max(ekf.nll_count, 1),
        }
        if not known:
            t_end = float(rec[-1, 0]) if len(rec) else 0.0
            extra["monitor"] = ekf.monitors[n].summary(t_end)
            extra["association"] = [a[1:] for a in ekf.assoc if a[0] == n]
            extra["merges"] = list(ekf.merges)
        out[n] = Trajectory(rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 3], wall, extra, rec[:, 4:7])
    return out, ekf
