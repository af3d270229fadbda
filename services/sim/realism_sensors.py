"""Realism on top of the sensor noise of services/sim/sensors.py (pure numpy): sonar echoes
that depend on the incidence angle, cross-talk, ghosts and the blind zone; odometry slip
bursts and stumbles; head-encoder noise and camera-mount error; the start placement error.

Each model draws from its own generator, never from the sensor models' ones, so that the
``ideal`` profile (every model here off) gives the same noise sequence, bit for bit, as
before profiles existed.
"""

from __future__ import annotations

import math

import numpy as np

from services.sim.realism import HeadRealism, OdometryRealism, SonarRealism, StartRealism


def incidence_deg(dirs: np.ndarray, dists: np.ndarray, rays_per_row: int) -> np.ndarray:
    """Per ray: the angle (deg) between the ray and the normal of the surface it hits, from
    the hit points of its neighbours in the same horizontal row (a plane's hit points lie on
    a line). A hit without a hit neighbour (a thin object) counts as head-on (0 deg); a miss
    is NaN."""
    d = np.asarray(dists, float)
    hit = (d >= 0) & np.isfinite(d)
    pts = dirs[:, :2] * np.where(hit, d, 0.0)[:, None]
    out = np.full(len(d), np.nan)
    n = rays_per_row
    for row in range(len(d) // n):
        sl = slice(row * n, (row + 1) * n)
        p, h, u = pts[sl], hit[sl], dirs[sl, :2]
        for i in np.flatnonzero(h):
            a = i - 1 if i > 0 and h[i - 1] else i
            b = i + 1 if i + 1 < n and h[i + 1] else i
            t = p[b] - p[a]
            norm_t = float(np.hypot(*t))
            if a == b or norm_t < 1e-9:
                out[row * n + i] = 0.0
                continue
            ui = u[i] / max(float(np.hypot(*u[i])), 1e-12)
            # The ray is along the normal when it is perpendicular to the surface's tangent.
            cos_t = abs(float(ui @ t)) / norm_t
            out[row * n + i] = math.degrees(math.asin(min(1.0, cos_t)))
    return out


class SonarEchoes:
    """Which rays of a cone return an echo (specular surfaces), then the pair's faults."""

    def __init__(self, p: SonarRealism, rays_per_row: int, rng: np.random.Generator):
        self.p, self.n, self.rng = p, rays_per_row, rng

    def visible(self, dirs: np.ndarray, dists: np.ndarray) -> np.ndarray:
        """The ray distances with oblique echoes removed (-1) as the sonar would miss them:
        strong (near-normal) echoes always return; when only oblique ones exist, they are
        missed together with probability ``oblique_miss_prob``."""
        d = np.asarray(dists, float).copy()
        inc = incidence_deg(dirs, d, self.n)
        hit = np.isfinite(inc)
        strong = hit & (inc <= self.p.oblique_deg)
        miss = self.rng.random() < self.p.oblique_miss_prob
        if strong.any():
            d[hit & ~strong] = -1.0  # the strong echo comes back; the weak ones are lost
        elif miss:
            d[:] = -1.0
        return d

    def pair(
        self, left: float | None, right: float | None, min_m: float, max_m: float
    ) -> tuple[float | None, float | None]:
        """Cross-talk (a side hears the other's echo first), ghosts, the blind zone."""
        p, true = self.p, (left, right)
        out: list[float | None] = [left, right]
        u = self.rng.random(4)
        g = self.rng.uniform(min_m, max_m, 2)
        for k in (0, 1):
            other, mine = true[1 - k], out[k]
            if u[k] < p.crosstalk_prob and other is not None:
                mine = other if mine is None else min(mine, other)
            if u[2 + k] < p.ghost_prob:
                mine = float(g[k])
            if mine is not None and mine < p.blind_zone_m:
                mine = p.blind_zone_m  # too close: NAO says "something is close", no distance
            out[k] = mine
        return out[0], out[1]


class OdometryFaults:
    """Foot-slip bursts (the walking engine reports steps the body did not make) and
    stumbles (a heading change it does not see); applied to the reported increment."""

    def __init__(self, p: OdometryRealism, dt_s: float, rng: np.random.Generator):
        self.p, self.dt, self.rng = p, dt_s, rng
        self.burst_left_s = 0.0
        self.bursts = 0
        self.stumbles = 0

    def apply(self, ox: float, oy: float, oth: float, moving: bool) -> tuple[float, float, float]:
        p = self.p
        u = self.rng.random(2)
        z = self.rng.standard_normal()
        if not moving:
            return ox, oy, oth
        if self.burst_left_s <= 0 and u[0] < p.slip_bursts_per_min / 60.0 * self.dt:
            self.burst_left_s = p.slip_burst_s
            self.bursts += 1
        if self.burst_left_s > 0:
            self.burst_left_s -= self.dt
            k = 1.0 / (1.0 - p.slip_loss_frac)  # the feet made more step than the body moved
            ox, oy = ox * k, oy * k
        if u[1] < p.stumbles_per_min / 60.0 * self.dt:
            oth -= math.radians(p.stumble_std_deg) * z  # the body turned; odometry did not
            self.stumbles += 1
        return ox, oy, oth


class HeadEncoders:
    """Reported head angles: true + a per-robot constant mount error + encoder noise."""

    def __init__(self, p: HeadRealism, rng: np.random.Generator):
        self.p, self.rng = p, rng
        self.bias = rng.normal(0.0, math.radians(p.extrinsic_error_deg), 2)

    def read(self, yaw: float, pitch: float) -> tuple[float, float]:
        n = self.rng.normal(0.0, math.radians(self.p.encoder_noise_deg), 2)
        return float(yaw + self.bias[0] + n[0]), float(pitch + self.bias[1] + n[1])


def start_offset(p: StartRealism, rng: np.random.Generator) -> tuple[float, float, float]:
    """Where the robot is really put down relative to the plan's start (dx, dy, dyaw rad),
    clipped at 2 sigma (a person does not put it half a metre off)."""
    z = np.clip(rng.standard_normal(3), -2.0, 2.0)
    return (
        float(z[0] * p.xy_std_m),
        float(z[1] * p.xy_std_m),
        float(z[2] * math.radians(p.yaw_std_deg)),
    )
