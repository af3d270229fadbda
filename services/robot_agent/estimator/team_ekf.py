"""The team EKF-SLAM's filter core: one filter over every robot's pose and odometry
calibration and the landmark map they share, fed with all robots' sightings in time order.

Pure (no I/O, no zenoh). Two users: the centralized filter on whole MR.CLAM logs
(evaluation/mrclam/team.py adds its store mode for RTS and unknown correspondences) and
each agent's replica of it (replica.py), fed with every robot's raw data as it arrives;
both run this code, so the replica gives the centralized filter's numbers.

State per robot: x, y, theta, k_v (speed scale), k_w (turn-rate scale), bias (turn rate
added while moving, rad/s); then two entries per landmark, added at its first sighting
by any robot. Prediction: each robot's lagged, held commands, runs of identical commands
merged into one exact arc; motion noise grows with time while the robot moves (none at
standstill). Robots move independently, so each one's motion is applied lazily, when one
of its sightings (or a sighting of it) arrives: its own block step by step, its cross
terms with the rest of the state in one product per sighting. Sightings: range-bearing to
a landmark or to another robot's position, Huber-weighted, gated, Joseph-form update.
A robot's command stream can grow while the filter runs (``RobotSlot.append``): the last
command is held until the next one is known, which gives the same motion as the whole
stream as long as no sighting after the next command's start is fused before it is known.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import wrap
from .slam import SlamConfig

NB = 6  # per-robot block: x, y, theta, k_v, k_w, bias
_EYE = np.eye(NB)  # copied, not rebuilt: np.eye costs more than a copy in the motion loop
MAX_ROBOT_SUBJECT = 5  # MR.CLAM: subjects 1-5 are robots, the others landmarks


class RobotSlot:
    """One robot's slot in the team state and its command stream: command k (v[k], w[k])
    acts on [ts[k], ts[k + 1]); ts has one more entry than v (the last command's end)."""

    def __init__(
        self,
        base: int,
        ts,
        v,
        w,
        turn_bias_std_radps: float,
        range_model: tuple[float, float, float],
    ):
        self.base = base
        self.ts, self.v, self.w = ts, v, w
        self.turn_bias_std = turn_bias_std_radps
        self.range_model = range_model  # range std at 0 m, its growth per m, bearing std
        self.k = 0  # current command
        self.t = float(ts[0]) if len(ts) else math.inf
        self.F = _EYE.copy()  # motion Jacobian not yet applied to the cross terms
        self.pending = False
        self.inflate = False  # lost (unknown correspondences): widen the pose at the next step
        self.rec: list[tuple] = []

    @property
    def t_first(self) -> float:
        return float(self.ts[0]) if len(self.ts) else math.inf

    @property
    def t_last(self) -> float:
        return float(self.ts[-1]) if len(self.ts) else -math.inf

    def append(self, t: float, v: float, w: float) -> None:
        """A growing stream (lists, last entry of ts = +inf: the last command is held): the
        command (v, w) from t on; a repeat of the last one is merged into it."""
        if self.v and v == self.v[-1] and w == self.w[-1]:
            return
        if not self.ts:
            self.ts.append(t)
            self.t = t
        else:
            self.ts[-1] = t
        self.v.append(v)
        self.w.append(w)
        self.ts.append(math.inf)

    def meas_cov(self, rng: float) -> np.ndarray:
        r0, r1, b = self.range_model
        sr = r0 + r1 * rng
        return np.diag([sr * sr, b**2])


def range_model_of(cfg) -> tuple[float, float, float]:
    """(range_std_m, range_std_per_m, bearing_std_rad) of a config that has those fields."""
    return (cfg.range_std_m, cfg.range_std_per_m, cfg.bearing_std_rad)


class TeamFilter:
    """The filter over ``robots`` (subject -> RobotSlot, bases 0, 6, 12, ... in order)."""

    store = False  # evaluation's RTS store mode (team.py) sets it

    def __init__(
        self,
        robots: dict[int, RobotSlot],
        starts: dict[int, tuple[float, float, float]],
        scfg: SlamConfig,
        landmark_rw_m2_per_s: float = 0.0,
        known: bool = True,
    ):
        self.scfg = scfg
        # Random walk of the landmark positions (m^2/s), a stand-in for sighting errors that
        # are correlated over time (see evaluation/mrclam/team.py team_ekf_slam).
        self.landmark_rw = landmark_rw_m2_per_s
        self.t_map: float | None = None  # time up to which the map's random walk is applied
        self.known = known
        self.ids = sorted(robots)
        self.robots = robots
        n0 = NB * len(self.ids)
        self.x = np.zeros(n0)
        self.P = np.zeros((n0, n0))
        for n in self.ids:
            r = robots[n]
            b = r.base
            self.x[b : b + 3] = starts[n]
            self.x[b + 3 : b + 6] = 1.0, 1.0, 0.0
            self.P[b : b + 3, b : b + 3] = np.diag([0.02**2, 0.02**2, 0.01**2])
            self.P[b + 3, b + 3] = scfg.speed_scale_std**2
            self.P[b + 4, b + 4] = scfg.turn_scale_std**2
            self.P[b + 5, b + 5] = r.turn_bias_std**2
        self.slot: dict[int, int] = {}  # landmark subject -> state index
        self.nll = 0.0  # see _update
        self.nll_count = 0
        self.counts = {
            "landmark": 0,
            "robot": 0,
            "new": 0,
            "rejected": 0,
            "robot_rejected": 0,
            "ambiguous": 0,
            "skipped": 0,
        }
        self.last_nis = float("nan")
        self._map_q = 0.0  # landmark variance added since the store mode's last instant

    # -- hooks (evaluation's store mode and unknown correspondences) ----------------------
    def _before_event(self, t: float, ends: list[RobotSlot]) -> None:
        self._age_map(t)

    def _before_augment(self, b: int, Jp: np.ndarray, Qz: np.ndarray):
        return None

    def _after_augment(self, trans) -> None:
        pass

    def _robot_only(self, n: int, m: int):
        """State indices a robot-robot sighting may change (None: all)."""
        return None

    def _after_robot_sighting(self, n: int, m: int, t: float, ok: bool) -> None:
        pass

    # -- motion -----------------------------------------------------------------------------
    def _step(self, r: RobotSlot, v: float, w: float, dt: float) -> None:
        if dt <= 0.0 or (v == 0.0 and w == 0.0):
            return  # standing still: no motion, no motion noise
        x, b, s = self.x, r.base, self.scfg
        a = (x[b + 4] * w + x[b + 5]) * dt
        half = 0.5 * a
        sk = math.sin(half) / half if abs(half) > 1e-9 else 1.0
        d = x[b + 3] * v * dt * sk
        th = x[b + 2]
        c, sn = math.cos(th + half), math.sin(th + half)
        x[b] += d * c
        x[b + 1] += d * sn
        x[b + 2] = wrap(th + a)
        F = _EYE.copy()
        F[0, 2], F[1, 2] = -d * sn, d * c
        F[0, 3], F[1, 3] = v * dt * sk * c, v * dt * sk * sn
        F[2, 4], F[2, 5] = w * dt, dt
        # Half the heading change steers the chord (sinc's derivative neglected).
        F[0, 4], F[1, 4] = -0.5 * d * sn * w * dt, 0.5 * d * c * w * dt
        F[0, 5], F[1, 5] = -0.5 * d * sn * dt, 0.5 * d * c * dt
        Q = np.zeros((NB, NB))
        q = s.trans_std_per_sqrt_s**2 * dt + s.trans_std_per_sqrt_m**2 * abs(d)
        Q[0, 0] = Q[1, 1] = q
        Q[2, 2] = s.rot_std_per_sqrt_s**2 * dt + s.rot_std_per_sqrt_rad**2 * abs(a)
        # Calibration random walks, only for states that are estimated (prior std > 0).
        rw = s.scale_rw_per_sqrt_s**2 * dt
        Q[3, 3] = rw if s.speed_scale_std > 0.0 else 0.0
        Q[4, 4] = rw if s.turn_scale_std > 0.0 else 0.0
        Q[5, 5] = 1e-4 * rw if r.turn_bias_std > 0.0 else 0.0
        if r.inflate:  # just lost: let the next sightings pull the pose back (a transition,
            r.inflate = False  # so the RTS store mode records it like any motion noise)
            Q[0, 0] += s.lost_inflate_m**2
            Q[1, 1] += s.lost_inflate_m**2
            Q[2, 2] += s.lost_inflate_rad**2
        blk = slice(b, b + NB)
        self.P[blk, blk] = F @ self.P[blk, blk] @ F.T + Q
        r.F = F @ r.F
        r.pending = True

    def _advance(self, r: RobotSlot, t: float) -> None:
        """Apply r's commands up to time t (its own block only; see _sync)."""
        while r.t < t and r.k < len(r.v):
            t_end = min(float(r.ts[r.k + 1]), t)
            self._step(r, r.v[r.k], r.w[r.k], t_end - r.t)
            r.t = t_end
            if t_end >= r.ts[r.k + 1]:
                r.k += 1
                self._record(r)
        r.t = max(r.t, t)

    def _sync_all(self, moved: dict[int, np.ndarray]) -> None:
        """_sync of every robot in ``moved`` (base -> pending Jacobian) at once: the robots'
        rows and columns times the block-diagonal Jacobian, their own (already propagated)
        blocks kept."""
        if not moved:
            return
        m, P = NB * len(self.ids), self.P
        F = np.eye(m)
        for b, Fb in moved.items():
            F[b : b + NB, b : b + NB] = Fb
        own = {b: P[b : b + NB, b : b + NB].copy() for b in moved}
        P[:m, :] = F @ P[:m, :]
        P[:, :m] = P[:, :m] @ F.T
        for b, blk in own.items():
            P[b : b + NB, b : b + NB] = blk
        for r in self.robots.values():
            r.F = _EYE.copy()
            r.pending = False

    def _sync(self, r: RobotSlot) -> None:
        """Apply r's accumulated motion Jacobian to its cross terms with the rest."""
        if not r.pending:
            return
        b, n = r.base, len(self.x)
        other = np.r_[0:b, b + NB : n]
        blk = slice(b, b + NB)
        cross = r.F @ self.P[blk, other]
        self.P[blk, other] = cross
        self.P[other, blk] = cross.T
        r.F = _EYE.copy()
        r.pending = False

    def _record(self, r: RobotSlot) -> None:
        b, P = r.base, self.P
        r.rec.append((r.t, *self.x[b : b + 3], P[b, b], P[b, b + 1], P[b + 1, b + 1]))

    # -- sightings --------------------------------------------------------------------------
    def _add_landmark(self, r: RobotSlot, subj: int, rng: float, brg: float, R: np.ndarray):
        b, n = r.base, len(self.x)
        a = self.x[b + 2] + brg
        c, s = math.cos(a), math.sin(a)
        Jp = np.array([[1.0, 0.0, -rng * s], [0.0, 1.0, rng * c]])
        Jz = np.array([[c, -rng * s], [s, rng * c]])
        trans = self._before_augment(b, Jp, Jz @ R @ Jz.T)
        self.x = np.r_[self.x, self.x[b] + rng * c, self.x[b + 1] + rng * s]
        P = np.zeros((n + 2, n + 2))
        P[:n, :n] = self.P
        cross = Jp @ self.P[b : b + 3, :n]
        P[n:, :n] = cross
        P[:n, n:] = cross.T
        P[n:, n:] = Jp @ self.P[b : b + 3, b : b + 3] @ Jp.T + Jz @ R @ Jz.T
        self.P = P
        self.slot[subj] = n
        self.counts["new"] += 1
        self._after_augment(trans)

    def _update(self, b: int, j: int, rng: float, brg: float, R: np.ndarray, only=None) -> bool:
        """Range-bearing from the robot at state index b to the point at index j; ``only``:
        state indices that may change (a Schmidt update: zero gain elsewhere; the Joseph
        form below holds for any gain). The NIS is left in ``last_nis``."""
        x, P, s = self.x, self.P, self.scfg
        dx, dy = x[j] - x[b], x[j + 1] - x[b + 1]
        q = max(dx * dx + dy * dy, 1e-12)
        rr = math.sqrt(q)
        y = np.array([rng - rr, wrap(brg - (math.atan2(dy, dx) - x[b + 2]))])
        idx = np.array([b, b + 1, b + 2, j, j + 1])
        H = np.array(
            [[-dx / rr, -dy / rr, 0.0, dx / rr, dy / rr], [dy / q, -dx / q, -1.0, -dy / q, dx / q]]
        )
        C = P[:, idx] @ H.T  # P H^T
        HPH = H @ C[idx]
        S = HPH + R
        nis = float(y @ np.linalg.solve(S, y))
        self.last_nis = nis
        # Predictive negative log-likelihood of the sightings, NIS capped (robust): a
        # ground-truth-free score of the noise models (as EkfSlam.nll).
        cap = s.huber_chi2 if s.huber_chi2 > 0.0 else 9.0
        self.nll += 0.5 * (min(nis, cap) + math.log(max(float(np.linalg.det(S)), 1e-300)))
        self.nll_count += 1
        if nis > s.gate_chi2:
            self.counts["rejected"] += 1
            return False
        if s.huber_chi2 > 0.0 and nis > s.huber_chi2:
            S = HPH + R * math.sqrt(nis / s.huber_chi2)  # M-estimator weight
        K = C @ np.linalg.inv(S)
        if only is not None:
            keep = np.zeros(len(K), bool)
            keep[only] = True
            K[~keep] = 0.0
        self.x += K @ y
        for r in self.robots.values():
            x[r.base + 2] = wrap(x[r.base + 2])
        # Joseph form (I - KH) P (I - KH)^T + K R K^T, expanded for the sparse H.
        KC = K @ C.T
        P += K @ S @ K.T - KC - KC.T
        P[...] = 0.5 * (P + P.T)
        return True

    def _age_map(self, t: float) -> None:
        """Add the landmarks' random walk up to time t (on their variances only)."""
        if self.t_map is not None and t > self.t_map and self.slot and self.landmark_rw > 0.0:
            j = np.fromiter(self.slot.values(), int)
            q = self.landmark_rw * (t - self.t_map)
            self.P[j, j] += q
            self.P[j + 1, j + 1] += q
            self._map_q += q
        self.t_map = t if self.t_map is None else max(self.t_map, t)

    def observe(self, n: int, t: float, subj: int, rng: float, brg: float, r_extra=None) -> None:
        """Robot n's sighting of ``subj`` (a landmark, or a robot if <= MAX_ROBOT_SUBJECT)
        at range ``rng``, bearing ``brg`` at time t; ``r_extra`` is added to its noise."""
        r = self.robots[n]
        if not r.t_first <= t <= r.t_last:
            self.counts["skipped"] += 1
            return
        ends = [r] + ([self.robots[subj]] if subj in self.robots and subj != n else [])
        self._before_event(t, ends)
        self._advance(r, t)
        self._sync(r)
        R = r.meas_cov(rng) if r_extra is None else r.meas_cov(rng) + r_extra
        if subj > MAX_ROBOT_SUBJECT:
            if subj not in self.slot:
                self._add_landmark(r, subj, rng, brg, R)
                return
            if self._update(r.base, self.slot[subj], rng, brg, R):
                self.counts["landmark"] += 1
        else:
            o = self.robots.get(subj)
            if o is None or subj == n or not o.t_first <= t <= o.t_last:
                self.counts["skipped"] += 1
                return
            self._advance(o, t)
            self._sync(o)
            ok = self._update(r.base, o.base, rng, brg, R, only=self._robot_only(n, subj))
            self.counts["robot" if ok else "robot_rejected"] += 1
            self._after_robot_sighting(n, subj, t, ok)
        self._record(r)
