"""EkfSlam options of slam25b on synthetic data: landmark random walk, no time noise at
standstill, sighting timing noise, PDA pose-only updates of ambiguous clusters, the
unmapped-landmark rival, hypothesis-level rivals (joint_rivals), and the RTS-smoothed
single-robot filter (evaluation/mrclam/single_rts.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evaluation.mrclam.single_rts import StoredEkfSlam, smooth
from services.robot_agent.estimator.association import (
    AssociationConfig,
    JointModel,
    jcbb,
    joint_rivals,
    unmapped,
)
from services.robot_agent.estimator.geometry import range_bearing
from services.robot_agent.estimator.slam import NR, EkfSlam, SlamConfig
from shared.codec import DecodeError

R = np.diag([0.05**2, 0.01**2])


def _with_landmark(cfg: SlamConfig) -> EkfSlam:
    ekf = EkfSlam(cfg, 0.0, 0.0, 0.0)
    ekf.observe(2.0, 0.3, R, key=1, t_s=0.0)
    return ekf


def test_landmark_random_walk_adds_its_rate_times_time():
    ekf = _with_landmark(SlamConfig(landmark_rw_m2_per_s=1e-3))
    before = ekf.covariance[NR, NR]
    ekf.predict_velocity(0.0, 0.0, 10.0)
    assert ekf.covariance[NR, NR] == pytest.approx(before + 1e-2, rel=1e-9)
    still = _with_landmark(SlamConfig())
    b2 = still.covariance[NR, NR]
    still.predict_velocity(0.0, 0.0, 10.0)
    assert still.covariance[NR, NR] == pytest.approx(b2, rel=1e-12)  # default: static


def test_no_time_noise_at_standstill_when_configured():
    quiet = EkfSlam(SlamConfig(time_noise_while_still=False), 0.0, 0.0, 0.0)
    p0 = quiet.cov.copy()
    quiet.predict_velocity(0.0, 0.0, 30.0)
    np.testing.assert_allclose(quiet.cov, p0, atol=1e-9)
    quiet.predict_velocity(0.2, 0.0, 1.0)  # moving: the time terms count again
    assert quiet.cov[1, 1] > p0[1, 1] + 1e-5
    default = EkfSlam(SlamConfig(), 0.0, 0.0, 0.0)
    default.predict_velocity(0.0, 0.0, 30.0)
    assert default.cov[2, 2] > p0[2, 2] + 0.02**2 * 29  # legged default: time noise at rest


def test_timing_noise_inflates_bearing_only_while_turning():
    ekf = EkfSlam(SlamConfig(timing_std_s=0.1), 0.0, 0.0, 0.0)
    np.testing.assert_allclose(ekf._meas_cov(R, 2.0, 0.3), R)  # at rest: as given
    ekf.predict_velocity(0.0, 1.0, 0.1)  # turning at 1 rad/s
    Rt = ekf._meas_cov(R, 2.0, 0.3)
    assert Rt[1, 1] == pytest.approx(R[1, 1] + 0.1**2, rel=1e-6)
    assert Rt[0, 0] == pytest.approx(R[0, 0])  # pure rotation: the range does not change
    with pytest.raises(DecodeError):
        SlamConfig(timing_std_s=-1.0)


def _cluster_filter(pda: bool) -> EkfSlam:
    """Two confirmed landmarks 2 cm apart (the sensor cannot tell them apart), a robot whose
    estimate is 0.3 m off to the side of the truth (at the origin)."""
    cfg = SlamConfig(
        association=AssociationConfig(pda_ambiguous=pda, min_likelihood_ratio=10.0),
        tentative_updates_pose=False,
    )
    ekf = EkfSlam(cfg, 0.0, 0.0, 0.0, pose_std=(0.01, 0.01, 0.001))
    for k, (x, y) in enumerate([(3.0, 0.0), (3.0, 0.02)]):
        z, _, _ = range_bearing(np.zeros(3), np.array([x, y]))
        for _ in range(3):
            ekf.observe(z[0], z[1], R, key=k, t_s=0.0)
    ekf.co_seen.add((0, 1))
    ekf._x[1] += 0.3  # the pose drifted sideways; its covariance says so
    ekf._P[1, 1] += 0.3**2
    return ekf


def test_pda_corrects_the_pose_from_an_ambiguous_cluster_and_leaves_the_map():
    plain, pda = _cluster_filter(False), _cluster_filter(True)
    lm0 = pda.state[NR:].copy()
    z, _, _ = range_bearing(np.zeros(3), np.array([3.0, 0.01]))
    for ekf in (plain, pda):
        res = ekf.observe_frame([(z[0], z[1], R)], t_s=1.0)
        assert res[0].status == "ambiguous"
    assert plain.y_m == pytest.approx(0.3)  # unused: the pose stays off
    assert abs(pda.y_m) < 0.1 and pda.pda_updates == 1
    np.testing.assert_allclose(pda.state[NR:], lm0)  # pose-only: the map is untouched


def test_pda_skips_candidates_the_sensor_can_tell_apart():
    ekf = _cluster_filter(True)
    ekf._x[NR + 3] += 0.5  # the second landmark 0.5 m away: a bimodal, not a blur
    ekf._P[1, 1] += 1.0  # so vague a pose that both are in the gate
    z, _, _ = range_bearing(np.zeros(3), np.array([3.0, 0.0]))
    ekf.observe_frame([(z[0], z[1], R)], t_s=1.0)
    assert ekf.pda_updates == 0


def _row_model(pose_std_m: float, zs, lms):
    pose = np.zeros(3)
    d = 3 + 2 * len(lms)
    P = np.zeros((d, d))
    P[:3, :3] = np.diag([pose_std_m**2, pose_std_m**2, 0.001**2])
    for j in range(len(lms)):
        P[3 + 2 * j : 5 + 2 * j, 3 + 2 * j : 5 + 2 * j] = np.eye(2) * 1e-4
    model = JointModel(P, [R] * len(zs))
    for i, z in enumerate(zs):
        for j, lm in enumerate(lms):
            zh, Hp, Hl = range_bearing(pose, np.asarray(lm, float))
            A = np.zeros((2, d))
            A[:, :3], A[:, 3 + 2 * j : 5 + 2 * j] = Hp, Hl
            model.y[i, j] = np.array([z[0] - zh[0], math.remainder(z[1] - zh[1], math.tau)])
            model.A[i, j] = A
    return model


def test_unmapped_rival_refuses_a_pairing_a_vague_pose_cannot_support():
    lm = [(3.0, 0.0)]
    z, _, _ = range_bearing(np.zeros(3), np.array([3.05, 0.0]))
    log_new = [math.log(0.5 * z[0])]  # half a landmark per m^2
    sharp, vague = _row_model(0.05, [z], lm), _row_model(3.0, [z], lm)
    assert unmapped([0], sharp, log_new, 1.0) == set()
    assert unmapped([0], vague, log_new, 1.0) == {0}
    assert unmapped([0], vague, log_new, 0.0) == set()  # 0 disables
    with pytest.raises(DecodeError):
        AssociationConfig(min_new_ratio=-1.0)


def test_joint_rivals_flag_a_row_shifted_by_one():
    """Three landmarks in a row 1 m apart; the robot sees two neighbours. With a pose
    uncertain by metres a shift by one fits as well; with a sharp pose it does not."""
    lms = [(3.0, -1.0), (3.0, 0.0), (3.0, 1.0)]
    zs = [range_bearing(np.zeros(3), np.array(p))[0] for p in lms[:2]]
    cfg = AssociationConfig(min_likelihood_ratio=10.0)
    for std, flagged in ((2.0, True), (0.05, False)):
        model = _row_model(std, zs, lms)
        cands = [[0, 1, 2], [0, 1, 2]] if std > 1 else [[0], [1]]
        assign = jcbb(cands, model, cfg.gate_prob, cfg.max_nodes)
        assert assign == [0, 1]
        assert bool(joint_rivals(assign, cands, model, cfg)) is flagged


def _synthetic_run(seed: int = 3, bogus: bool = False):
    """A robot driving a circle among four landmarks, biased odometry (turn scale 0.95),
    noisy sightings in its first and last 5 s only (a loop closed after a blind stretch:
    what smoothing is for); returns (stored filter, times, true poses at them)."""
    rng = np.random.default_rng(seed)
    lms = np.array([[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0], [0.0, -2.0]])
    f = StoredEkfSlam(SlamConfig(), 0.0, -1.0, 0.0)
    truth, t = np.array([0.0, -1.0, 0.0]), 0.0
    times, poses = [0.0], [truth.copy()]
    for k in range(600):
        v, w, dt = 0.2, 0.2, 0.1
        truth = truth + [v * dt * math.cos(truth[2]), v * dt * math.sin(truth[2]), 0.95 * w * dt]
        f.predict_velocity(v, w, dt)
        t += dt
        f.checkpoint(t)
        if bogus and k == 300:  # a landmark started from one sighting...
            f.observe(1.0, 0.0, R, key=99, t_s=t)
        if bogus and k == 320:  # ...and dropped before it was seen again
            f.remove_landmark(99)
        if k % 5 == 0 and (k < 50 or k > 550):
            for key, lm in enumerate(lms):
                z, _, _ = range_bearing(truth, lm)
                if z[0] < 2.5:
                    zn = z + rng.normal(0, [0.05, 0.01])
                    f.observe(zn[0], zn[1], R, key=key, t_s=t)
            f.checkpoint(t)
        times.append(t)
        poses.append(truth.copy())
    f.finish()
    return f, np.array(times), np.array(poses)


def test_rts_over_the_stored_filter_beats_the_filter_and_agrees_at_the_end():
    f, times, poses = _synthetic_run()
    t, xs, Ps, nfixed = smooth(f)
    assert nfixed == 3  # the inertial states are fixed (zero prior std) and dropped
    filt = np.array([x[:2] for x in f.x_post])
    sm = np.array([x[:2] for x in xs])
    truth = np.array([poses[np.argmin(abs(times - tk))][:2] for tk in t])
    e_f = np.sqrt(np.mean(np.sum((filt - truth) ** 2, axis=1)))
    e_s = np.sqrt(np.mean(np.sum((sm - truth) ** 2, axis=1)))
    assert e_s < 0.8 * e_f
    np.testing.assert_allclose(sm[-1], filt[-1], atol=1e-9)  # smoothed = filtered at the end
    assert all(np.all(np.linalg.eigvalsh(P) > -1e-9) for P in Ps[::50])


def test_stored_filter_is_the_plain_filter():
    """The record hooks change nothing: the stored run equals EkfSlam's."""
    f, _, _ = _synthetic_run(seed=5)
    g = EkfSlam(SlamConfig(), 0.0, -1.0, 0.0)
    rng = np.random.default_rng(5)
    lms = np.array([[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0], [0.0, -2.0]])
    truth, t = np.array([0.0, -1.0, 0.0]), 0.0
    for k in range(600):
        truth = truth + [0.02 * math.cos(truth[2]), 0.02 * math.sin(truth[2]), 0.95 * 0.02]
        g.predict_velocity(0.2, 0.2, 0.1)
        t += 0.1
        if k % 5 == 0 and (k < 50 or k > 550):
            for key, lm in enumerate(lms):
                z, _, _ = range_bearing(truth, lm)
                if z[0] < 2.5:
                    zn = z + rng.normal(0, [0.05, 0.01])
                    g.observe(zn[0], zn[1], R, key=key, t_s=t)
    np.testing.assert_allclose(f.state, g.state, atol=1e-12)


def test_a_dropped_landmark_leaves_the_smoothed_run_as_if_it_never_was():
    """Starting a landmark (an augmentation, no pose update) and dropping it unseen is a
    marginalisation: the stored selection keeps the smoothed poses those of the plain run."""
    a, _, _ = _synthetic_run(seed=7)
    b, _, _ = _synthetic_run(seed=7, bogus=True)
    assert len(b.info) == len(a.info) and 99 not in b.slot
    ta, xa, _, _ = smooth(a)
    tb, xb, Pb, _ = smooth(b)
    # Instants in between held it (two states more), and the smoothed poses are the same.
    assert len(b.x_post[-1]) == len(a.x_post[-1])
    assert any(len(xb_) == len(xa_) + 2 for xa_, xb_ in zip(a.x_post, b.x_post, strict=True))
    np.testing.assert_array_equal(tb, ta)
    for k in range(len(ta)):
        np.testing.assert_allclose(xb[k][:3], xa[k][:3], atol=1e-7)
    assert all(np.all(np.linalg.eigvalsh(P) > -1e-9) for P in Pb[::50])
