"""Decentralized cooperative EKF-SLAM: one robot's own filter, plus teammates' estimates.

Each robot runs its own EKF-SLAM (:class:`EkfSlam`) over its odometry and its landmark
sightings. Teammates publish their pose estimate with its 3x3 covariance (and their held
command, to bring it forward to the sighting's time). When this robot sees teammate j at
range r and bearing b, it fuses j's published position through the sighting.

Why split covariance intersection (Julier and Uhlmann; used for cooperative localization by
Li and Nashashibi, 2013): j's estimate and ours are correlated by an amount nobody tracks
(j may have fused a sighting of us a minute ago, and we both mapped the same landmarks), so
a Kalman update would count that shared information again each time; the filters would grow
confident without bound and then ignore their own landmarks. Split CI keeps the part known
to be independent — the range-bearing noise R of this sighting — as independent, and treats
our pose and j's position as of unknown correlation:

    P1 = P_pose / w,   R2 = H_j P_j H_j^T / (1 - w) + R,   w in (0, 1)

then a Kalman update of the pose with (P1, R2), w chosen to minimise the fused pose
covariance's determinant. For any true correlation the result is not overconfident. The
alternative, exchanging raw data with bookkeeping, is replica.py (``method = "replica"``,
the default): exact, ~0.5 kB/s per robot, but every agent carries the team's state; CI
costs one small message per publication and no team state, and loses accuracy.

Only the pose marginal is fused that way; the rest of the state (odometry calibration, map)
keeps its conditional distribution given the pose (its cross-covariance gain carries the
change over), as a Kalman update that observed only the pose would: x_r += A d,
P_rp = A P_pose', P_rr += A (P_pose' - P_pose) A^T with A = P_rp P_pose^-1. The joint stays
positive definite (its Schur complement is unchanged).

Teammates also publish their landmark maps (every ``map_period_s``): a landmark both have
mapped is fused by CI with the teammate's map-common error spread over its landmarks
(:meth:`CoopSlam.on_teammate_map`), one only the teammate has mapped is adopted.

Bytes (shared.messages, 6 significant digits): a TeamPoseEstimate is ~270 bytes of JSON,
one per 0.5 s of log; a TeamLandmarks ~35 bytes a landmark, one per 10 s: ~0.6 kB/s per
robot, whatever the team size (each robot publishes only its own).

Also here: the MR.CLAM command model of the single-robot runs (each logged (v, w) is
followed ``lag_s`` later and held until the next one), and a random walk of the landmark
positions, the stand-in the team filter uses for time-correlated sighting errors.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from shared.codec import check

from .geometry import range_bearing, wrap
from .slam import NR, EkfSlam, LandmarkInfo, SlamConfig


@dataclass(frozen=True)
class CoopConfig:
    """The cooperative estimator (and how MR.CLAM-like logs feed it); stds are 1 sigma."""

    # Delay between a logged command and the motion (MR.CLAM platform: 0.16-0.20 s).
    lag_s: float = 0.18
    # Range std at zero range and its growth per metre of range.
    range_std_m: float = 0.05
    range_std_per_m: float = 0.05
    # Bearing std of a sighting.
    bearing_std_rad: float = 0.025
    # Sightings outside [min, max] range are dropped (short-range tail, misreads).
    min_range_m: float = 0.3
    max_range_m: float = 7.0
    # Random walk of the landmark positions, m^2/s (0: none). The team filter's value.
    landmark_rw_m2_per_s: float = 1e-4
    # Heading noise while moving, rad/sqrt(s) (the team methods' measured value).
    rot_std_per_sqrt_s: float = 0.028
    # Fuse teammates' estimates (False: the single-robot filter).
    cooperative: bool = True
    # A teammate's estimate older than this (s of log time) is not fused.
    teammate_max_age_s: float = 1.5
    # Position variance added per second a teammate's estimate is brought forward (m^2/s).
    teammate_rw_m2_per_s: float = 0.01
    # Mahalanobis gate (2 dof) on a teammate sighting's innovation.
    teammate_gate_chi2: float = 13.8
    # Candidate weights w for split CI: this many, evenly spaced in (0, 1).
    ci_weights: int = 24
    # Publish the team estimate every this many seconds of log time.
    publish_period_s: float = 0.5
    # Each landmark of a teammate's map is taken with its covariance times the map's size
    # (its errors have a common part: rotation, shift; spread over the landmarks it is not
    # counted once per landmark).
    map_split: bool = True
    # Landmarks only a teammate has mapped enter this robot's map from its summary.
    adopt_landmarks: bool = True
    # Publish the landmark map summary every this many seconds of log time (landmarks do
    # not move; Dataset 6: every 2 s made the filters more overconfident than every 10 s).
    map_period_s: float = 10.0
    # "replica": every agent runs the team filter on every robot's raw data (replica.py,
    # centralized-equivalent; Dataset 6 mean ATE 0.143 m as the centralized filter);
    # "ci": this module's split covariance intersection (0.247 m), fewer bytes, no team state.
    method: str = "replica"
    # Replica: prior std of each robot's turn-rate bias while moving (the team filter's).
    turn_bias_std_radps: float = 0.01
    # Replica: a teammate whose data lag this many seconds of log behind is absent.
    absent_after_s: float = 2.0
    # Replica: late windows within this many seconds of the horizon are still fused; also
    # how much of its own history an agent serves to teammates that lost packets.
    lag_buffer_s: float = 120.0

    def __post_init__(self) -> None:
        check(self.method in ("replica", "ci"), "method", "must be 'replica' or 'ci'")
        for name, v in self.__dict__.items():
            if not isinstance(v, (bool, str)):
                check(math.isfinite(v) and v >= 0, name, "must be a finite number >= 0")
        check(self.max_range_m > self.min_range_m, "max_range_m", "must be > min_range_m")
        check(self.ci_weights >= 2, "ci_weights", "must be >= 2")
        check(self.bearing_std_rad > 0, "bearing_std_rad", "must be > 0")
        check(self.publish_period_s > 0, "publish_period_s", "must be > 0")
        check(self.map_period_s > 0, "map_period_s", "must be > 0")


def slam_config_for(cfg: CoopConfig) -> SlamConfig:
    """The EKF-SLAM settings on MR.CLAM with known correspondences (robust sightings: a wide
    gate and Huber weights), heading noise from ``cfg``."""
    return replace(
        SlamConfig(huber_chi2=4.0, gate_chi2=100.0, new_landmark_chi2=100.0),
        rot_std_per_sqrt_s=cfg.rot_std_per_sqrt_s,
    )


@dataclass(frozen=True)
class TeammateEstimate:
    """What a teammate published: its pose and covariance at t_s, its held command."""

    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    cov: np.ndarray  # 3x3
    v_mps: float = 0.0
    w_radps: float = 0.0

    def position_at(self, t_s: float, rw_m2_per_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and its 2x2 covariance brought forward to t_s on the held command."""
        dt = t_s - self.t_s
        th = self.theta_rad + 0.5 * self.w_radps * dt
        d = self.v_mps * dt
        u = np.array([math.cos(th), math.sin(th)])
        p = np.array([self.x_m, self.y_m]) + d * u
        J = np.array([[1.0, 0.0, -d * u[1]], [0.0, 1.0, d * u[0]]])
        P = J @ self.cov @ J.T + rw_m2_per_s * abs(dt) * np.eye(2)
        return p, P


def split_ci_weight(
    P_pose: np.ndarray, Hp: np.ndarray, R_dep: np.ndarray, R_ind: np.ndarray, n_weights: int
) -> tuple[float, np.ndarray, np.ndarray]:
    """(w, K, P_pose') of the split-CI update with the smallest det(P_pose').

    P_pose: our pose covariance (all of it of unknown correlation); R_dep: the sighting's
    covariance due to the teammate's estimate (unknown correlation); R_ind: the sighting's
    own noise (independent)."""
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    best_det = math.inf
    eye = np.eye(len(P_pose))
    for w in np.linspace(0.0, 1.0, n_weights + 2)[1:-1]:
        P1 = P_pose / w
        S = Hp @ P1 @ Hp.T + R_dep / (1.0 - w) + R_ind
        K = P1 @ Hp.T @ np.linalg.inv(S)
        Pn = (eye - K @ Hp) @ P1
        Pn = 0.5 * (Pn + Pn.T)
        det = float(np.linalg.det(Pn))
        if det < best_det:
            best_det, best = det, (float(w), K, Pn)
    assert best is not None  # n_weights >= 1 candidates, each with a finite determinant
    return best


def replace_marginal(ekf: EkfSlam, idx: np.ndarray, x_new: np.ndarray, P_new: np.ndarray) -> None:
    """Give ``ekf`` the marginal (x_new, P_new) over the states ``idx``; the rest of its
    state keeps its conditional distribution given them (see the module docstring)."""
    n, x, P = ekf.n, ekf._x, ekf._P
    rest = np.setdiff1d(np.arange(n), idx)
    Pss = P[np.ix_(idx, idx)]
    d = x_new - x[idx]
    if 2 in idx:  # the heading
        k = int(np.flatnonzero(idx == 2)[0])
        d[k] = wrap(float(d[k]))
    Prs = P[np.ix_(rest, idx)]
    A = np.linalg.solve(Pss, Prs.T).T  # len(rest) x len(idx)
    x[rest] += A @ d
    P[np.ix_(rest, rest)] += A @ (P_new - Pss) @ A.T
    cross = A @ P_new
    P[np.ix_(rest, idx)] = cross
    P[np.ix_(idx, rest)] = cross.T
    P[np.ix_(idx, idx)] = P_new
    x[idx] += d
    x[2] = wrap(float(x[2]))


def replace_pose_marginal(ekf: EkfSlam, x_pose: np.ndarray, P_pose: np.ndarray) -> None:
    replace_marginal(ekf, np.arange(3), x_pose, P_pose)


def ci_fuse(
    a: np.ndarray, A: np.ndarray, b: np.ndarray, B: np.ndarray, n_weights: int
) -> tuple[np.ndarray, np.ndarray, float]:
    """Covariance intersection of two estimates of one quantity (correlation unknown):
    P = (w A^-1 + (1-w) B^-1)^-1, x = P (w A^-1 a + (1-w) B^-1 b), w minimising det(P)."""
    Ai, Bi = np.linalg.inv(A), np.linalg.inv(B)
    ws = np.linspace(0.0, 1.0, n_weights + 2)[1:-1]
    info = ws[:, None, None] * Ai + (1.0 - ws)[:, None, None] * Bi  # all weights at once
    logdet = np.linalg.slogdet(info)[1]
    k = int(np.argmax(logdet))  # the largest information: the smallest det(P)
    best = (a, A, 1.0)
    if logdet[k] + np.linalg.slogdet(A)[1] > 0.0:  # better than our own estimate alone
        w = float(ws[k])
        P = np.linalg.inv(info[k])
        best = (P @ (w * Ai @ a + (1.0 - w) * Bi @ b), P, w)
    x, P, w = best
    return x, 0.5 * (P + P.T), w


class CoopSlam:
    """One robot's cooperative estimator over commands (v, w) and range-bearing sightings.

    Feed it in time order: :meth:`on_command` (a logged command at its log time),
    :meth:`on_sightings` (the sightings of one image), :meth:`on_teammate` (a teammate's
    published estimate, any time). ``records`` gets (t, x, y, theta, 3x3 cov upper
    triangle) after every command change and every image."""

    def __init__(
        self,
        cfg: CoopConfig,
        pose0: tuple[float, float, float],
        robot_subjects: frozenset[int],
        self_subject: int,
        scfg: SlamConfig | None = None,
    ):
        self.cfg = cfg
        self.ekf = EkfSlam(scfg or slam_config_for(cfg), *pose0)
        self.robot_subjects = robot_subjects
        self.self_subject = self_subject
        self.pending: deque[tuple[float, float, float]] = deque()  # (start time, v, w)
        self.t: float | None = None  # filter time (None: before the first command acts)
        self.v = self.w = 0.0
        self.teammates: dict[int, TeammateEstimate] = {}
        self.records: list[tuple[float, ...]] = []
        self.last_conditional = np.zeros((0, 2, 2))
        self.counts = {
            "landmark": 0,
            "teammate_fused": 0,
            "teammate_gated": 0,
            "teammate_stale": 0,
            "teammate_unknown": 0,
            "out_of_range": 0,
            "map_fused": 0,
            "map_gated": 0,
            "map_unknown": 0,
            "map_adopted": 0,
        }

    # -- motion -----------------------------------------------------------------------------
    def on_command(self, t_s: float, v_mps: float, w_radps: float) -> None:
        self.pending.append((t_s + self.cfg.lag_s, v_mps, w_radps))

    def _predict(self, t: float) -> None:
        if self.t is None or t <= self.t:
            return
        dt = t - self.t
        if self.v != 0.0 or self.w != 0.0:
            self.ekf.predict_velocity(self.v, self.w, dt)
        q = self.cfg.landmark_rw_m2_per_s * dt
        n = self.ekf.n
        if q > 0.0 and n > NR:
            j = np.arange(NR, n)
            self.ekf._P[j, j] += q
        self.t = t

    def advance(self, t_s: float) -> None:
        """Apply the commands that act before t_s, then hold the last one up to t_s."""
        changed = False
        while self.pending and self.pending[0][0] <= t_s:
            ts, v, w = self.pending.popleft()
            if self.t is None:
                self.t = ts
            self._predict(ts)
            self.v, self.w = v, w
            changed = True
        self._predict(t_s)
        if changed:
            self._record(t_s)

    # -- sightings --------------------------------------------------------------------------
    def meas_cov(self, r: float) -> np.ndarray:
        sr = self.cfg.range_std_m + self.cfg.range_std_per_m * r
        return np.diag([sr * sr, self.cfg.bearing_std_rad**2])

    def on_sightings(self, t_s: float, rows: list[tuple[int, float, float]]) -> None:
        """The sightings of one image at t_s: (subject, range, bearing) each."""
        self.advance(t_s)
        for subj, r, b in rows:
            if not self.cfg.min_range_m <= r <= self.cfg.max_range_m:
                self.counts["out_of_range"] += 1
                continue
            if subj in self.robot_subjects:
                if self.cfg.cooperative and subj != self.self_subject:
                    self._teammate(t_s, subj, r, b)
                continue
            self.ekf.observe(r, b, self.meas_cov(r), key=subj, t_s=t_s)
            self.counts["landmark"] += 1
        self._record(t_s)

    def on_teammate(self, subject: int, est: TeammateEstimate) -> None:
        old = self.teammates.get(subject)
        if old is None or est.t_s >= old.t_s:
            self.teammates[subject] = est

    def _teammate(self, t: float, subj: int, r: float, b: float) -> None:
        est = self.teammates.get(subj)
        if est is None:
            self.counts["teammate_unknown"] += 1
            return
        if abs(t - est.t_s) > self.cfg.teammate_max_age_s:
            self.counts["teammate_stale"] += 1
            return
        pj, Pj = est.position_at(t, self.cfg.teammate_rw_m2_per_s)
        if self.fuse_position(pj, Pj, r, b):
            self.counts["teammate_fused"] += 1
        else:
            self.counts["teammate_gated"] += 1

    def fuse_position(self, pj: np.ndarray, Pj: np.ndarray, r: float, b: float) -> bool:
        """Split-CI fusion of a sighting (r, b) of a point estimated at pj (cov Pj) by
        someone whose errors may be correlated with ours. False: gated out."""
        ekf = self.ekf
        x = ekf._x
        zhat, Hp, Hj = range_bearing(x[:3], pj)
        y = np.array([r - zhat[0], wrap(b - zhat[1])])
        P_pose = ekf.cov
        R_dep = Hj @ Pj @ Hj.T
        R_ind = self.meas_cov(r)
        S = Hp @ P_pose @ Hp.T + R_dep + R_ind
        if float(y @ np.linalg.solve(S, y)) > self.cfg.teammate_gate_chi2:
            return False
        _, K, Pn = split_ci_weight(P_pose, Hp, R_dep, R_ind, self.cfg.ci_weights)
        replace_pose_marginal(ekf, x[:3] + K @ y, Pn)
        return True

    def on_teammate_map(
        self, keys: list[int], xy: np.ndarray, cov: np.ndarray, own: np.ndarray | None = None
    ) -> None:
        """A teammate's landmark map: keys, positions (L x 2), covariances (L x 2 x 2). Each
        landmark this robot has mapped too is fused by covariance intersection (both maps
        were built in part from the same information), then the pose and the rest of the
        map follow their correlation with it. Landmarks only the teammate has mapped are
        adopted (``adopt_landmarks``).

        One CI per landmark. The teammate's landmark errors share a common part (its map's
        rotation and shift), which L separate fusions would otherwise take L times: each
        landmark's covariance M is split into its own part O (``own``: its covariance given
        the other landmarks of the message) and the common part M - O, which is spread over
        the map, L (M - O) + O. Measured on MR.CLAM Dataset 6 (known correspondences):
        without the split mean ATE 0.233 m but every robot overconfident (NEES 2.8-5.4);
        all of M times L: 0.258 m, NEES 1.3-1.9; the split: 0.242 m, NEES 1.2-1.5, within
        or below the 95 % intervals. A joint CI over the whole map (with its full covariance) forced each
        map's shape onto the others' (mean ATE 0.62 m). Adopted landmarks take the
        teammate's per-landmark covariance as it is (inflated too, mean ATE 0.41 m): once
        per landmark, before this robot has used it."""
        if not self.cfg.cooperative:
            return
        e = self.ekf
        new = []
        split = float(len(keys)) if self.cfg.map_split else 1.0
        for i, key in enumerate(keys):
            m, M = xy[i], cov[i] * split
            if own is not None:  # the common part spread over the map, the own part once
                M = split * (cov[i] - own[i]) + own[i]
            j = e.slot.get(int(key))
            if j is None:
                new.append(i)
                continue
            if not e.info[j].confirmed:
                self.counts["map_unknown"] += 1
                continue
            idx = np.array([NR + 2 * j, NR + 2 * j + 1])
            a = e._x[idx].copy()
            A = e._P[np.ix_(idx, idx)].copy()
            d = a - m
            if float(d @ np.linalg.solve(A + M, d)) > self.cfg.teammate_gate_chi2:
                self.counts["map_gated"] += 1
                continue
            x, P, w = ci_fuse(a, A, m, M, self.cfg.ci_weights)
            if w < 1.0:
                replace_marginal(e, idx, x, P)
                self.counts["map_fused"] += 1
        if new and self.cfg.adopt_landmarks:
            self._adopt([int(keys[i]) for i in new], xy[new], cov[new])

    def _adopt(self, keys: list[int], xy: np.ndarray, cov: np.ndarray) -> None:
        """Landmarks this robot has not seen yet enter its map at the teammate's estimate,
        uncorrelated with the rest (our pose has not used them); later map exchanges fuse
        them by CI like any other."""
        e = self.ekf
        n, k = e.n, 2 * len(keys)
        x = np.zeros(n + k)
        x[:n] = e._x[:n]
        x[n:] = xy.reshape(-1)
        P = np.zeros((n + k, n + k))
        P[:n, :n] = e._P[:n, :n]
        for i in range(len(keys)):
            P[n + 2 * i : n + 2 * i + 2, n + 2 * i : n + 2 * i + 2] = cov[i]
        e._x, e._P, e.n = x, P, n + k
        t = self.t or 0.0
        for key in keys:
            e.slot[key] = len(e.info)
            e.info.append(LandmarkInfo(key, t, t, e.cfg.confirm_hits, 0, True))
        self.counts["map_adopted"] += len(keys)

    def map_summary(self) -> tuple[list[int], np.ndarray, np.ndarray]:
        """This robot's confirmed landmarks: keys, positions (L x 2), covariances
        (L x 2 x 2): what it publishes."""
        e = self.ekf
        js = [j for j, inf in enumerate(e.info) if inf.confirmed]
        xy = np.array([e._x[NR + 2 * j : NR + 2 * j + 2] for j in js]).reshape(-1, 2)
        C = np.array([e._P[NR + 2 * j : NR + 2 * j + 2, NR + 2 * j : NR + 2 * j + 2] for j in js])
        C = 0.5 * (C + C.transpose(0, 2, 1)) if len(js) else np.zeros((0, 2, 2))
        self.last_conditional = self._conditional(js, C)
        return [e.info[j].key for j in js], xy, C

    def _conditional(self, js: list[int], C: np.ndarray) -> np.ndarray:
        """Each landmark's covariance given the other published landmarks: the part of its
        error that is its own (the rest is common to the map)."""
        e = self.ekf
        idx = np.array([k for j in js for k in (NR + 2 * j, NR + 2 * j + 1)], int)
        J = e._P[np.ix_(idx, idx)]
        out = C.copy()
        for i in range(len(js)):
            own = np.array([2 * i, 2 * i + 1])
            rest = np.setdiff1d(np.arange(len(idx)), own)
            if len(rest):
                B = J[np.ix_(own, rest)]
                c = C[i] - B @ np.linalg.solve(J[np.ix_(rest, rest)], B.T)
                out[i] = 0.5 * (c + c.T)
        return out

    def feed_window(
        self,
        commands: list[tuple[float, float, float]],
        sightings: list[tuple[float, int, float, float]],
        t_end: float,
    ) -> None:
        """One lockstep window: commands (t, v, w) and sightings (t, subject, range,
        bearing), each in time order, merged (a command before a sighting at the same
        time, rows of one time one image); then the filter brought to t_end."""
        i = j = 0
        while i < len(commands) or j < len(sightings):
            if j >= len(sightings) or (i < len(commands) and commands[i][0] <= sightings[j][0]):
                self.on_command(*commands[i])
                i += 1
                continue
            t = sightings[j][0]
            k = j
            while k < len(sightings) and sightings[k][0] == t:
                k += 1
            self.on_sightings(t, [(int(s), float(r), float(b)) for _, s, r, b in sightings[j:k]])
            j = k
        self.advance(t_end)

    # -- read-out ---------------------------------------------------------------------------
    def _record(self, t: float) -> None:
        e = self.ekf
        c = e.cov
        self.records.append(
            (t, e.x_m, e.y_m, e.theta_rad, c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2])
        )

    def estimate(self, t_s: float) -> TeammateEstimate:
        """What this robot publishes for its teammates (its command scaled by k_v, k_w)."""
        kv, kw = self.ekf.scales
        e = self.ekf
        return TeammateEstimate(t_s, e.x_m, e.y_m, e.theta_rad, e.cov, kv * self.v, kw * self.w)

    # -- checkpoint -------------------------------------------------------------------------
    def checkpoint(self) -> dict:
        e = self.ekf
        return {
            "t": self.t,
            "v": self.v,
            "w": self.w,
            "pending": [list(p) for p in self.pending],
            "x": e._x[: e.n].tolist(),
            "P": e._P[: e.n, : e.n].tolist(),
            "landmarks": [
                [i.key, i.first_seen_s, i.last_seen_s, i.hits, i.rejects, i.confirmed]
                for i in e.info
            ],
            "counts": dict(self.counts),
        }

    def restore(self, state: dict) -> None:
        e = self.ekf
        self.t, self.v, self.w = state["t"], float(state["v"]), float(state["w"])
        self.pending = deque((float(a), float(v), float(w)) for a, v, w in state["pending"])
        e._x = np.array(state["x"], float)
        e._P = np.ascontiguousarray(np.array(state["P"], float))
        e.n = len(e._x)
        e.info = [
            LandmarkInfo(int(k), f, ls, int(h), int(rj), bool(c))
            for k, f, ls, h, rj, c in state["landmarks"]
        ]
        e.slot = {inf.key: j for j, inf in enumerate(e.info)}
        self.counts.update(state.get("counts", {}))
