"""Sonar, odometry, head-encoder and start realism (services/sim/realism_sensors.py) on
synthetic geometry."""

from __future__ import annotations

import math

import numpy as np

from services.sim.realism import HeadRealism, OdometryRealism, SonarRealism, StartRealism
from services.sim.realism_sensors import (
    HeadEncoders,
    OdometryFaults,
    SonarEchoes,
    incidence_deg,
    start_offset,
)
from services.sim.sensors import SonarParams, sonar_directions

P = SonarParams(elevations_deg=(0.0,))


def _wall_dists(dirs: np.ndarray, dist_m: float, wall_yaw_deg: float) -> np.ndarray:
    """Distances along each ray to an infinite vertical wall whose normal points toward the
    sensor at ``wall_yaw_deg`` from forward, ``dist_m`` away."""
    n = np.array([math.cos(math.radians(wall_yaw_deg)), math.sin(math.radians(wall_yaw_deg))])
    cos = dirs[:, :2] @ n
    return np.where(cos > 1e-6, dist_m / np.maximum(cos, 1e-9), -1.0)


def test_incidence_of_a_wall_is_the_angle_to_its_normal():
    dirs = sonar_directions(0.0, 60.0, P)
    inc = incidence_deg(dirs, _wall_dists(dirs, 1.0, 0.0), P.rays_per_cone)
    az = np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0]))
    assert np.allclose(inc, np.abs(az), atol=3.0)
    inc = incidence_deg(dirs, _wall_dists(dirs, 1.0, 60.0), P.rays_per_cone)  # oblique wall
    assert np.all(inc[np.isfinite(inc)] > 29.0)
    one = np.full(len(dirs), -1.0)
    one[6] = 0.8  # a thin object: one ray only
    assert incidence_deg(dirs, one, P.rays_per_cone)[6] == 0.0


def test_oblique_echoes_are_missed_and_strong_ones_win():
    dirs = sonar_directions(0.0, 60.0, P)
    sonar = SonarRealism(oblique_deg=20.0, oblique_miss_prob=0.999)
    e = SonarEchoes(sonar, P.rays_per_cone, np.random.default_rng(0))
    oblique = _wall_dists(dirs, 1.0, 60.0)
    assert np.all(e.visible(dirs, oblique) < 0)  # only oblique echoes: lost
    head_on = _wall_dists(dirs, 1.0, 0.0)
    vis = e.visible(dirs, head_on)
    assert vis.min() >= 0 or np.any(vis > 0)
    kept = vis[vis >= 0]
    assert len(kept) < len(head_on) and abs(kept.min() - 1.0) < 1e-9
    never = SonarEchoes(SonarRealism(oblique_deg=20.0), P.rays_per_cone, np.random.default_rng(0))
    assert np.any(never.visible(dirs, oblique) > 0)  # miss probability 0: weak echo heard


def test_crosstalk_ghosts_and_blind_zone():
    rng = np.random.default_rng(2)
    talk = SonarEchoes(SonarRealism(crosstalk_prob=0.999), 13, rng)
    assert talk.pair(2.0, 0.8, 0.25, 2.55) == (0.8, 0.8)
    assert talk.pair(None, 1.2, 0.25, 2.55) == (1.2, 1.2)
    ghost = SonarEchoes(SonarRealism(ghost_prob=0.999), 13, rng)
    out = [ghost.pair(1.0, 1.0, 0.25, 2.55) for _ in range(20)]
    assert len({o[0] for o in out}) > 10 and all(0.25 <= o[0] <= 2.55 for o in out)
    blind = SonarEchoes(SonarRealism(blind_zone_m=0.25), 13, rng)
    assert blind.pair(0.2, 0.3, 0.2, 2.55) == (0.25, 0.3)  # presence, not the distance


def test_slip_bursts_over_report_steps_and_stumbles_turn_unseen():
    f = OdometryFaults(OdometryRealism(slip_bursts_per_min=1e6, slip_burst_s=1.0), 0.05, None)
    f.rng = np.random.default_rng(0)
    ox, oy, oth = f.apply(0.01, 0.0, 0.0, True)
    assert abs(ox - 0.01 / 0.7) < 1e-12 and f.bursts == 1
    assert f.apply(0.0, 0.0, 0.0, False) == (0.0, 0.0, 0.0)  # standing: nothing
    s = OdometryFaults(OdometryRealism(stumbles_per_min=1e6), 0.05, np.random.default_rng(1))
    jumps = [s.apply(0.01, 0.0, 0.0, True)[2] for _ in range(200)]
    assert s.stumbles == 200 and 0.05 < np.std(jumps) < 0.12  # 5 deg std


def test_head_encoders_have_a_constant_mount_error_and_noise():
    errs = []
    for seed in range(200):
        h = HeadEncoders(HeadRealism(encoder_noise_deg=0.0, extrinsic_error_deg=1.0),
                         np.random.default_rng(seed))  # fmt: skip
        a, b = h.read(0.1, 0.2), h.read(0.1, 0.2)
        assert a == b  # no noise: the same error every time
        errs.append(a[1] - 0.2)
    assert 0.7 < math.degrees(np.std(errs)) < 1.3


def test_start_offset_is_clipped_at_two_sigma():
    p = StartRealism(xy_std_m=0.1, yaw_std_deg=3.0)
    offs = np.array([start_offset(p, np.random.default_rng(s)) for s in range(500)])
    assert np.abs(offs[:, :2]).max() <= 0.2 + 1e-12
    assert 0.07 < offs[:, 0].std() < 0.11
    assert start_offset(StartRealism(), np.random.default_rng(0)) == (0.0, 0.0, 0.0)
