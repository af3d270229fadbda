"""EKF-SLAM with structured, block-sparse updates.

State: robot pose (x, y, theta), three odometry calibration factors (forward speed scale
k_v, turn-rate scale k_w and its left/right asymmetry a: left turns scale by k_w + a, right
turns by k_w - a; wheeled and legged platforms alike turn asymmetrically, and under a
wiggling command the asymmetry is a steady heading drift), estimated online from the data itself,
then three inertial-heading states: the inertial unit's yaw offset b (its yaw reads theta + b),
the offset's drift rate b' and the odometry's heading drift per metre walked c (all optional:
a zero prior std keeps them fixed at 0, and the filter then behaves as without them), then two
entries per landmark, added as landmarks are first seen. Storage is exactly n x n and reallocated only when a landmark is added or removed.

Cost: a prediction touches the 5x5 robot block and the robot rows of the cross terms
(O(n)). A landmark update forms P H^T from the 5 relevant columns (O(n)) and applies the
Joseph-form covariance update as one rank-4 product, P <- P - U W U^T with U = [K, P H^T]
and W = [[-S, I], [I, 0]]; that is algebraically the Joseph form
(I - K H) P (I - K H)^T + K R K^T for the sparse H, without forming an n x n (I - K H).
The rank-4 product is O(n^2) in flops but a single BLAS call; at 200 landmarks it costs a
fraction of a millisecond (benchmarks/ekf.py measures it).

Landmarks are tentative until confirmed by ``confirm_hits`` accepted sightings; a tentative
landmark not confirmed within ``tentative_timeout_s`` or that keeps refusing sightings is
removed, so the state stays bounded.

Unknown correspondences (``observe_frame``): joint compatibility over one instant's sightings,
chi-square gates, likelihood-ratio ambiguity, merging and failure detection from
association.py (which the team filter of evaluation/mrclam/team_assoc.py shares).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import cast

import numpy as np
from scipy.linalg import blas

from shared.codec import check

from .association import (
    AssociationConfig,
    FailureMonitor,
    JointModel,
    MonitorConfig,
    ambiguous,
    chi2_gate,
    jcbb,
    joint_rivals,
    merge_test,
    unmapped,
)
from .geometry import landmark_from_range_bearing, range_bearing, wrap

NR = 9  # robot block: x, y, theta, k_v, k_w, a (turn scale k_w + a left, k_w - a right),
#        b (inertial yaw offset), b' (its drift rate, rad/s), c (odometry heading drift, rad/m)
IB, IBD, IC = 6, 7, 8


@dataclass(frozen=True)
class SlamConfig:
    """Noise and bookkeeping of :class:`EkfSlam`; standard deviations are 1 sigma."""

    # Forward error per metre of (scaled) travel.
    trans_noise_frac: float = 0.05
    # Lateral error per metre of travel.
    lateral_noise_frac: float = 0.03
    # Heading error per radian turned.
    rot_noise_frac: float = 0.05
    # Heading error per metre travelled.
    rot_per_m_rad: float = 0.03
    # Translation noise growing with time (unmodelled acceleration, command response), m/sqrt(s).
    trans_std_per_sqrt_s: float = 0.02
    # Heading noise growing with time, rad/sqrt(s).
    rot_std_per_sqrt_s: float = 0.02
    # False: the two time-growing terms above count only time with a non-zero motion
    # increment (a robot commanded to stand still does not move: at standstill a wheeled
    # base's pose does not random-walk, and minutes of inflated covariance make landmarks
    # indistinguishable). True keeps them at standstill too (a legged robot sways).
    time_noise_while_still: bool = True
    # Heading random walk per sqrt(radian turned): unlike the per-step fractions above it does
    # not shrink when the same motion arrives in more, smaller increments (rate invariant).
    rot_std_per_sqrt_rad: float = 0.0
    # Translation random walk per sqrt(metre travelled), rate invariant.
    trans_std_per_sqrt_m: float = 0.0
    # Initial std of the forward-speed scale k_v (starts at 1.0); 0 keeps it fixed at 1.
    speed_scale_std: float = 0.15
    # Initial std of the turn-rate scale k_w (starts at 1.0); 0 keeps it fixed at 1.
    turn_scale_std: float = 0.2
    # Initial std of the left/right turn-scale asymmetry a (starts at 0); 0 keeps it at 0.
    turn_asym_std: float = 0.05
    # Initial std of the inertial unit's yaw offset b; 0 treats its yaw as absolute (b = 0).
    yaw_bias_std_rad: float = 0.0
    # Initial std of the offset's drift rate b' (rad/s); 0 keeps it at 0.
    yaw_drift_std_radps: float = 0.0
    # Random walk of the offset, rad/sqrt(s) (applied with the time between yaw measurements).
    yaw_bias_rw_rad_per_sqrt_s: float = 0.0
    # Initial std of the odometry's heading drift per metre walked c (rad/m); 0 keeps it at 0.
    heading_drift_std_rad_per_m: float = 0.0
    # Random walk of the scales per sqrt(second) (lets them follow battery, floor, wear).
    scale_rw_per_sqrt_s: float = 2e-4
    # Random walk of every landmark's position, m^2 per second of prediction: the landmarks do
    # not move; it stands in for sighting errors that are correlated over time (a biased
    # range of one landmark from one side), which a white-noise model counts as new evidence
    # at every frame (overconfidence). 0: landmarks are static. O(n) per prediction.
    landmark_rw_m2_per_s: float = 0.0
    # Default range std of a range-bearing sighting.
    range_std_m: float = 0.1
    # Default bearing std of a range-bearing sighting.
    bearing_std_rad: float = 0.02
    # Timing uncertainty of a sighting against the odometry, s (the command-to-motion lag is
    # known only to a few hundredths of a second, and a camera frame's time stamp jitters):
    # the sighting's covariance gains J J^T t^2, J = d(range, bearing)/dt at the current
    # velocity, so sightings taken while turning fast count for less. 0 disables.
    timing_std_s: float = 0.0
    # Std of an absolute yaw measurement (inertial unit).
    yaw_meas_std_rad: float = 0.02
    # Mahalanobis gate (chi-square, 2 dof) to accept a sighting of a landmark (99.9 %).
    gate_chi2: float = 13.8
    # Huber threshold on the Mahalanobis distance squared of a landmark sighting: beyond it
    # the sighting's covariance is inflated by sqrt(NIS / huber_chi2) (an M-estimator weight)
    # instead of taking it at face value; 0 disables. A robust update degrades gracefully
    # where a hard gate has a cliff (one refused sighting changes the whole run).
    huber_chi2: float = 0.0
    # Gauss-Newton iterations of a landmark sighting's update (iterated EKF): 1 is the plain
    # EKF; more re-linearise range and bearing at the updated pose and landmark, which matters
    # when the heading is uncertain (a landmark 5 m away, heading std 0.3 rad: 1.5 m lateral).
    iterations: int = 1
    # Unknown correspondences: a sighting farther than this from every landmark is new.
    new_landmark_chi2: float = 40.0
    # observe_frame: landmarks whose predicted bearing std exceeds this are neither matched nor
    # counted as far from a sighting (which is then ignored); 0 disables.
    max_assoc_bearing_std_rad: float = 0.0
    # False: sightings of a tentative landmark update only that landmark (delayed use: a
    # landmark from one sighting at an uncertain heading must not swing the robot around).
    tentative_updates_pose: bool = True
    # Accepted sightings that confirm a tentative landmark.
    confirm_hits: int = 3
    # A tentative landmark not confirmed within this time is removed.
    tentative_timeout_s: float = 20.0
    # Consecutive refused sightings after which a tentative landmark is re-initialised.
    reinit_rejects: int = 3
    # Sightings of confirmed landmarks refused in a row (gate) after which the robot is taken
    # to be lost rather than the sightings wrong: the pose covariance is inflated.
    lost_after_rejects: int = 0
    # Heading and position std added to the pose when the robot is taken to be lost.
    lost_inflate_rad: float = 0.3
    lost_inflate_m: float = 0.3
    # observe_frame (unknown correspondences): joint compatibility, chi-square gates, merging
    # (association.py) and failure detection; used only by observe_frame.
    association: AssociationConfig = field(default_factory=AssociationConfig)
    monitor: MonitorConfig = field(default_factory=MonitorConfig)
    # Hard cap on landmarks in the state (new ones are refused beyond it).
    max_landmarks: int = 500
    # Floor kept on the covariance diagonal whenever P is symmetrised.
    min_var: float = 1e-12
    # Full symmetrisation of P every this many updates (O(n^2); the rank-4 update itself
    # is symmetric up to round-off, ~1e-12 relative). Read-outs symmetrise their block.
    symmetrize_every: int = 8

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if isinstance(v, AssociationConfig | MonitorConfig):
                continue  # validated by their own __post_init__
            check(math.isfinite(v) and v >= 0, name, "must be a finite number >= 0")
        for name in ("range_std_m", "bearing_std_rad", "yaw_meas_std_rad", "gate_chi2"):
            check(getattr(self, name) > 0, name, "must be > 0")
        check(self.new_landmark_chi2 >= self.gate_chi2, "new_landmark_chi2", "must be >= gate_chi2")
        check(self.confirm_hits >= 1, "confirm_hits", "must be >= 1")
        check(self.iterations >= 1, "iterations", "must be >= 1")


@dataclass
class LandmarkInfo:
    """Bookkeeping of one landmark in the state."""

    key: int  # caller's id (known correspondences) or an allocated one
    first_seen_s: float
    last_seen_s: float
    hits: int = 1
    rejects: int = 0  # consecutive refused sightings
    confirmed: bool = False


@dataclass
class ObserveResult:
    """What :meth:`EkfSlam.observe` did with a sighting."""

    status: str  # "updated", "new", "reinit", "rejected", "ambiguous", "full"
    key: int | None = None
    nis: float = float("nan")
    extra: dict = field(default_factory=dict)


class EkfSlam:
    """EKF-SLAM over pose + odometry scales + point landmarks (range-bearing)."""

    def __init__(
        self,
        cfg: SlamConfig,
        x_m: float,
        y_m: float,
        theta_rad: float,
        pose_std=(0.02, 0.02, 0.01),
        scales=(1.0, 1.0, 0.0),
        scale_std_factor=1.0,
        heading_drift_rad_per_m: float = 0.0,
    ):
        """``scales``: initial (k_v, k_w, a), e.g. from an earlier calibration; their prior
        stds are the config's times ``scale_std_factor``. ``heading_drift_rad_per_m``: initial
        value of the odometry heading drift state c (its prior std is the config's)."""
        self.cfg = cfg
        self._x = np.zeros(NR)
        self._P = np.zeros((NR, NR))  # C-contiguous, exactly n x n (BLAS updates it in place)
        self._since_sym = 0
        self._x[:6] = [x_m, y_m, wrap(theta_rad), *scales]
        self._x[IC] = heading_drift_rad_per_m
        self._P[:3, :3] = np.diag(np.square(np.asarray(pose_std, float)))
        f2 = scale_std_factor**2
        self._P[3, 3] = cfg.speed_scale_std**2 * f2
        self._P[4, 4] = cfg.turn_scale_std**2 * f2
        self._P[5, 5] = cfg.turn_asym_std**2 * f2
        self._P[IB, IB] = cfg.yaw_bias_std_rad**2
        self._P[IBD, IBD] = cfg.yaw_drift_std_radps**2
        self._P[IC, IC] = cfg.heading_drift_std_rad_per_m**2
        self._reject_streak = 0
        self.n = NR
        self.info: list[LandmarkInfo] = []
        self.slot: dict[int, int] = {}
        self._next_key = 1_000_000
        self.t_s = 0.0
        self.nll = 0.0  # see _lm_update
        self.nll_count = 0
        self.counts = {
            "updated": 0,
            "new": 0,
            "reinit": 0,
            "rejected": 0,
            "ambiguous": 0,
            "full": 0,
            "pruned": 0,
            "lost": 0,
            "merged": 0,
        }
        # observe_frame's bookkeeping: landmark pairs seen at one instant (never one
        # landmark), the failure monitor, the consider-only mode of a lost filter.
        self.co_seen: set[tuple[int, int]] = set()
        self.monitor = FailureMonitor(cfg.monitor)
        # Multiplies the pose part of the odometry process noise (1: as configured); set by an
        # adaptive caller (AgentEstimator's NoiseAdapter).
        self.q_scale = 1.0
        self._vel = (0.0, 0.0, 0.0)  # robot-frame (vx, vy, w) of the last prediction
        self.merges: list[tuple[int, int]] = []  # (kept key, merged key)
        self.pda_updates = 0  # observe_frame: pose-only updates of ambiguous sightings

    # -- read-out ---------------------------------------------------------------------------
    @property
    def x_m(self) -> float:
        return float(self._x[0])

    @property
    def y_m(self) -> float:
        return float(self._x[1])

    @property
    def theta_rad(self) -> float:
        return float(self._x[2])

    @property
    def pose(self) -> np.ndarray:
        return self._x[:3].copy()

    @property
    def cov(self) -> np.ndarray:
        c = self._P[:3, :3]
        return 0.5 * (c + c.T)

    @property
    def scales(self) -> tuple[float, float]:
        """Current (speed scale, mean turn-rate scale) estimates."""
        return float(self._x[3]), float(self._x[4])

    @property
    def calibration(self) -> tuple[float, float, float]:
        """(k_v, k_w, a): the odometry calibration states."""
        return float(self._x[3]), float(self._x[4]), float(self._x[5])

    @property
    def turn_scales(self) -> tuple[float, float]:
        """Turn-rate scale of left (positive) and right (negative) turns."""
        return float(self._x[4] + self._x[5]), float(self._x[4] - self._x[5])

    @property
    def state(self) -> np.ndarray:
        return self._x[: self.n].copy()

    @property
    def covariance(self) -> np.ndarray:
        return 0.5 * (self._P + self._P.T)

    def landmarks(self, confirmed_only: bool = True) -> dict[int, np.ndarray]:
        out = {}
        for j, inf in enumerate(self.info):
            if inf.confirmed or not confirmed_only:
                a = NR + 2 * j
                out[inf.key] = self._x[a : a + 2].copy()
        return out

    # -- prediction -------------------------------------------------------------------------
    def predict_odometry(
        self, dx_m: float, dy_m: float, dtheta_rad: float, dt_s: float = 0.0
    ) -> None:
        """Robot-frame increment at the step start, scaled by the estimated k_v, k_w +/- a."""
        cfg, x, P, n = self.cfg, self._x, self._P, self.n
        sgn = 1.0 if dtheta_rad >= 0.0 else -1.0
        kv, kw = x[3], x[4] + sgn * x[5]
        d0 = math.hypot(dx_m, dy_m)
        ex, ey, et = kv * dx_m, kv * dy_m, kw * dtheta_rad + x[IC] * d0
        th = x[2]
        c, s = math.cos(th), math.sin(th)
        x[0] += c * ex - s * ey
        x[1] += s * ex + c * ey
        x[2] = wrap(th + et)
        F = np.eye(NR)
        F[0, 2] = -s * ex - c * ey
        F[1, 2] = c * ex - s * ey
        F[0, 3] = c * dx_m - s * dy_m
        F[1, 3] = s * dx_m + c * dy_m
        F[2, 4] = dtheta_rad
        F[2, 5] = sgn * dtheta_rad
        F[2, IC] = d0
        if dt_s > 0.0:
            self._vel = (ex / dt_s, ey / dt_s, et / dt_s)
        still = dx_m == 0.0 and dy_m == 0.0 and dtheta_rad == 0.0
        dt_pose = 0.0 if still and not cfg.time_noise_while_still else dt_s
        d = math.hypot(ex, ey)
        sx = cfg.trans_noise_frac * d
        sy = cfg.lateral_noise_frac * d
        st = cfg.rot_noise_frac * abs(et) + cfg.rot_per_m_rad * d
        qt = cfg.trans_std_per_sqrt_s**2 * dt_pose + cfg.trans_std_per_sqrt_m**2 * d + 1e-10
        sx2, sy2 = sx * sx + qt, sy * sy + qt
        Q = np.zeros((NR, NR))
        Q[0, 0] = c * c * sx2 + s * s * sy2
        Q[1, 1] = s * s * sx2 + c * c * sy2
        Q[0, 1] = Q[1, 0] = c * s * (sx2 - sy2)
        Q[2, 2] = (
            st * st
            + cfg.rot_std_per_sqrt_s**2 * dt_pose
            + cfg.rot_std_per_sqrt_rad**2 * abs(et)
            + 1e-10
        )
        if dt_s > 0.0:
            q = cfg.scale_rw_per_sqrt_s**2 * dt_s
            if P[3, 3] > 0:
                Q[3, 3] = q
            for i in (4, 5):
                if P[i, i] > 0:
                    Q[i, i] = q
        if self.q_scale != 1.0:  # the agent's noise adaptation (estimator/adaptive.py)
            Q[:3, :3] *= self.q_scale
        self._on_predict(F, Q)
        P[:NR, :NR] = F @ P[:NR, :NR] @ F.T + Q
        if n > NR:
            P[:NR, NR:n] = F @ P[:NR, NR:n]
            P[NR:n, :NR] = P[:NR, NR:n].T
            if cfg.landmark_rw_m2_per_s > 0.0 and dt_s > 0.0:
                di = np.arange(NR, n)
                P[di, di] += cfg.landmark_rw_m2_per_s * dt_s
                self._on_landmark_noise(cfg.landmark_rw_m2_per_s * dt_s)

    def predict_velocity(self, v_mps: float, w_radps: float, dt_s: float) -> None:
        """Constant (v, w) for dt: exact arc chord as a robot-frame increment."""
        dth = w_radps * dt_s
        d = v_mps * dt_s
        half = 0.5 * dth
        # Chord of the arc: length d*sinc(half), direction half the turn.
        k = math.sin(half) / half if abs(half) > 1e-9 else 1.0
        self.predict_odometry(d * k * math.cos(half), d * k * math.sin(half), dth, dt_s)

    # -- generic sparse update --------------------------------------------------------------
    def _update(
        self,
        idx: np.ndarray,
        Hs: np.ndarray,
        y: np.ndarray,
        R: np.ndarray,
        gate: float | None,
        huber: float = 0.0,
        only: slice | None = None,
    ) -> float:
        """EKF update with H nonzero only in columns ``idx``; returns NIS (before update).
        ``only``: update just these states and keep the others (a Schmidt "consider" update:
        the gain is zero elsewhere; the Joseph form below stays exact for any gain)."""
        self._on_update()
        n, P = self.n, self._P
        C = P[:n, idx] @ Hs.T  # P H^T, n x m
        HPH = Hs @ C[idx]
        S = HPH + R
        Si = np.linalg.inv(S)
        nis = float(y @ Si @ y)
        if gate is not None and nis > gate:
            return nis
        if huber > 0.0 and nis > huber:
            S = HPH + R * math.sqrt(nis / huber)
            Si = np.linalg.inv(S)
        K = C @ Si
        if only is not None:
            keep = np.zeros(n, bool)
            keep[only] = True
            K[~keep] = 0.0
        self._x[:n] += K @ y
        self._x[2] = wrap(self._x[2])
        m = len(y)
        U = np.hstack([K, C])
        W = np.zeros((2 * m, 2 * m))
        W[:m, :m] = -S
        W[:m, m:] = W[m:, :m] = np.eye(m)
        # P <- P - U W U^T in place: BLAS dgemm on P^T (F-contiguous view; W is symmetric).
        blas.dgemm(-1.0, U @ W, U, beta=1.0, c=P.T, trans_b=True, overwrite_c=True)
        self._since_sym += 1
        if self._since_sym >= self.cfg.symmetrize_every:
            self.symmetrize()
        return nis

    # Hooks for a subclass that records the run (evaluation/mrclam/single_rts.py stores what
    # a Rauch-Tung-Striebel backward pass needs); no-ops here.
    def _on_predict(self, F: np.ndarray, Q: np.ndarray) -> None:
        """Called before the robot block is propagated: P_rr <- F P_rr F^T + Q."""

    def _on_landmark_noise(self, q: float) -> None:
        """Called after q was added to every landmark entry's variance (random walk)."""

    def _on_update(self) -> None:
        """Called before every measurement update of the state."""

    def _on_add(self, Jp: np.ndarray, Q_new: np.ndarray) -> None:
        """Called when a landmark is appended: its entry is Jp (pose) plus noise Q_new."""

    def symmetrize(self) -> None:
        """P <- (P + P^T) / 2 with a positive diagonal (undo round-off of the updates)."""
        P = self._P
        P[...] = 0.5 * (P + P.T)
        di = np.diag_indices(len(P))
        P[di] = np.maximum(P[di], self.cfg.min_var)
        self._since_sym = 0

    def update_yaw(self, yaw_rad: float, std_rad: float | None = None, dt_s: float = 0.0) -> float:
        """Inertial world yaw (= theta + b); ``dt_s`` since the last one moves the offset b
        by its drift rate and random walk. Returns NIS."""
        cfg, x, P = self.cfg, self._x, self._P
        std = cfg.yaw_meas_std_rad if std_rad is None else std_rad
        if P[IB, IB] <= 0.0:  # no offset state: an absolute yaw
            y = np.array([wrap(yaw_rad - x[2])])
            return self._update(np.array([2]), np.array([[1.0]]), y, np.array([[std * std]]), None)
        if dt_s > 0.0:
            # b <- b + b' dt: rows/columns IB += dt * IBD (exact for this sparse F).
            n = self.n
            x[IB] += dt_s * x[IBD]
            P[IB, :n] += dt_s * P[IBD, :n]
            P[:n, IB] += dt_s * P[:n, IBD]
            P[IB, IB] += cfg.yaw_bias_rw_rad_per_sqrt_s**2 * dt_s
        y = np.array([wrap(yaw_rad - x[2] - x[IB])])
        return self._update(
            np.array([2, IB]), np.array([[1.0, 1.0]]), y, np.array([[std * std]]), None
        )

    def _meas_cov(self, R, r_m: float | None = None, bearing_rad: float = 0.0) -> np.ndarray:
        """The sighting's covariance; with ``r_m`` and ``timing_std_s`` > 0 it includes the
        timing uncertainty at the current velocity (see SlamConfig.timing_std_s)."""
        if R is None:
            R = np.diag([self.cfg.range_std_m**2, self.cfg.bearing_std_rad**2])
        R = np.asarray(R, dtype=float)
        ts = self.cfg.timing_std_s
        if ts > 0.0 and r_m is not None and r_m > 0.0:
            vx, vy, w = self._vel
            c, s = math.cos(bearing_rad), math.sin(bearing_rad)
            # The landmark moves in the robot frame at -(v + w x p): rates of range and bearing.
            J = np.array([-(vx * c + vy * s), -w + (vx * s - vy * c) / r_m]) * ts
            R = R + np.outer(J, J)
        return R

    def update_range_bearing(self, landmark_xy, r_m: float, bearing_rad: float, R=None) -> float:
        """Sighting of a landmark at a known (map) position; pose-only update, gated."""
        zhat, Hp, _ = range_bearing(self._x, np.asarray(landmark_xy, float))
        y = np.array([r_m - zhat[0], wrap(bearing_rad - zhat[1])])
        nis = self._update(np.array([0, 1, 2]), Hp, y, self._meas_cov(R), self.cfg.gate_chi2)
        self.counts["updated" if nis <= self.cfg.gate_chi2 else "rejected"] += 1
        return nis

    # -- landmarks --------------------------------------------------------------------------
    def _lm_innovation(self, j: int, r: float, b: float):
        a = NR + 2 * j
        zhat, Hp, Hl = range_bearing(self._x, self._x[a : a + 2])
        y = np.array([r - zhat[0], wrap(b - zhat[1])])
        return np.array([0, 1, 2, a, a + 1]), np.hstack([Hp, Hl]), y

    def _lm_update(
        self,
        j: int,
        r: float,
        b: float,
        R: np.ndarray,
        gate: float | None,
        huber: float = 0.0,
        pose_only: bool = False,
    ) -> float:
        """Sighting update of landmark j (iterated when ``iterations`` > 1); returns the NIS
        of the first linearisation, on which the gate and the Huber weight are decided.
        ``pose_only``: the map is not changed (a lost filter must not move its landmarks)."""
        idx, Hs, y = self._lm_innovation(j, r, b)
        x0 = self._x[idx]
        Ps = self._P[np.ix_(idx, idx)]
        S = Hs @ Ps @ Hs.T + R
        nis = float(y @ np.linalg.solve(S, y))
        # Predictive negative log-likelihood of the sightings (robust: NIS capped at the
        # Huber threshold or 9): a ground-truth-free score of the noise models and lag.
        cap = huber if huber > 0.0 else 9.0
        self.nll += 0.5 * (min(nis, cap) + math.log(max(float(np.linalg.det(S)), 1e-300)))
        self.nll_count += 1
        if gate is not None and nis > gate:
            return nis
        only = None
        if not self.cfg.tentative_updates_pose and not self.info[j].confirmed:
            a = NR + 2 * j
            only = slice(a, a + 2)  # a young landmark is refined, it does not move the robot
        if pose_only:
            only = slice(0, NR)
        if self.cfg.iterations <= 1:
            return self._update(idx, Hs, y, R, None, huber, only)
        if huber > 0.0 and nis > huber:
            R = R * math.sqrt(nis / huber)
        z = np.array([r, b])
        xi = x0.copy()
        for _ in range(self.cfg.iterations - 1):
            # Gauss-Newton step of the MAP problem in the 5 touched states.
            K = Ps @ Hs.T @ np.linalg.inv(Hs @ Ps @ Hs.T + R)
            if pose_only:
                K[3:] = 0.0
            elif only is not None:
                K[:3] = 0.0
            xi = x0 + K @ y
            zh, Hp, Hl = range_bearing(xi[:3], xi[3:])
            Hs = np.hstack([Hp, Hl])
            d = xi - x0
            d[2] = wrap(float(d[2]))
            y = np.array([z[0] - zh[0], wrap(z[1] - zh[1])]) + Hs @ d
        self._update(idx, Hs, y, R, None, 0.0, only)
        return nis

    def _add(self, key: int, r: float, b: float, R: np.ndarray, t_s: float) -> bool:
        if len(self.info) >= self.cfg.max_landmarks:
            self.counts["full"] += 1
            return False
        n = self.n
        x = np.zeros(n + 2)
        x[:n] = self._x
        P = np.zeros((n + 2, n + 2))
        P[:n, :n] = self._P
        self._x, self._P = x, P
        xy, Jp, Jz = self._landmark_init(key, r, b)
        self._on_add(Jp, Jz @ R @ Jz.T)
        self._x[n : n + 2] = xy
        cross = Jp @ P[:3, :n]  # 2 x n
        P[n : n + 2, :n] = cross
        P[:n, n : n + 2] = cross.T
        P[n : n + 2, n : n + 2] = Jp @ P[:3, :3] @ Jp.T + Jz @ R @ Jz.T
        self.n = n + 2
        self.slot[key] = len(self.info)
        self.info.append(LandmarkInfo(key, t_s, t_s))
        return True

    def _landmark_init(self, key: int, r: float, b: float):
        """A new landmark's position from its first sighting and the Jacobians (d/d pose,
        d/d (r, b)); a subclass may linearise elsewhere (evaluation/mrclam/single_ieks.py)."""
        return landmark_from_range_bearing(self._x, r, b)

    def remove_landmark(self, key: int) -> None:
        """Drop a landmark and its rows/columns (O(n^2) copy; rare)."""
        j = self.slot.pop(key)
        a = NR + 2 * j
        keep = np.r_[0:a, a + 2 : self.n]
        self._x = self._x[keep]
        self._P = np.ascontiguousarray(self._P[np.ix_(keep, keep)])
        self.info.pop(j)
        for jj in range(j, len(self.info)):
            self.slot[self.info[jj].key] = jj
        self.n -= 2
        self.counts["pruned"] += 1

    def prune(self, t_s: float) -> None:
        """Remove tentative landmarks that were not confirmed in time."""
        stale = [
            inf.key
            for inf in self.info
            if not inf.confirmed and t_s - inf.first_seen_s > self.cfg.tentative_timeout_s
        ]
        for k in stale:
            self.remove_landmark(k)

    def _lost(self, j: int) -> bool:
        """Count a refused sighting of a confirmed landmark; after ``lost_after_rejects`` in a
        row the pose (not the sightings) is taken to be wrong: inflate its covariance so the
        next sightings can pull it back (returns True when it did)."""
        cfg = self.cfg
        if not self.info[j].confirmed or cfg.lost_after_rejects <= 0:
            return False
        self._reject_streak += 1
        if self._reject_streak < cfg.lost_after_rejects:
            return False
        self._reject_streak = 0
        P = self._P
        P[0, 0] += cfg.lost_inflate_m**2
        P[1, 1] += cfg.lost_inflate_m**2
        P[2, 2] += cfg.lost_inflate_rad**2
        self.counts["lost"] += 1
        return True

    def _accept(self, j: int, t_s: float) -> None:
        if self.info[j].confirmed:
            self._reject_streak = 0
        inf = self.info[j]
        inf.hits += 1
        inf.rejects = 0
        inf.last_seen_s = t_s
        if inf.hits >= self.cfg.confirm_hits:
            inf.confirmed = True

    def observe(
        self,
        r_m: float,
        bearing_rad: float,
        R=None,
        key: int | None = None,
        t_s: float | None = None,
    ) -> ObserveResult:
        """Range-bearing sighting of a landmark whose position is estimated (SLAM).

        ``key`` given: known correspondence (e.g. a barcode); the sighting is still gated.
        ``key`` None: nearest landmark by Mahalanobis distance; a sighting beyond
        ``new_landmark_chi2`` of every landmark starts a new one, one in between is ignored.
        """
        cfg = self.cfg
        R = self._meas_cov(R, r_m, bearing_rad)
        t = self.t_s if t_s is None else t_s
        self.t_s = t
        if key is not None:
            j = self.slot.get(key)
            if j is None:
                ok = self._add(key, r_m, bearing_rad, R, t)
                return self._count(ObserveResult("new" if ok else "full", key))
            nis = self._lm_update(j, r_m, bearing_rad, R, cfg.gate_chi2, cfg.huber_chi2)
            if nis > cfg.gate_chi2 and self._lost(j):
                nis = self._lm_update(j, r_m, bearing_rad, R, cfg.gate_chi2, cfg.huber_chi2)
            if nis <= cfg.gate_chi2:
                self._accept(j, t)
                return self._count(ObserveResult("updated", key, nis))
            inf = self.info[j]
            inf.rejects += 1
            if not inf.confirmed and inf.rejects >= cfg.reinit_rejects:
                # A bad first sighting: start the landmark again from this one.
                self.remove_landmark(key)
                self.counts["pruned"] -= 1
                self._add(key, r_m, bearing_rad, R, t)
                return self._count(ObserveResult("reinit", key, nis))
            return self._count(ObserveResult("rejected", key, nis))
        d2, j = self._nearest(r_m, bearing_rad, R)
        if j is not None and d2 <= cfg.gate_chi2:
            nis = self._lm_update(j, r_m, bearing_rad, R, None)
            self._accept(j, t)
            return self._count(ObserveResult("updated", self.info[j].key, nis))
        if j is None or d2 > cfg.new_landmark_chi2:
            k = self._next_key
            self._next_key += 1
            ok = self._add(k, r_m, bearing_rad, R, t)
            return self._count(ObserveResult("new" if ok else "full", k if ok else None))
        return self._count(ObserveResult("ambiguous", self.info[j].key, d2))

    def _count(self, res: ObserveResult) -> ObserveResult:
        self.counts[res.status] += 1
        return res

    def _nearest(self, r: float, b: float, R: np.ndarray) -> tuple[float, int | None]:
        """Smallest Mahalanobis distance over all landmarks (vectorised, O(n))."""
        if not self.info:
            return float("inf"), None
        d2 = self._mahalanobis(r, b, R)
        j = int(np.argmin(d2))
        return float(d2[j]), j

    def _mahalanobis(self, r: float, b: float, R: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance of a sighting to every landmark (vectorised, O(n))."""
        m = len(self.info)
        x, P, n = self._x, self._P, self.n
        L = x[NR:n].reshape(m, 2)
        d = L - x[:2]
        q = np.maximum(np.sum(d * d, axis=1), 1e-12)
        rr = np.sqrt(q)
        Hl = np.empty((m, 2, 2))
        Hl[:, 0, 0], Hl[:, 0, 1] = d[:, 0] / rr, d[:, 1] / rr
        Hl[:, 1, 0], Hl[:, 1, 1] = -d[:, 1] / q, d[:, 0] / q
        Hp = np.zeros((m, 2, 3))
        Hp[:, :, :2] = -Hl
        Hp[:, 1, 2] = -1.0
        Prr = P[:3, :3]
        Prl = P[:3, NR:n].reshape(3, m, 2).transpose(1, 0, 2)  # m x 3 x 2
        rows = NR + 2 * np.arange(m)
        Pll = np.empty((m, 2, 2))  # the landmarks' own 2x2 blocks, gathered without copying P
        for u in range(2):
            for v in range(2):
                Pll[:, u, v] = P[rows + u, rows + v]
        A = Hp @ Prr @ Hp.transpose(0, 2, 1)
        B = Hp @ Prl @ Hl.transpose(0, 2, 1)
        S = A + B + B.transpose(0, 2, 1) + Hl @ Pll @ Hl.transpose(0, 2, 1) + R
        y = np.column_stack([r - rr, wrap(b - (np.arctan2(d[:, 1], d[:, 0]) - x[2]))])
        d2 = np.einsum("mi,mi->m", y, np.linalg.solve(S, y[:, :, None])[:, :, 0])
        if self.cfg.max_assoc_bearing_std_rad > 0.0:
            # A landmark whose predicted bearing is this uncertain cannot be told from its
            # neighbours (clusters, or the pose is lost): it is no candidate for a match.
            # It blocks a match or a new landmark where it may be (NaN: "cannot tell").
            vague = S[:, 1, 1] > self.cfg.max_assoc_bearing_std_rad**2
            plausible = (y[:, 0] ** 2 < 9.0 * S[:, 0, 0]) & (y[:, 1] ** 2 < 9.0 * S[:, 1, 1])
            d2 = np.where(vague, np.where(plausible, np.nan, np.inf), d2)
        return d2

    def observe_frame(self, sightings, t_s: float | None = None) -> list[ObserveResult]:
        """Unknown correspondences for the sightings of one instant: ``sightings`` is a list
        of (range, bearing, R).

        1. Confirmed landmarks: pairings by joint compatibility (association.jcbb) under
           chi-square gates of the innovation covariance; a pairing less than
           ``min_likelihood_ratio`` times as likely as a free rival is "ambiguous" (unused).
        2. What is left, against the tentative landmarks the same way: a tentative landmark
           is refined without moving the robot (delayed initialisation) and confirmed after
           ``confirm_hits`` accepted sightings; unconfirmed ones are pruned (``prune``).
        3. What is still left starts a tentative landmark (a member of a tight cluster that
           its neighbour's estimate still covers gets its own chance; if it was a duplicate,
           merging removes it once the two are told to be one).

        A landmark confirmed or updated here is merged with a confirmed one it turns out to
        be (merge_duplicates). The failure monitor watches the outcomes: when it says lost,
        the pose covariance is inflated, sightings update the pose only (the map is kept as
        it was) and start nothing until it recovers (``self.monitor``)."""
        cfg, ac = self.cfg, self.cfg.association
        t = self.t_s if t_s is None else t_s
        self.t_s = t
        obs = [(float(r), float(b), self._meas_cov(R, float(r), float(b))) for r, b, R in sightings]
        out: list[ObserveResult | None] = [None] * len(obs)
        lost = self.monitor.lost
        mapped = any(inf.confirmed for inf in self.info)
        D = np.full((len(obs), len(self.info)), np.inf)
        if self.info and obs:
            D = np.array([self._mahalanobis(r, b, R) for r, b, R in obs])
        vague = np.isnan(D)  # max_assoc_bearing_std_rad: may be that landmark, cannot tell
        D = np.where(vague, np.inf, D)
        conf = np.array([inf.confirmed for inf in self.info], bool)
        keys = [inf.key for inf in self.info]
        g1 = chi2_gate(2, ac.gate_prob)
        seen: list[int] = []
        for stage in (True, False):  # confirmed landmarks first, then tentative ones
            if lost and not stage:
                break
            free = [i for i in range(len(obs)) if out[i] is None]
            cands = [
                [int(j) for j in np.argsort(D[i]) if D[i, j] <= g1 and conf[j] == stage]
                for i in free
            ]
            if not any(cands):
                continue
            model = self._joint_model([obs[i] for i in free], cands)
            assign = jcbb(cands, model, ac.gate_prob, ac.max_nodes)
            amb = ambiguous(assign, cands, model, ac.min_likelihood_ratio)
            if ac.joint_rivals:
                amb |= joint_rivals(assign, cands, model, ac)
            vague_pose: set[int] = set()
            if stage and ac.min_new_ratio > 0.0:
                sub = [obs[i] for i in free]
                vague_pose = unmapped(assign, model, self._log_new(sub, conf), ac.min_new_ratio)
            taken = {j for j in assign if j >= 0}
            pda = []
            for k, j in enumerate(assign):  # slots are stable: nothing is added or removed yet
                i = free[k]
                if j < 0:
                    continue
                if k in amb or k in vague_pose:
                    out[i] = self._count(ObserveResult("ambiguous", keys[j], float(D[i, j])))
                    if stage and ac.pda_ambiguous and k not in vague_pose:
                        pda.append((i, [j] + [c for c in cands[k] if c not in taken]))
                    continue  # a cluster is no symptom: not counted by the monitor
                r, b, R = obs[i]
                nis = self._lm_update(j, r, b, R, None, cfg.huber_chi2, pose_only=lost)
                if not lost:
                    self._accept(j, t)
                seen.append(keys[j])
                out[i] = self._count(ObserveResult("updated", keys[j], nis))
                # A sighting of a tentative landmark is map growth, as one that starts it.
                self.monitor.add(t, "accepted" if stage else "new", nis, mapped)
            for i, js in pda:
                self._pda_update(obs[i], js)
        g_new = chi2_gate(2, ac.new_prob)
        for i, (r, b, R) in enumerate(obs):
            if out[i] is not None:
                continue
            if vague[i].any():  # blocks a new landmark where a vague one may be
                j = int(np.flatnonzero(vague[i])[0])
                out[i] = self._count(ObserveResult("ambiguous", keys[j]))
                continue
            if lost:
                out[i] = self._count(ObserveResult("rejected"))
                self.monitor.add(t, "refused", mapped=mapped)
                continue
            k = self._next_key
            self._next_key += 1
            ok = self._add(k, r, b, R, t)
            out[i] = self._count(ObserveResult("new" if ok else "full", k if ok else None))
            # Within the new_prob gate of a confirmed landmark yet paired with none: it may be
            # a cluster member (so it starts a candidate), but it is a symptom for the monitor.
            near = bool(len(conf)) and bool(np.any(conf & (D[i] <= g_new)))
            self.monitor.add(t, "refused" if near else "new", mapped=mapped)
            if ok:
                seen.append(k)
        for a in seen:
            for c in seen:
                if a < c:
                    self.co_seen.add((a, c))
        if not lost and self.monitor.lost:
            P = self._P  # just lost: let the next sightings pull the pose back
            P[0, 0] += cfg.lost_inflate_m**2
            P[1, 1] += cfg.lost_inflate_m**2
            P[2, 2] += cfg.lost_inflate_rad**2
            self.counts["lost"] += 1
        elif not self.monitor.lost:
            self.merge_duplicates([k for k in seen if k in self.slot])
        return cast("list[ObserveResult]", out)  # every slot is filled by now

    def _pda_update(self, ob, js: list[int]) -> None:
        """Pose-only update of a sighting ambiguous between landmarks ``js`` (PDA): the
        likelihood-weighted mean innovation, the spread of the candidates' innovations added
        to the noise, the Jacobian of the most likely one (the candidates are close: that is
        why they are ambiguous). The landmarks are not changed (a Schmidt update)."""
        r, b, R = ob
        rows = []
        for j in js:
            idx, Hs, y = self._lm_innovation(j, r, b)
            S = Hs @ self._P[np.ix_(idx, idx)] @ Hs.T + R
            lj = -0.5 * (float(y @ np.linalg.solve(S, y)) + float(np.linalg.slogdet(S)[1]))
            rows.append((lj, idx, Hs, y))
        ll = np.array([row[0] for row in rows])
        w = np.exp(ll - ll.max())
        w /= w.sum()
        Y = np.array([row[3] for row in rows])
        ybar = w @ Y
        spread = (Y - ybar).T @ ((Y - ybar) * w[:, None])
        # Only candidates the sensor itself cannot tell apart (their predicted sightings
        # within one noise sigma of each other): far-apart modes would bias the mean.
        dev = np.linalg.solve(R, (Y - Y[int(np.argmax(w))]).T)
        if float(np.max(np.einsum("ij,ji->i", Y - Y[int(np.argmax(w))], dev))) > 1.0:
            return
        _, idx, Hs, _ = rows[int(np.argmax(w))]
        self._update(idx, Hs, ybar, R + spread, None, self.cfg.huber_chi2, slice(0, NR))
        self.pda_updates += 1

    def _log_new(self, obs, conf: np.ndarray) -> list[float]:
        """Log density of a sighting of an unmapped landmark, (range, bearing) space: the
        confirmed landmarks per area of the bounding box of them, the robot and the sightings
        (the map's own density, nothing in metres set by hand), times the range (polar area)."""
        x = self._x
        L = x[NR : self.n].reshape(-1, 2)[conf]
        pts = [L, x[None, :2]]
        for r, b, _ in obs:
            a = x[2] + b
            pts.append(np.array([[x[0] + r * math.cos(a), x[1] + r * math.sin(a)]]))
        P = np.vstack(pts)
        area = max(float(np.prod(P.max(axis=0) - P.min(axis=0))), 1e-6)
        lam = max(len(L), 1) / area
        return [math.log(lam * max(r, 1e-3)) for r, _, _ in obs]

    def _joint_model(self, obs, cands: list[list[int]]) -> JointModel:
        """Innovations of the candidate pairings over (pose, candidate landmarks)."""
        lms = sorted({j for c in cands for j in c})
        col = {j: 3 + 2 * k for k, j in enumerate(lms)}
        idx = np.r_[0:3, *[np.arange(NR + 2 * j, NR + 2 * j + 2) for j in lms]]
        model = JointModel(self._P[np.ix_(idx, idx)], [R for _, _, R in obs])
        for i, (r, b, _) in enumerate(obs):
            for j in cands[i]:
                _, Hs, y = self._lm_innovation(j, r, b)
                A = np.zeros((2, len(idx)))
                A[:, :3] = Hs[:, :3]
                A[:, col[j] : col[j] + 2] = Hs[:, 3:]
                model.y[i, j], model.A[i, j] = y, A
        return model

    def merge_duplicates(self, keys) -> int:
        """Merge each of ``keys`` (confirmed) with a confirmed landmark it turns out to be
        (association.merge_test; never two seen at one instant): the constraint "same point"
        is applied as an exact update, then the second one is removed. Returns merges."""
        ac, merged = self.cfg.association, 0
        for k in keys:
            ja = self.slot.get(k)
            if ja is None or not self.info[ja].confirmed or len(self.info) < 2:
                continue
            L = self._x[NR : self.n].reshape(-1, 2)
            dist = np.hypot(*(L - L[ja]).T)
            dist[ja] = np.inf
            for jb in np.argsort(dist)[:2]:
                kb = self.info[jb].key
                if (
                    jb == ja
                    or not self.info[jb].confirmed
                    or (min(k, kb), max(k, kb)) in self.co_seen
                ):
                    continue
                third = np.delete(dist, jb)
                others = float(third.min()) if len(third) else math.inf
                a, b = NR + 2 * ja, NR + 2 * int(jb)
                P = self._P
                C = P[a : a + 2, a : a + 2] + P[b : b + 2, b : b + 2]
                C = C - P[a : a + 2, b : b + 2] - P[b : b + 2, a : a + 2]
                ok, _ = merge_test(self._x[a : a + 2] - self._x[b : b + 2], C, others, ac)
                if ok:
                    self._merge(ja, int(jb))
                    merged += 1
                    break
        return merged

    def _merge(self, ja: int, jb: int) -> None:
        """Landmark jb is landmark ja: update with x_a - x_b = 0 (tiny noise), drop jb."""
        a, b = NR + 2 * ja, NR + 2 * jb
        H = np.hstack([np.eye(2), -np.eye(2)])
        y = self._x[b : b + 2] - self._x[a : a + 2]
        self._update(np.r_[a, a + 1, b, b + 1], H, y, np.eye(2) * 1e-9, None)
        ia, ib = self.info[ja], self.info[jb]
        ia.hits += ib.hits
        ia.first_seen_s = min(ia.first_seen_s, ib.first_seen_s)
        ia.last_seen_s = max(ia.last_seen_s, ib.last_seen_s)
        ka, kb = ia.key, ib.key
        self.co_seen |= {
            (min(ka, o), max(ka, o)) for p in self.co_seen if kb in p for o in p if o != kb
        }
        self.remove_landmark(kb)
        self.counts["pruned"] -= 1
        self.counts["merged"] += 1
        self.merges.append((ka, kb))
