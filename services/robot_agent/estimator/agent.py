"""The agent's estimator: EkfSlam fed with odometry, inertial yaw and camera floor features.

:class:`AgentEstimator` is a drop-in for :class:`PoseEkf` in the agent (same constructor
arguments, ``pose``, ``cov`` 3x3, ``theta_rad``, ``predict_odometry``, ``update_yaw``) that
also maps feature points. The perception FeatureMap gives per frame, for each matched
keypoint, its map point id and its range/bearing in the robot frame from the camera geometry
alone (floor-plane projection, independent of the pose estimate). The id (descriptor and
the feature map's position gate) proposes the data association; geometry confirms it: the
EKF gates each sighting (Mahalanobis) and then the frame's sightings jointly (chi-square of
the stacked innovation, association.jcbb), so one wrong ORB match cannot merge two places.

Bounded cost: at most ``max_per_frame`` sightings per frame (points already in the state
first, the most-sighted ones next, spread over the image by bearing), at most
``max_landmarks`` in the state; when full, the landmark unseen for longest is dropped to
make room for a new one, tentative landmarks time out. Range noise grows with the square of
the range (a floor point's range error from a small camera pitch error is ~ r^2 / h).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass

import numpy as np

from shared.codec import check
from shared.timings import Timings

from .adaptive import NoiseAdapter
from .association import JointModel, jcbb
from .geometry import wrap
from .pose_ekf import EkfConfig
from .slam import IB, EkfSlam, SlamConfig
from .sonar_consensus import pose_consensus
from .sonar_map import EDGE, PERP, SonarMap, SonarUpdateConfig


@dataclass(frozen=True)
class FeatureSlamConfig:
    """How camera features enter the EKF."""

    # Sightings fed to the EKF per camera frame (bounds the per-frame cost).
    max_per_frame: int = 6
    # Landmarks kept in the state (bounds the O(n^2) update).
    max_landmarks: int = 40
    # Feature-map sightings a point needs before the EKF uses it (perception's confirmation).
    min_point_sightings: int = 2
    # Range std: constant part and the part growing with range^2 (camera pitch error), kept
    # above the measured spread of a point's sightings, since a point's own bias is not in
    # it (docs/experiments-robot_agent.md).
    range_std_m: float = 0.03
    range_std_per_m2: float = 0.012
    # Bearing std of a floor point (pixel noise, head yaw error).
    bearing_std_rad: float = 0.02
    # Sightings farther than this are not used (their range is too pitch-sensitive).
    max_range_m: float = 2.5
    # Accepted sightings that confirm a new landmark; unconfirmed ones time out.
    confirm_hits: int = 3
    tentative_timeout_s: float = 10.0
    # Huber threshold on a sighting's NIS (robust update), and the hard gate.
    huber_chi2: float = 4.0
    gate_chi2: float = 13.8
    # A frame's sightings of map points (ids from ORB descriptors) must also be jointly
    # compatible at this probability (chi-square of the stacked innovation, the Huber-weighted
    # noise): a wrong match one gate passes is refuted by the others (association.jcbb).
    joint_gate_prob: float = 0.999
    # The agent's own noise model. These are the agent's defaults, chosen for a walking NAO
    # and tuned on tuning seeds of the ideal sim (docs/experiments-robot_agent.md); they are
    # not read from the simulator, and under the realism profiles the true noise differs
    # from them (the adaptation below copes). Odometry scale states: initial stds (a
    # walking engine's stride scale is off by a few %).
    speed_scale_std: float = 0.08
    turn_scale_std: float = 0.08
    # Per-step lateral slip (fraction of the step); a per-robot heading drift per metre is
    # estimated as a state instead of white noise, which under-covers a correlated error.
    lateral_noise_frac: float = 0.05
    # Per-step fractions shrink with the step size: a rate-invariant random walk per sqrt(m)
    # walked and per sqrt(rad) turned on top.
    trans_std_per_sqrt_m: float = 0.002
    rot_std_per_sqrt_rad: float = 0.002
    rot_per_m_rad: float = 0.005
    heading_drift_std_rad_per_m: float = 0.025
    # Inertial unit yaw: white noise around theta + b, with the offset b drifting (a rate
    # state and a random walk); a drifting offset fused as an absolute yaw at 20 Hz made the
    # filter overconfident in heading (docs/experiments-robot_agent.md).
    imu_yaw_white_std_rad: float = 0.002
    imu_yaw_drift_std_radps: float = 5e-4
    imu_yaw_walk_rad_per_sqrt_s: float = 5e-4
    # Initial std of the offset beyond the start heading's own uncertainty (anchoring noise).
    imu_yaw_offset_std_rad: float = 0.004
    # Start prior: the plan's start pose to within these stds (a robot placed on a mark),
    # or, when the plan says the robot was put down by hand (start_rough), these wider ones.
    start_std_m: float = 0.02
    start_yaw_std_rad: float = 0.01
    rough_start_std_m: float = 0.3
    rough_start_yaw_std_rad: float = 0.1
    # Noise adaptation (estimator/adaptive.py): the mean NIS of the accepted landmark
    # sightings over adapt_window of them, divided by its expectation (2), above adapt_high
    # (below adapt_low) scales the odometry process noise up (down) by adapt_step, within
    # [q_scale_min, q_scale_max]; inside the band nothing changes. 0 adapt_window: off.
    # adapt_low is 0 (never down): the sighting noise above is deliberately conservative
    # (the ideal sim's ratio is ~0.3), so a small NIS is no evidence of too much odometry
    # noise; too little of it (a slipping robot) shows as a large one.
    # A wide start prior (a robot put down by hand) makes EKF-SLAM inconsistent: landmarks
    # mapped from a pose known to decimetres and degrees give the heading spurious
    # information (the linearisation), and the pose then locks onto a wrong heading. So no
    # landmark is mapped until the pose is first within these stds (the sonar against the
    # plan's walls fixes it), or hold_mapping_max_s has passed. Never held again later.
    map_start_std_m: float = 0.06
    map_start_yaw_std_rad: float = 0.03
    hold_mapping_max_s: float = 30.0
    adapt_window: int = 100
    adapt_high: float = 1.25
    adapt_low: float = 0.0
    adapt_step: float = 1.25
    q_scale_min: float = 0.5
    q_scale_max: float = 4.0
    # Time between inertial readings (lockstep: one per 20 Hz tick).
    imu_period_s: float = 0.05

    def __post_init__(self) -> None:
        check(self.max_per_frame >= 0, "max_per_frame", "must be >= 0")
        check(self.max_landmarks >= 1, "max_landmarks", "must be >= 1")
        for name in ("range_std_m", "bearing_std_rad", "max_range_m", "gate_chi2"):
            check(getattr(self, name) > 0, name, "must be > 0")
        check(0.0 < self.joint_gate_prob < 1.0, "joint_gate_prob", "must be in (0, 1)")
        for name in ("start_std_m", "start_yaw_std_rad", "rough_start_std_m"):
            check(getattr(self, name) > 0, name, "must be > 0")
        check(self.rough_start_yaw_std_rad > 0, "rough_start_yaw_std_rad", "must be > 0")
        check(self.adapt_window >= 0, "adapt_window", "must be >= 0 (0: off)")
        for name in ("map_start_std_m", "map_start_yaw_std_rad", "hold_mapping_max_s"):
            check(getattr(self, name) > 0, name, "must be > 0")
        check(0 <= self.adapt_low < 1 < self.adapt_high, "adapt_low", "need 0 <= low < 1 < high")
        check(self.adapt_step > 1, "adapt_step", "must be > 1")
        check(0 < self.q_scale_min <= 1 <= self.q_scale_max, "q_scale_min", "need min <= 1 <= max")


def slam_config(ekf: EkfConfig, fc: FeatureSlamConfig) -> SlamConfig:
    """EkfSlam settings from the agent's pose-EKF noise model and the feature settings."""
    return SlamConfig(
        trans_noise_frac=ekf.trans_noise_frac,
        lateral_noise_frac=fc.lateral_noise_frac,
        rot_noise_frac=ekf.rot_noise_frac,
        rot_per_m_rad=fc.rot_per_m_rad,
        trans_std_per_sqrt_s=0.0,
        rot_std_per_sqrt_s=0.0,
        trans_std_per_sqrt_m=fc.trans_std_per_sqrt_m,
        rot_std_per_sqrt_rad=fc.rot_std_per_sqrt_rad,
        speed_scale_std=fc.speed_scale_std,
        turn_scale_std=fc.turn_scale_std,
        turn_asym_std=0.0,
        yaw_meas_std_rad=fc.imu_yaw_white_std_rad,
        gate_chi2=fc.gate_chi2,
        yaw_bias_std_rad=fc.imu_yaw_offset_std_rad,
        yaw_drift_std_radps=fc.imu_yaw_drift_std_radps,
        yaw_bias_rw_rad_per_sqrt_s=fc.imu_yaw_walk_rad_per_sqrt_s,
        heading_drift_std_rad_per_m=fc.heading_drift_std_rad_per_m,
        new_landmark_chi2=max(fc.gate_chi2, 40.0),
        huber_chi2=fc.huber_chi2,
        confirm_hits=fc.confirm_hits,
        tentative_timeout_s=fc.tentative_timeout_s,
        max_landmarks=fc.max_landmarks + 1,
    )


FRAME_COST_KEEP = 100_000  # frames whose estimator cost is held (2.8 sim-hours at 10 Hz)
HISTORY_KEEP = 20_000  # pose/covariance history rows kept (5.5 sim-hours at 1 Hz)


class _Rows:
    """The first ``keep`` rows of ``width`` floats, in a float64 array grown by doubling."""

    def __init__(self, keep: int, width: int):
        self.keep, self._a, self._n = keep, np.empty((0, width)), 0

    @property
    def full(self) -> bool:
        return self._n >= self.keep

    def append(self, row: list[float]) -> None:
        if self.full:
            return
        if self._n == len(self._a):
            grown = np.empty((min(self.keep, max(16, 2 * len(self._a))), self._a.shape[1]))
            grown[: self._n] = self._a[: self._n]
            self._a = grown
        self._a[self._n] = row
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def tolist(self) -> list[list[float]]:
        return self._a[: self._n].tolist()


class AgentEstimator(EkfSlam):
    """EkfSlam with the agent's feature policy; constructed like PoseEkf."""

    def __init__(
        self,
        cfg: EkfConfig,
        x_m: float,
        y_m: float,
        theta_rad: float,
        pose_std=(0.02, 0.02, 0.01),
        features: FeatureSlamConfig | None = None,
        sonar: SonarUpdateConfig | None = None,
    ):
        self.ekf_cfg = cfg
        self.fcfg = features or FeatureSlamConfig()
        self.scfg = sonar or SonarUpdateConfig()
        super().__init__(slam_config(cfg, self.fcfg), x_m, y_m, theta_rad, pose_std)
        # The agent anchors the inertial yaw to the start heading estimate, so the offset's
        # error is the start heading's error (correlation -1) plus the anchoring noise.
        P = self._P
        if P[IB, IB] > 0.0:
            P[IB, IB] += P[2, 2]
            P[2, IB] = P[IB, 2] = -P[2, 2]
        self._n_odom = self._n_yaw = 0  # increments / yaws received (paired by order)
        fc = self.fcfg
        self.adapter = NoiseAdapter(
            2, fc.adapt_window, fc.adapt_low, fc.adapt_high, fc.adapt_step,
            fc.q_scale_min, fc.q_scale_max,
        )  # fmt: skip
        self._pending_yaw: float | None = None
        self._odom_t: float | None = None  # time stamp of the last increment (if given)
        self._pending_sonar: tuple | None = None
        # Per sonar-map object: readings used / refused, and the objects taken out of the map.
        self._sonar_groups: np.ndarray | None = None
        self._sonar_out: np.ndarray | None = None
        self.sonar_distrusted: list[str] = []
        self._sonar_streak = 0  # wall readings refused in a row
        self.sonar_stats = {
            "readings": 0,
            "used": 0,
            "rejected": 0,
            "ambiguous": 0,
            "vertex": 0,
            "no_surface": 0,
            "doubtful": 0,
            "lost": 0,
            "limits": 0,
            "pooled": 0,  # waited for a consensus (wide prior)
            "consensus": 0,  # corrections agreed on by pooled readings
            "outvoted": 0,  # pooled readings that disagreed with the agreed correction
            "unconfirmed": 0,  # pooled readings that expired without a consensus
        }
        # Readings pooled while the prior is wide: (t, H, innovation, noise var, the sum of
        # the updates' pose corrections when pooled), see _pool_sonar.
        self._sonar_pool: list[tuple[float, np.ndarray, float, float, np.ndarray]] = []
        self._upd_acc = np.zeros(3)
        self.frame_stats = {
            "frames": 0,
            "used": 0,
            "accepted": 0,
            "evicted": 0,
            "joint_rejected": 0,
            "held": 0,  # frames before mapping started (a wide start prior)
        }
        self.resets = 0  # poses reset by an incredible start fix (update_pose_fix)
        self._mapping_since: float | None = None  # when landmark mapping started
        self._first_frame_t: float | None = None
        # Per-frame estimator cost (observe_features), wall and thread CPU: rings of the
        # newest FRAME_COST_KEEP frames (float64, 0.8 MB each when full; Python lists of the
        # first 100 000 grew 0.04 MB per sim-minute for 2.8 sim-hours).
        self._cost_s = Timings(FRAME_COST_KEEP)
        self._cpu_s = Timings(FRAME_COST_KEEP)
        # (t, x, y, theta, Pxx, Pxy, Pyy, Pxt, Pyt, Ptt) about once per second: lets an
        # evaluation compute NEES against ground truth afterwards (the agent never reads it).
        # The first HISTORY_KEEP rows, as float64 (80 bytes a row, not ~380 as lists).
        self.history = _Rows(HISTORY_KEEP, 10)
        self._next_hist_t = -1.0
        # Input trace for offline replay (benchmarks/slam_sim.py --replay): JSON lines of every
        # call, written only when the environment names a directory (never in normal runs).
        self._trace = None
        tdir = os.environ.get("NAO_ESTIMATOR_TRACE")
        if tdir:
            self._trace = open(  # noqa: SIM115 - kept open for the estimator's life
                os.path.join(tdir, f"trace_{os.getpid()}_{id(self)}.jsonl"), "w", buffering=1
            )
            self._log("init", x_m, y_m, theta_rad, list(pose_std))

    def _log(self, kind: str, *args) -> None:
        if self._trace is not None:
            self._trace.write(json.dumps([kind, *args]) + "\n")

    def predict_odometry(
        self,
        dx_m: float,
        dy_m: float,
        dtheta_rad: float,
        dt_s: float = 0.0,
        t_s: float | None = None,
    ) -> None:
        """``t_s``: the increment's end time (pairs it with the sonar reading of that tick)."""
        # Floor the per-step noise as PoseEkf does (a standing robot stays slightly uncertain).
        self._log("odom", dx_m, dy_m, dtheta_rad, dt_s, t_s)
        super().predict_odometry(dx_m, dy_m, dtheta_rad, dt_s)
        P = self._P
        P[0, 0] += self.ekf_cfg.trans_floor_m**2
        P[1, 1] += self.ekf_cfg.trans_floor_m**2
        P[2, 2] += self.ekf_cfg.rot_floor_rad**2
        self._n_odom += 1
        if self._pending_yaw is not None and self._n_odom >= self._n_yaw:
            yaw, self._pending_yaw = self._pending_yaw, None
            self._fuse_yaw(yaw)
        if t_s is not None:
            self._odom_t = t_s
            if self._pending_sonar is not None and self._pending_sonar[0] <= t_s + 1e-6:
                rec, self._pending_sonar = self._pending_sonar, None
                self._fuse_sonar(*rec)

    def update_sonar(
        self, t_s: float, left_m: float | None, right_m: float | None, sonar_map: SonarMap | None
    ) -> int:
        """Both cones' minimum ranges against the plan's faces (``sonar_map``; None: only
        traced). A reading of tick k is fused after the odometry increment ending at k (it
        may arrive first: then it waits for it). Returns the readings fused now."""
        self._log("sonar", t_s, left_m, right_m)
        if sonar_map is None or not self.scfg.enabled:
            return 0
        n = 0
        if self._pending_sonar is not None:  # two readings without an increment: the older
            rec, self._pending_sonar = self._pending_sonar, None
            n += self._fuse_sonar(*rec)
        if self._odom_t is not None and self._odom_t < t_s - 1e-6:
            self._pending_sonar = (t_s, left_m, right_m, sonar_map)
            return n
        return n + self._fuse_sonar(t_s, left_m, right_m, sonar_map)

    def _fuse_sonar(self, t_s: float, left_m, right_m, sonar_map: SonarMap) -> int:
        sc, g, st = self.scfg, sonar_map.geom, self.sonar_stats
        todo = []
        for side, z in (("left", left_m), ("right", right_m)):
            if z is None:
                continue
            st["readings"] += 1
            if (
                z <= g.sonar_min_range_m + sc.min_margin_m
                or z >= g.sonar_max_range_m - sc.max_margin_m
            ):
                st["limits"] += 1  # clipped at the minimum, or near the end of reach
                continue
            todo.append((side, float(z)))
        if not todo:
            return 0
        if self._sonar_groups is None or len(self._sonar_groups) != len(sonar_map.group_names):
            self._sonar_groups = np.zeros((len(sonar_map.group_names), 2), int)  # used, refused
            self._sonar_out = np.zeros(len(sonar_map.group_names), bool)
        # Both cones predicted from the pose before either update (one vectorised pass); the
        # second innovation is then moved by the first update (y -= H dx): a joint update.
        x0 = self._x[:3].copy()
        preds = sonar_map.predict_cones(
            x0, tuple(side for side, _ in todo), sc.use_furniture, self._sonar_out
        )
        n = 0
        for (_side, z), pred in zip(todo, preds, strict=True):
            n += self._sonar_reading(t_s, z, pred, sonar_map, x0)
        return n

    def _sonar_reading(
        self, t_s: float, z: float, pred, sonar_map: SonarMap, x0: np.ndarray
    ) -> int:
        sc, g, st = self.scfg, sonar_map.geom, self.sonar_stats
        if pred.kind not in (PERP, EDGE) and not (sc.allow_vertex and pred.kind != "none"):
            st["vertex" if pred.kind == "vertex" else "no_surface"] += 1
            return 0
        if pred.range_m >= g.sonar_max_range_m - sc.max_margin_m:
            st["no_surface"] += 1  # the plan has nothing within reach: an unplanned echo
            return 0
        if pred.doubtful_m < pred.range_m + sc.doubt_margin_m:
            st["doubtful"] += 1  # may come from furniture that is not where planned
            return 0
        H = pred.H.reshape(1, 3)
        hph = float(pred.H @ self._P[:3, :3] @ pred.H)
        if pred.second_m - pred.range_m < sc.ambiguity_m + sc.ambiguity_sigmas * math.sqrt(hph):
            st["ambiguous"] += 1  # the minimum may come from another surface
            return 0
        sd = sc.std_m(pred.range_m)
        dx = self._x[:3] - x0
        dx[2] = math.remainder(dx[2], 2 * math.pi)
        y = z - pred.range_m - float(pred.H @ dx)
        if sc.consensus_std_m > 0.0 and hph > sc.consensus_std_m**2:
            return self._pool_sonar(t_s, pred.H, y, sd * sd)
        if self._sonar_pool:  # the prior narrowed otherwise: what waited is not needed
            st["unconfirmed"] += len(self._sonar_pool)
            self._sonar_pool.clear()
        nis = self._update(np.arange(3), H, np.array([y]), np.array([[sd * sd]]), sc.gate_chi2)
        grp = int(sonar_map.group[pred.face])
        # Sized for this map by the caller before any reading.
        assert self._sonar_groups is not None and self._sonar_out is not None
        counts = self._sonar_groups[grp]
        counts[int(nis > sc.gate_chi2)] += 1
        if nis > sc.gate_chi2:
            st["rejected"] += 1
            # Only echoes beyond the planned wall count: an unplanned object (a robot, a
            # person standing in front) only ever shortens a reading.
            if sonar_map.is_wall[pred.face] and sc.lost_after_rejects > 0 and y > 0.0:
                self._sonar_streak += 1
                if self._sonar_streak >= sc.lost_after_rejects:
                    self._sonar_streak = 0
                    P = self._P
                    P[0, 0] += sc.lost_inflate_m**2
                    P[1, 1] += sc.lost_inflate_m**2
                    P[2, 2] += sc.lost_inflate_rad**2
                    st["lost"] += 1
            if (
                not sonar_map.is_wall[pred.face]
                and counts[1] >= sc.distrust_rejects
                and counts[1] > sc.distrust_fraction * counts.sum()
            ):
                self._sonar_out[grp] = True  # not where the plan says: out of the map
                self.sonar_distrusted.append(sonar_map.group_names[grp])
            return 0
        st["used"] += 1
        self._sonar_streak = 0
        return 1

    def _pool_sonar(self, t_s: float, H: np.ndarray, y: float, var: float) -> int:
        """Pool a reading taken under a wide prior; fuse the pool's agreed correction once
        there is one (sonar_consensus.py). Returns the readings fused now."""
        sc, st, pool = self.scfg, self.sonar_stats, self._sonar_pool
        st["pooled"] += 1
        expired = [r for r in pool if r[0] < t_s - sc.consensus_window_s]
        del pool[: len(expired)]  # pooled in time order
        pool.append((t_s, np.array(H, float), y, var, self._upd_acc.copy()))
        if len(pool) > sc.consensus_max_readings:
            expired.append(pool.pop(0))
        st["unconfirmed"] += len(expired)
        if len(pool) < sc.consensus_min_inliers:
            return 0
        Hs = np.array([r[1] for r in pool])
        # Each innovation as of now: the updates since it was pooled moved the pose.
        moved = self._upd_acc[None, :] - np.array([r[4] for r in pool])
        ys = np.array([r[2] for r in pool]) - np.einsum("ij,ij->i", Hs, moved)
        var_s = np.array([r[3] for r in pool])
        res = pose_consensus(
            Hs,
            ys,
            var_s,
            self._P[:3, :3],
            sc.consensus_tol_m + 3.0 * np.sqrt(var_s),
            sc.consensus_min_inliers,
            sc.consensus_min_fraction,
            sc.consensus_distinct_m,
            sc.consensus_prior_chi2,
            sc.consensus_min_spread,
            sc.consensus_two_sided_m,
        )
        if isinstance(res, str):
            return 0
        inl = res.inliers
        pool.clear()
        self._update(np.arange(3), Hs[inl], ys[inl], np.diag(var_s[inl]), None)
        n = int(inl.sum())
        st["consensus"] += 1
        st["used"] += n
        st["outvoted"] += len(inl) - n
        self._sonar_streak = 0
        return n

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
        # While readings wait in the sonar pool, the sum of the pose corrections the updates
        # make: a pooled innovation is then brought up to date (y - H (acc_now - acc_then)).
        if not self._sonar_pool:
            return super()._update(idx, Hs, y, R, gate, huber, only)
        before = self._x[:3].copy()
        nis = super()._update(idx, Hs, y, R, gate, huber, only)
        d = self._x[:3] - before
        d[2] = wrap(d[2])
        self._upd_acc += d
        return nis

    # No dt_s: the offset model counts its own IMU periods.
    def update_yaw(self, yaw_rad: float, std_rad: float | None = None) -> float:  # type: ignore[override]
        """The inertial unit's anchored yaw, through the offset model (its own white std;
        the caller's ``std_rad`` is recorded but not used: it was meant for an absolute yaw)."""
        self._log("yaw", yaw_rad, std_rad)
        # The k-th yaw is the heading at the end of the k-th odometry increment (one of each
        # per tick). Arriving first it would be fused a tick early (a heading lag of a
        # tick's turn, 0.035 rad at 0.7 rad/s): hold it until that increment is in.
        self._n_yaw += 1
        if self._pending_yaw is not None:  # two yaws without an increment: fuse the older
            self._fuse_yaw(self._pending_yaw)
            self._pending_yaw = None
        if self._n_odom >= self._n_yaw:
            return self._fuse_yaw(yaw_rad)
        self._pending_yaw = yaw_rad
        return float("nan")

    def _fuse_yaw(self, yaw_rad: float) -> float:
        return super().update_yaw(yaw_rad, None, self.fcfg.imu_period_s)

    def update_pose_fix(self, pose, std, reset_chi2: float = 16.27) -> float:
        """An absolute pose measurement of the current pose (the rough start's match against
        the plan, start_fix.py) with stds (x, y, theta); the filter's correlations carry it
        to the inertial offset and any landmark. A fix the filter finds incredible (NIS
        above ``reset_chi2``, 99.9 % for 3 dof) means the filter went wrong while its prior
        was wide (a wall echo taken for another): the pose is then reset to the fix instead
        (:meth:`reset_pose`). Returns NIS."""
        self._log("pose_fix", [float(v) for v in pose], [float(v) for v in std])
        x, P = self._x, self._P
        y = np.array([pose[0] - x[0], pose[1] - x[1], wrap(pose[2] - x[2])])
        R = np.diag(np.square(np.asarray(std, float)))
        nis = float(y @ np.linalg.solve(P[:3, :3] + R, y))
        if nis > reset_chi2:
            self.reset_pose(pose, std)
            return nis
        return self._update(np.array([0, 1, 2]), np.eye(3), y, R, None)

    def reset_pose(self, pose, std) -> None:
        """The pose becomes ``pose`` with stds ``std``, uncorrelated with the rest; the
        inertial offset moves by the opposite of the heading change, so that the inertial
        yaw (theta + b) stays explained, and is as uncertain as the new heading."""
        x, P = self._x, self._P
        self._sonar_pool.clear()  # their innovations were against the pose being replaced
        dth = wrap(float(pose[2]) - x[2])
        var = np.square(np.asarray(std, float))
        offset_extra = max(float(P[IB, IB] + 2 * P[2, IB] + P[2, 2]), 0.0)  # var of theta + b
        P[:3, :] = 0.0
        P[:, :3] = 0.0
        P[:3, :3] = np.diag(var)
        x[0], x[1], x[2] = float(pose[0]), float(pose[1]), wrap(float(pose[2]))
        if P[IB, IB] > 0.0:
            x[IB] = wrap(x[IB] - dth)
            P[IB, IB] = offset_extra + var[2]
            P[2, IB] = P[IB, 2] = -var[2]
        self.resets += 1

    def measurement_cov(self, r_m: float) -> np.ndarray:
        fc = self.fcfg
        sr = fc.range_std_m + fc.range_std_per_m2 * r_m * r_m
        return np.diag([sr * sr, fc.bearing_std_rad**2])

    def observe_features(self, t_s: float, observations) -> int:
        """Feed one frame's FeatureObservations; returns how many updated the state."""
        if self._trace is not None:
            self._log(
                "feat",
                t_s,
                [
                    [int(o.point_id), bool(o.confirmed), float(o.range_m), float(o.bearing_rad)]
                    for o in observations
                ],
            )
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            return self._observe_features(t_s, observations)
        finally:
            self._cost_s.append(time.perf_counter() - t0)
            # Thread CPU time too: on a loaded machine wall time counts preemption.
            self._cpu_s.append(time.thread_time() - c0)
            if t_s >= self._next_hist_t and not self.history.full:
                self._next_hist_t = t_s + 1.0
                P = self.cov
                self.history.append(
                    [
                        round(t_s, 3),
                        *(float(v) for v in self.pose),
                        *(
                            float(P[i, j])
                            for i, j in ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))
                        ),
                    ]
                )

    def report(self) -> dict:
        """Counters, per-frame cost and the pose/covariance history (JSON-ready)."""
        c = self._cost_s.values() * 1e3
        u = self._cpu_s.values() * 1e3
        return {
            "frames": dict(self.frame_stats),
            "counts": dict(self.counts),
            "sonar": {**self.sonar_stats, "distrusted": list(self.sonar_distrusted)},
            "landmarks": len(self.info),
            "confirmed": len(self.landmarks()),
            "calibration": list(self.calibration),
            "noise_adaptation": {
                "q_scale": self.adapter.scale,
                "ups": self.adapter.ups,
                "downs": self.adapter.downs,
            },
            "frame_cost_ms": {
                "mean": float(c.mean()) if len(c) else 0.0,
                "p95": float(np.percentile(c, 95)) if len(c) else 0.0,
                "max": float(c.max()) if len(c) else 0.0,
            },
            "frame_cpu_ms": {
                "mean": float(u.mean()) if len(u) else 0.0,
                "p95": float(np.percentile(u, 95)) if len(u) else 0.0,
            },
            "history": self.history.tolist(),
        }

    def _mapping_allowed(self, t_s: float) -> bool:
        """False while a wide start prior has not been narrowed yet (FeatureSlamConfig)."""
        if self._mapping_since is not None:
            return True
        fc, P = self.fcfg, self._P
        if self._first_frame_t is None:
            self._first_frame_t = t_s
        pos_std = math.sqrt(max(float(np.linalg.eigvalsh(P[:2, :2]).max()), 0.0))
        if (
            pos_std <= fc.map_start_std_m
            and math.sqrt(max(P[2, 2], 0.0)) <= fc.map_start_yaw_std_rad
        ) or t_s - self._first_frame_t >= fc.hold_mapping_max_s:
            self._mapping_since = t_s
            return True
        return False

    def _observe_features(self, t_s: float, observations) -> int:
        fc = self.fcfg
        self.frame_stats["frames"] += 1
        if not self._mapping_allowed(t_s):
            self.frame_stats["held"] += 1
            return 0
        cand = [o for o in observations if o.confirmed and o.range_m <= fc.max_range_m]
        if not cand or fc.max_per_frame == 0:
            return 0
        chosen = self._choose(cand)
        known = [o for o in chosen if o.point_id in self.slot]
        accepted = self._joint_update(known, t_s) if known else 0
        for o in chosen:
            if o.point_id in self.slot:
                continue
            if len(self.info) >= fc.max_landmarks and not self._evict(t_s):
                continue
            res = self.observe(
                o.range_m,
                o.bearing_rad,
                self.measurement_cov(o.range_m),
                key=int(o.point_id),
                t_s=t_s,
            )
            accepted += res.status == "updated"
        self.prune(t_s)
        self.frame_stats["used"] += len(chosen)
        self.frame_stats["accepted"] += accepted
        return accepted

    def _joint_update(self, obs, t_s: float) -> int:
        """All sightings of landmarks already in the state in one stacked EKF update (one
        BLAS product instead of one per sighting): each is gated and Huber-weighted on its
        own NIS against the prior first, as the sequential updates would."""
        cfg, P = self.cfg, self._P
        rows, ys, Hs, Rs, js, redo = [], [], [], [], [], []
        for o in obs:
            j = self.slot[o.point_id]
            idx, H, y = self._lm_innovation(j, o.range_m, o.bearing_rad)
            R = self.measurement_cov(o.range_m)
            S = H @ P[np.ix_(idx, idx)] @ H.T + R
            nis = float(y @ np.linalg.solve(S, y))
            if nis > cfg.gate_chi2:
                self.counts["rejected"] += 1
                self.info[j].rejects += 1
                if not self.info[j].confirmed and self.info[j].rejects >= cfg.reinit_rejects:
                    redo.append(o)  # a bad first sighting: start again from this one
                continue
            if self.adapter.add(nis):
                self.q_scale = self.adapter.scale
            if cfg.huber_chi2 > 0.0 and nis > cfg.huber_chi2:
                R = R * math.sqrt(nis / cfg.huber_chi2)
            rows.append(idx[3:])
            ys.append(y)
            Hs.append(H)
            Rs.append(R)
            js.append(j)
        keep = self._jointly_compatible(rows, ys, Hs, Rs)
        for i in sorted(set(range(len(js))) - keep):  # the descriptor's id, refuted jointly
            self.counts["rejected"] += 1
            self.frame_stats["joint_rejected"] += 1
            self.info[js[i]].rejects += 1
        if len(keep) < len(js):
            sel = sorted(keep)
            rows, ys = [rows[i] for i in sel], [ys[i] for i in sel]
            Hs, Rs, js = [Hs[i] for i in sel], [Rs[i] for i in sel], [js[i] for i in sel]
        k = len(js)
        if k:
            self._joint(k, rows, ys, Hs, Rs, js, t_s)
        for o in redo:
            self.remove_landmark(o.point_id)
            self.counts["pruned"] -= 1
            self._add(
                int(o.point_id), o.range_m, o.bearing_rad, self.measurement_cov(o.range_m), t_s
            )
            self.counts["reinit"] += 1
        return k

    def _jointly_compatible(self, rows, ys, Hs, Rs) -> set[int]:
        """Which of a frame's individually gated sightings (their map point ids from ORB
        descriptors) are also jointly compatible: the pose error is common to all, so a
        wrong match that passes alone can be refuted by the others together. The largest
        subset whose stacked innovation passes the chi-square gate (association.jcbb, each
        sighting's only candidate its own id) is kept; usually that is all of them."""
        k = len(ys)
        if k < 2:
            return set(range(k))
        idx = np.concatenate([np.arange(3), *rows])
        model = JointModel(self._P[np.ix_(idx, idx)], list(Rs))
        for i in range(k):
            A = np.zeros((2, len(idx)))
            A[:, :3] = Hs[i][:, :3]
            A[:, 3 + 2 * i : 5 + 2 * i] = Hs[i][:, 3:]
            model.y[i, i], model.A[i, i] = ys[i], A
        prob = self.fcfg.joint_gate_prob
        assign = jcbb([[i] for i in range(k)], model, prob, self.cfg.association.max_nodes)
        return {i for i in range(k) if assign[i] == i}

    def _joint(self, k, rows, ys, Hs, Rs, js, t_s) -> None:
        idx = np.concatenate([np.arange(3), *rows])
        H = np.zeros((2 * k, 3 + 2 * k))
        R = np.zeros((2 * k, 2 * k))
        for i in range(k):
            H[2 * i : 2 * i + 2, :3] = Hs[i][:, :3]
            H[2 * i : 2 * i + 2, 3 + 2 * i : 5 + 2 * i] = Hs[i][:, 3:]
            R[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = Rs[i]
        self._update(idx, H, np.concatenate(ys), R, None)
        for j in js:
            self._accept(j, t_s)
        self.counts["updated"] += k

    def _choose(self, cand):
        """Points already in the state first, then new ones, at most max_per_frame, spread
        over bearing (one per bearing bin before a second from any bin)."""
        n = self.fcfg.max_per_frame
        in_state = [o for o in cand if o.point_id in self.slot]
        new = [o for o in cand if o.point_id not in self.slot]
        out = _spread(in_state, n)
        if len(out) < n:
            out += _spread(new, min(n - len(out), 3))  # a few new ones per frame at most
        return out

    def _evict(self, t_s: float) -> bool:
        """Drop the landmark unseen for longest (not one seen in the last second)."""
        if not self.info:
            return False
        j = min(range(len(self.info)), key=lambda i: self.info[i].last_seen_s)
        if t_s - self.info[j].last_seen_s < 1.0:
            return False
        self.remove_landmark(self.info[j].key)
        self.counts["pruned"] -= 1
        self.frame_stats["evicted"] += 1
        return True


def _spread(obs, n: int):
    if n <= 0 or not obs:
        return []
    bins: dict[int, list] = {}
    for o in sorted(obs, key=lambda o: o.range_m):
        bins.setdefault(int(math.floor(o.bearing_rad / 0.1)), []).append(o)
    out: list = []
    while len(out) < n and any(bins.values()):
        for k in sorted(bins):
            if bins[k] and len(out) < n:
                out.append(bins[k].pop(0))
    return out


__all__ = ["AgentEstimator", "FeatureSlamConfig", "slam_config"]
