"""EkfSlam on synthetic worlds: mapping, scale calibration, gating, data association,
landmark management, and that the block-sparse Joseph update equals the dense one."""

from __future__ import annotations

import math

import numpy as np

from services.robot_agent.estimator.geometry import compose_odometry, wrap
from services.robot_agent.estimator.slam import NR, EkfSlam, SlamConfig

LMS = np.array([[4.0, 0.0], [0.0, 4.0], [-4.0, 0.0], [0.0, -4.0], [3.0, 3.0], [-3.0, -3.0]])


def _sight(truth, lm, rng, sr=0.05, sb=0.01):
    d = lm - truth[:2]
    return np.hypot(*d) + rng.normal(0, sr), wrap(
        math.atan2(d[1], d[0]) - truth[2] + rng.normal(0, sb)
    )


def _run(known: bool, seed=0, steps=1500, kv=0.9, kw=0.8):
    rng = np.random.default_rng(seed)
    truth = np.array([1.5, 0.0, math.pi / 2])
    ekf = EkfSlam(SlamConfig(), *truth, pose_std=(1e-3, 1e-3, 1e-3))
    R = np.diag([0.05**2, 0.01**2])
    errs = []
    for k in range(steps):
        v, w, dt = 0.15, 0.1, 0.1
        truth = np.array(compose_odometry(*truth, kv * v * dt, 0.0, kw * w * dt))
        ekf.predict_velocity(v, w, dt)
        if k % 3 == 0:
            for i, lm in enumerate(LMS):
                r, b = _sight(truth, lm, rng)
                if r < 4.5:
                    ekf.observe(r, b, R, key=i if known else None, t_s=k * dt)
        if not known and k % 20 == 0:
            ekf.prune(k * dt)
        errs.append(np.hypot(*(ekf.pose[:2] - truth[:2])))
    return ekf, np.array(errs)


def test_known_correspondences_map_and_learn_odometry_scales():
    ekf, errs = _run(known=True)
    assert len(ekf.landmarks()) == len(LMS)
    for i, xy in ekf.landmarks().items():
        assert np.hypot(*(xy - LMS[i])) < 0.15
    kv, kw = ekf.scales
    assert abs(kv - 0.9) < 0.05 and abs(kw - 0.8) < 0.05
    assert errs[-500:].max() < 0.2
    P = ekf.covariance
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > 0


def test_unknown_correspondences_find_each_landmark_once():
    ekf, errs = _run(known=False)
    lms = ekf.landmarks()
    assert len(lms) == len(LMS)
    for xy in lms.values():
        assert np.min(np.hypot(*(LMS - xy).T)) < 0.2
    assert errs[-500:].max() < 0.3


def test_outlier_is_gated_and_bad_first_sighting_is_reinitialised():
    ekf = EkfSlam(SlamConfig(), 0.0, 0.0, 0.0)
    R = np.diag([0.05**2, 0.01**2])
    assert ekf.observe(3.0, 0.0, R, key=7).status == "new"
    before = ekf.state
    assert ekf.observe(4.5, 0.0, R, key=7).status == "rejected"
    assert np.allclose(ekf.state, before)
    # Keep seeing it elsewhere: it was a bad first sighting, start again from the new ones.
    statuses = [ekf.observe(5.0, 0.5, R, key=7).status for _ in range(3)]
    assert statuses == ["rejected", "reinit", "updated"]


def test_tentative_landmarks_are_pruned():
    ekf = EkfSlam(SlamConfig(tentative_timeout_s=5.0), 0.0, 0.0, 0.0)
    ekf.observe(2.0, 1.0, t_s=0.0)
    for t in range(3):
        ekf.observe(3.0, -1.0, t_s=float(t))
    ekf.prune(10.0)
    assert len(ekf.info) == 1 and ekf.n == NR + 2
    assert len(ekf.landmarks()) == 1


def test_sparse_update_equals_dense_joseph_form():
    rng = np.random.default_rng(5)
    ekf = EkfSlam(SlamConfig(symmetrize_every=1), 0.0, 0.0, 0.3)
    for k in range(8):
        ekf.observe(rng.uniform(1, 4), rng.uniform(-3, 3), key=k)
        ekf.predict_velocity(0.2, 0.1, 0.5)
    x0, P0 = ekf.state, ekf.covariance
    R = np.diag([0.1**2, 0.02**2])
    j = ekf.slot[3]
    idx, Hs, y = ekf._lm_innovation(j, 2.0, 0.1)
    H = np.zeros((2, ekf.n))
    H[:, idx] = Hs
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    I_KH = np.eye(ekf.n) - K @ H
    P_dense = I_KH @ P0 @ I_KH.T + K @ R @ K.T
    ekf._update(idx, Hs, y, R, None)
    assert np.allclose(ekf.covariance, P_dense, atol=1e-12)
    assert np.allclose(ekf.state[3:], (x0 + K @ y)[3:])


def test_left_right_turn_asymmetry_is_learned_under_a_wiggling_command():
    """Commands alternate left/right with zero mean: a symmetric scale sees no drift to fit,
    the asymmetry state must explain the steady heading drift."""
    rng = np.random.default_rng(3)
    truth = np.array([1.0, 0.0, 0.0])
    cfg = SlamConfig(turn_asym_std=0.1)
    ekf = EkfSlam(cfg, *truth, pose_std=(1e-3, 1e-3, 1e-3))
    R = np.diag([0.05**2, 0.01**2])
    for k in range(3000):
        w = 0.4 if (k // 5) % 2 == 0 else -0.4
        dt = 0.05
        kw_true = 0.95 if w > 0 else 0.85
        truth = np.array(compose_odometry(*truth, 0.1 * dt, 0.0, kw_true * w * dt))
        ekf.predict_velocity(0.1, w, dt)
        if k % 4 == 0:
            for i, lm in enumerate(LMS):
                r, b = _sight(truth, lm, rng)
                if r < 6.0:
                    ekf.observe(r, b, R, key=i, t_s=k * dt)
    left, right = ekf.turn_scales
    assert abs(left - 0.95) < 0.03 and abs(right - 0.85) < 0.03
    assert abs(wrap(ekf.theta_rad - truth[2])) < 0.04


def test_huber_weight_limits_the_pull_of_a_gross_sighting():
    plain = EkfSlam(
        SlamConfig(gate_chi2=1e6, new_landmark_chi2=1e6), 0.0, 0.0, 0.0, pose_std=(0.3, 0.3, 0.1)
    )
    robust = EkfSlam(
        SlamConfig(gate_chi2=1e6, new_landmark_chi2=1e6, huber_chi2=4.0),
        0.0,
        0.0,
        0.0,
        pose_std=(0.3, 0.3, 0.1),
    )
    for ekf in (plain, robust):
        # A 2 m outlier on x, as uncertain as the pose itself (0.3 m).
        ekf._update(
            np.array([0, 1, 2]),
            np.eye(3)[:2],
            np.array([2.0, 0.0]),
            np.diag([0.3**2, 0.3**2]),
            None,
            ekf.cfg.huber_chi2,
        )
    assert abs(plain.x_m) > 0.8
    assert abs(robust.x_m) < 0.7 * abs(plain.x_m)


def test_lost_robot_recovers_after_a_streak_of_refused_sightings():
    R = np.diag([0.05**2, 0.01**2])
    cfg = SlamConfig(lost_after_rejects=3, lost_inflate_rad=0.6, lost_inflate_m=0.5)
    ekf = EkfSlam(cfg, 0.0, 0.0, 0.0, pose_std=(1e-3, 1e-3, 1e-3))
    for _ in range(4):
        for i, lm in enumerate(LMS[:4]):
            d = lm
            ekf.observe(float(np.hypot(*d)), math.atan2(d[1], d[0]), R, key=i)
    # The robot is actually turned by 0.5 rad but the filter is (over)confident it is not.
    statuses = []
    for _ in range(3):
        for i, lm in enumerate(LMS[:4]):
            statuses.append(
                ekf.observe(
                    float(np.hypot(*lm)), wrap(math.atan2(lm[1], lm[0]) - 0.5), R, key=i
                ).status
            )
    assert statuses[:2] == ["rejected", "rejected"] and ekf.counts["lost"] >= 1
    assert abs(ekf.theta_rad - 0.5) < 0.05
