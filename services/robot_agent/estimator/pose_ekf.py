"""Pose-only EKF for one robot (x, y, theta), built on filterpy's ExtendedKalmanFilter.

filterpy supplies the predict/update structure and its Joseph-form covariance update; this
subclass adds the planar odometry motion model, wrapping of angle innovations, gating, and
symmetrisation after every step so the covariance stays symmetric positive definite.

Inputs: odometry increments in the robot frame, an absolute world yaw (the agent passes the
inertial unit's yaw plus its start offset), and range-bearing sightings of known landmarks.

The agent runs :class:`~.agent.AgentEstimator` (EKF-SLAM); this filter is its pose-only
baseline on the agent's traced inputs (``benchmarks/slam_sim.py --replay``; default home, 60 s,
2 robots: ATE 0.014-0.028 m and NEES 33-40, over-confident as it takes the drifting inertial
yaw as absolute, vs the agent's 0.006-0.010 m, NEES 2.5-3.1, and dead reckoning's 0.85-0.93 m).
:class:`EkfConfig` is shared: its noise fractions and floors also feed AgentEstimator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from shared.codec import check

from .geometry import compose_odometry, odometry_jacobians, range_bearing, wrap


@dataclass(frozen=True)
class EkfConfig:
    """Noise model of the pose EKF. Standard deviations are 1 sigma."""

    # Forward error per metre travelled (walking odometry: foot slip, stride scale).
    trans_noise_frac: float = 0.05
    # Lateral error per metre travelled (sideways slip of a walking gait).
    lateral_noise_frac: float = 0.03
    # Heading error per radian turned (turn-rate scale error).
    rot_noise_frac: float = 0.05
    # Heading error per metre travelled (drift while walking straight).
    rot_per_m_rad: float = 0.03
    # Floor on the per-step translation std so a standing robot keeps a little uncertainty.
    trans_floor_m: float = 1e-4
    # Floor on the per-step heading std.
    rot_floor_rad: float = 1e-4
    # Std of an absolute yaw measurement from the inertial unit (integrated gyro, ~1 deg).
    yaw_meas_std_rad: float = 0.02
    # Gyro angle random walk: heading std grows with sqrt(time) when the gyro drives heading.
    gyro_arw_rad_per_sqrt_s: float = 0.005
    # Gyro rate-scale error (fraction of the integrated angle).
    gyro_scale_frac: float = 0.01
    # Chi-square gate for a 2-D range-bearing innovation (99.9 %, 2 dof); 0 disables gating.
    rb_gate_chi2: float = 13.8
    # Chi-square gate for a yaw innovation (99.9 %, 1 dof); 0 disables gating.
    yaw_gate_chi2: float = 0.0
    # Covariance diagonal floor kept after every step (keeps P positive definite).
    min_var: float = 1e-12

    def __post_init__(self) -> None:
        for name in (
            "trans_noise_frac",
            "lateral_noise_frac",
            "rot_noise_frac",
            "rot_per_m_rad",
            "trans_floor_m",
            "rot_floor_rad",
            "gyro_arw_rad_per_sqrt_s",
            "gyro_scale_frac",
            "rb_gate_chi2",
            "yaw_gate_chi2",
            "min_var",
        ):
            v = getattr(self, name)
            check(math.isfinite(v) and v >= 0.0, name, "must be a finite number >= 0")
        check(self.yaw_meas_std_rad > 0.0, "yaw_meas_std_rad", "must be > 0")


def odometry_noise(cfg: EkfConfig, dx: float, dy: float, dth: float) -> np.ndarray:
    """3x3 covariance of a robot-frame increment (dx, dy, dtheta) under ``cfg``."""
    d = math.hypot(dx, dy)
    sx = cfg.trans_noise_frac * d + cfg.trans_floor_m
    sy = cfg.lateral_noise_frac * d + cfg.trans_floor_m
    st = cfg.rot_noise_frac * abs(dth) + cfg.rot_per_m_rad * d + cfg.rot_floor_rad
    return np.diag([sx * sx, sy * sy, st * st])


def _angle_residual(idx: tuple[int, ...]):
    def residual(a, b):
        y = np.asarray(a, float) - np.asarray(b, float)
        for i in idx:
            y[i] = wrap(y[i])
        return y

    return residual


class PoseEkf(ExtendedKalmanFilter):
    """EKF over (x [m], y [m], theta [rad]) in the world frame."""

    def __init__(
        self, cfg: EkfConfig, x_m: float, y_m: float, theta_rad: float, pose_std=(0.02, 0.02, 0.01)
    ):
        super().__init__(dim_x=3, dim_z=1)
        self.cfg = cfg
        self.x = np.array([x_m, y_m, wrap(theta_rad)], dtype=float)
        self.P = np.diag(np.square(np.asarray(pose_std, dtype=float)))
        self.R = np.array([[cfg.yaw_meas_std_rad**2]])
        self._inc = (0.0, 0.0, 0.0)
        self.rejected = 0  # measurements refused by a gate

    # -- prediction -------------------------------------------------------------------------
    def predict_x(self, u=0):
        """filterpy hook: the nonlinear motion model (increment set by predict_odometry)."""
        self.x = np.array(compose_odometry(*self.x, *self._inc))

    def predict_odometry(
        self,
        dx_m: float,
        dy_m: float,
        dtheta_rad: float,
        dtheta_gyro_rad: float | None = None,
        dt_s: float = 0.0,
    ) -> None:
        """Apply a robot-frame increment measured at the step start.

        When ``dtheta_gyro_rad`` is given the heading change comes from the gyro instead of
        the (slippier) odometry, with the gyro noise model over ``dt_s`` seconds.
        """
        cfg = self.cfg
        Qu = odometry_noise(cfg, dx_m, dy_m, dtheta_rad)
        if dtheta_gyro_rad is not None:
            dtheta_rad = dtheta_gyro_rad
            sg = cfg.gyro_scale_frac * abs(dtheta_rad)
            Qu[2, 2] = (
                sg * sg + cfg.gyro_arw_rad_per_sqrt_s**2 * max(dt_s, 0.0) + cfg.rot_floor_rad**2
            )
        F, G = odometry_jacobians(float(self.x[2]), dx_m, dy_m)
        self.F = F
        self.Q = G @ Qu @ G.T
        self._inc = (dx_m, dy_m, dtheta_rad)
        self.predict()
        self._condition()

    # -- updates ----------------------------------------------------------------------------
    def update_yaw(self, yaw_rad: float, std_rad: float | None = None) -> float:
        """Absolute world yaw measurement; returns its NIS (computed before the update)."""
        std = self.cfg.yaw_meas_std_rad if std_rad is None else std_rad
        R = np.array([[std * std]])
        H = np.array([[0.0, 0.0, 1.0]])
        y = wrap(yaw_rad - float(self.x[2]))
        s = float(self.P[2, 2]) + std * std
        nis = y * y / s
        if self.cfg.yaw_gate_chi2 > 0.0 and nis > self.cfg.yaw_gate_chi2:
            self.rejected += 1
            return nis
        self.update(
            np.array([yaw_rad]),
            lambda x: H,
            lambda x: np.array([x[2]]),
            R=R,
            residual=_angle_residual((0,)),
        )
        self._condition()
        return nis

    def update_range_bearing(self, landmark_xy, r_m: float, bearing_rad: float, R) -> float:
        """Range-bearing sighting of a landmark at a known world position; returns NIS.

        ``R`` is the 2x2 measurement covariance (range m^2, bearing rad^2). Sightings whose
        NIS exceeds ``cfg.rb_gate_chi2`` are refused (counted in ``rejected``).
        """
        lm = np.asarray(landmark_xy, dtype=float)
        R = np.asarray(R, dtype=float)
        zhat, H, _ = range_bearing(self.x, lm)
        y = np.array([r_m - zhat[0], wrap(bearing_rad - zhat[1])])
        S = H @ self.P @ H.T + R
        nis = float(y @ np.linalg.solve(S, y))
        if self.cfg.rb_gate_chi2 > 0.0 and nis > self.cfg.rb_gate_chi2:
            self.rejected += 1
            return nis
        self.update(
            np.array([r_m, bearing_rad]),
            lambda x: range_bearing(x, lm)[1],
            lambda x: range_bearing(x, lm)[0],
            R=R,
            residual=_angle_residual((1,)),
        )
        self._condition()
        return nis

    def _condition(self) -> None:
        """Wrap heading, symmetrise P and keep its diagonal positive."""
        self.x[2] = wrap(float(self.x[2]))
        P = 0.5 * (self.P + self.P.T)
        d = np.diag_indices(3)
        P[d] = np.maximum(P[d], self.cfg.min_var)
        self.P = P

    # -- read-out ---------------------------------------------------------------------------
    @property
    def x_m(self) -> float:
        return float(self.x[0])

    @property
    def y_m(self) -> float:
        return float(self.x[1])

    @property
    def theta_rad(self) -> float:
        return float(self.x[2])

    @property
    def pose(self) -> np.ndarray:
        return np.array(self.x[:3], dtype=float)

    @property
    def cov(self) -> np.ndarray:
        return np.array(self.P[:3, :3], dtype=float)
