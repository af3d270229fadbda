"""Sensor noise models (pure numpy): sonar, IMU, inertial unit, odometry.

Each model takes true quantities from the physics and returns what the robot's sensor
would report. Every robot has its own seeded ``np.random.Generator`` so that a run is
reproducible and two robots do not share noise. Parameters are frozen dataclasses with
units in their names; :class:`services.sim.config.SimConfig` holds one of each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from shared.codec import check

if TYPE_CHECKING:
    from services.sim.realism_sensors import OdometryFaults
from shared.geometry import compose_odometry, wrap


@dataclass(frozen=True)
class SonarParams:
    rays_per_cone: int = 13  # horizontal fan across the cone (5 deg apart for a 60 deg cone)
    elevations_deg: tuple[float, ...] = (0.0, 6.0)  # ray rows; >~15 deg down would hit the floor
    range_sigma_m: float = 0.01  # constant part of the range noise (1 sigma)
    range_sigma_frac: float = 0.01  # range-proportional part of the noise
    dropout_prob: float = 0.02  # chance that a reading is lost (reported as None)

    def __post_init__(self) -> None:
        check(self.rays_per_cone >= 1, "rays_per_cone", "must be >= 1")
        check(
            all(-15.0 <= e <= 45.0 for e in self.elevations_deg),
            "elevations_deg",
            "must be within [-15, 45] deg (lower rays hit the floor)",
        )
        check(
            self.range_sigma_m >= 0 and self.range_sigma_frac >= 0, "range_sigma_m", "must be >= 0"
        )
        check(0.0 <= self.dropout_prob < 1.0, "dropout_prob", "must be within [0, 1)")


@dataclass(frozen=True)
class ImuParams:
    gyro_sigma_radps: float = 0.005  # white noise per 100 Hz sample
    gyro_bias_sigma_radps: float = 0.003  # per-robot constant bias drawn at start
    accel_sigma_mps2: float = 0.05  # white noise per sample
    accel_bias_sigma_mps2: float = 0.05  # per-robot constant bias drawn at start
    angle_sigma_rad: float = 0.002  # noise of the inertial unit's roll/pitch/yaw
    yaw_drift_radps: float = 0.0003  # magnitude of the yaw drift rate (~1 deg/min), sign random
    yaw_walk_radps_sqrt_s: float = 0.0005  # random walk on the drifting yaw

    def __post_init__(self) -> None:
        for name in (
            "gyro_sigma_radps",
            "gyro_bias_sigma_radps",
            "accel_sigma_mps2",
            "accel_bias_sigma_mps2",
            "angle_sigma_rad",
            "yaw_drift_radps",
            "yaw_walk_radps_sqrt_s",
        ):
            check(getattr(self, name) >= 0.0, name, "must be >= 0")


@dataclass(frozen=True)
class OdometryParams:
    scale_sigma: float = 0.04  # per-robot translation scale error (1 sigma, fraction)
    turn_scale_sigma: float = 0.04  # per-robot rotation scale error
    slip_sigma_frac: float = 0.05  # per-tick translation noise as a fraction of the step
    turn_slip_sigma_frac: float = 0.05  # per-tick rotation noise as a fraction of the turn
    heading_drift_rad_per_m: float = 0.02  # magnitude of the heading bias per metre walked

    def __post_init__(self) -> None:
        for name in (
            "scale_sigma",
            "turn_scale_sigma",
            "slip_sigma_frac",
            "turn_slip_sigma_frac",
            "heading_drift_rad_per_m",
        ):
            check(getattr(self, name) >= 0.0, name, "must be >= 0")


def sonar_directions(yaw_deg: float, cone_deg: float, params: SonarParams) -> np.ndarray:
    """Unit ray directions (N, 3) of one cone in the robot frame (x forward, z up)."""
    n = params.rays_per_cone
    half = math.radians(cone_deg) / 2
    az = math.radians(yaw_deg) + (np.linspace(-half, half, n) if n > 1 else np.zeros(1))
    dirs = []
    for e in params.elevations_deg:
        el = math.radians(e)
        dirs.append(
            np.stack(
                [
                    np.cos(az) * math.cos(el),
                    np.sin(az) * math.cos(el),
                    np.full_like(az, math.sin(el)),
                ],
                axis=1,
            )
        )
    return np.concatenate(dirs, axis=0)


class SonarModel:
    """Minimum range over a cone's rays, with range noise, range limits and dropouts."""

    def __init__(
        self, params: SonarParams, min_range_m: float, max_range_m: float, rng: np.random.Generator
    ):
        self.p, self.min_r, self.max_r, self.rng = params, min_range_m, max_range_m, rng

    def measure(self, ray_dists: np.ndarray) -> float | None:
        """``ray_dists``: true distances of the cone's rays (< 0 or inf: no hit)."""
        d = np.asarray(ray_dists, float)
        d = d[(d >= 0) & np.isfinite(d)]
        # Draw both numbers every time so that the noise sequence does not depend on hits.
        drop = self.rng.random() < self.p.dropout_prob
        z = self.rng.standard_normal()
        if drop or d.size == 0:
            return None
        r = float(d.min())
        r += z * (self.p.range_sigma_m + self.p.range_sigma_frac * r)
        if r > self.max_r:
            return None
        return float(max(r, self.min_r))  # too close: the echo saturates at the minimum range


class ImuModel:
    """Gyro and accelerometer samples with white noise and a constant bias; the inertial
    unit's angles with noise and a slowly drifting yaw."""

    def __init__(self, params: ImuParams, rng: np.random.Generator):
        self.p, self.rng = params, rng
        self.gyro_bias = rng.normal(0.0, params.gyro_bias_sigma_radps, 3)
        self.accel_bias = rng.normal(0.0, params.accel_bias_sigma_mps2, 3)
        self.yaw_drift_rate = params.yaw_drift_radps * (1.0 if rng.random() < 0.5 else -1.0)
        self.yaw_error = 0.0

    def sample(
        self, gyro_true: np.ndarray, accel_true: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """One sample: true (3,) vectors -> measured (3,) vectors."""
        g, a = self.sample_batch(np.reshape(gyro_true, (1, 3)), np.reshape(accel_true, (1, 3)))
        return g[0], a[0]

    def sample_batch(
        self, gyro_true: np.ndarray, accel_true: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """k samples at once: true (k, 3) arrays -> measured (k, 3) arrays (one noise draw
        per tick instead of one per sample: the sim calls this once per robot and tick)."""
        g = np.asarray(gyro_true, float)
        a = np.asarray(accel_true, float)
        g = g + self.gyro_bias + self.rng.normal(0, self.p.gyro_sigma_radps, g.shape)
        a = a + self.accel_bias + self.rng.normal(0, self.p.accel_sigma_mps2, a.shape)
        return g, a

    def angles(
        self, roll: float, pitch: float, yaw: float, dt_s: float
    ) -> tuple[float, float, float]:
        self.yaw_error += self.yaw_drift_rate * dt_s + self.rng.normal(
            0, self.p.yaw_walk_radps_sqrt_s
        ) * math.sqrt(dt_s)
        n = self.rng.normal(0, self.p.angle_sigma_rad, 3)
        return (
            float(roll + n[0]),
            float(pitch + n[1]),
            float(wrap(yaw + self.yaw_error + n[2])),
        )


class OdometryModel:
    """The walking engine's own estimate: true step in the robot frame with a per-robot
    scale error, per-step slip noise and a heading drift proportional to distance walked;
    integrated into an odometry pose that starts at the robot's start pose."""

    def __init__(
        self, params: OdometryParams, start: tuple[float, float, float], rng: np.random.Generator
    ):
        self.p, self.rng = params, rng
        self.scale = 1.0 + rng.normal(0, params.scale_sigma)
        self.turn_scale = 1.0 + rng.normal(0, params.turn_scale_sigma)
        self.drift = params.heading_drift_rad_per_m * (1.0 if rng.random() < 0.5 else -1.0)
        self.x, self.y, self.theta = (float(v) for v in start)
        # Realism (services/sim/realism_sensors.OdometryFaults): slip bursts and stumbles on
        # the reported increment before it is integrated; None in the ideal profile.
        self.faults: OdometryFaults | None = None

    def step(self, dx: float, dy: float, dtheta: float) -> tuple[float, float, float]:
        """True increment (robot frame at the step's start) → reported increment; updates the pose."""
        z = self.rng.standard_normal(3)
        dist = math.hypot(dx, dy)
        ox = dx * self.scale + z[0] * self.p.slip_sigma_frac * dist
        oy = dy * self.scale + z[1] * self.p.slip_sigma_frac * dist
        oth = (
            dtheta * self.turn_scale
            + z[2] * self.p.turn_slip_sigma_frac * abs(dtheta)
            + self.drift * dist
        )
        if self.faults is not None:
            ox, oy, oth = self.faults.apply(ox, oy, oth, dist > 1e-6 or abs(dtheta) > 1e-6)
        x, y, th = compose_odometry(self.x, self.y, self.theta, ox, oy, oth)
        self.x, self.y, self.theta = float(x), float(y), float(th)
        return float(ox), float(oy), float(oth)
