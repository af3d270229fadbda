"""PoseEkf on synthetic data: motion model, yaw and landmark updates, consistency, SPD."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robot_agent.estimator import EkfConfig, PoseEkf, compose_odometry
from shared.codec import DecodeError


def _spd(P: np.ndarray) -> bool:
    return np.allclose(P, P.T) and np.all(np.linalg.eigvalsh(P) > 0)


def test_predict_follows_motion_model_and_grows_covariance():
    ekf = PoseEkf(EkfConfig(), 1.0, 2.0, math.pi / 2)
    traces = []
    for _ in range(50):
        ekf.predict_odometry(0.02, 0.0, 0.01)
        traces.append(np.trace(ekf.cov))
    x, y, th = 1.0, 2.0, math.pi / 2
    for _ in range(50):
        x, y, th = compose_odometry(x, y, th, 0.02, 0.0, 0.01)
    assert np.allclose(ekf.pose, [x, y, th])
    assert np.all(np.diff(traces) > 0)
    assert _spd(ekf.cov)


def test_yaw_update_wraps_innovation_across_pi():
    ekf = PoseEkf(EkfConfig(), 0.0, 0.0, math.pi - 0.01, pose_std=(0.1, 0.1, 0.1))
    nis = ekf.update_yaw(-math.pi + 0.01, std_rad=0.01)
    # The true difference is 0.02 rad, not ~2 pi: the estimate moves across +pi, not backwards.
    assert nis < 0.1
    assert abs(abs(ekf.theta_rad) - math.pi) < 0.01
    assert ekf.cov[2, 2] < 0.01**2


def test_range_bearing_gate_rejects_outlier_and_accepts_inlier():
    ekf = PoseEkf(EkfConfig(), 0.0, 0.0, 0.0)
    R = np.diag([0.05**2, 0.01**2])
    nis = ekf.update_range_bearing([3.0, 0.0], 4.0, 0.0, R)
    assert nis > 13.8 and ekf.rejected == 1 and np.allclose(ekf.pose, 0.0)
    ekf.update_range_bearing([3.0, 0.0], 2.95, 0.0, R)
    assert ekf.rejected == 1 and ekf.x_m > 0.0


def test_filter_is_consistent_on_a_simulated_loop():
    """Average NEES over many runs is near 3 (the state dimension) for a correct model."""
    rng = np.random.default_rng(7)
    cfg = EkfConfig()
    lms = np.array([[3.0, 0.0], [0.0, 3.0], [-3.0, 0.0], [0.0, -3.0]])
    R = np.diag([0.05**2, 0.02**2])
    nees = []
    for _ in range(20):
        truth = np.array([1.0, 0.0, math.pi / 2])
        ekf = PoseEkf(cfg, *truth, pose_std=(1e-3, 1e-3, 1e-3))
        ekf.P = np.diag([1e-6, 1e-6, 1e-6])
        for k in range(300):
            u = np.array([0.02, 0.0, 0.02])
            Q = np.diag(
                [
                    (cfg.trans_noise_frac * 0.02 + cfg.trans_floor_m) ** 2,
                    (cfg.lateral_noise_frac * 0.02 + cfg.trans_floor_m) ** 2,
                    (cfg.rot_noise_frac * 0.02 + cfg.rot_per_m_rad * 0.02 + cfg.rot_floor_rad) ** 2,
                ]
            )
            un = u + rng.multivariate_normal(np.zeros(3), Q)
            truth = np.array(compose_odometry(*truth, *un))
            ekf.predict_odometry(*u)
            if k % 5 == 0:
                lm = lms[k // 5 % 4]
                d = lm - truth[:2]
                z = np.array([np.hypot(*d), math.atan2(d[1], d[0]) - truth[2]])
                z += rng.multivariate_normal(np.zeros(2), R)
                ekf.update_range_bearing(lm, z[0], z[1], R)
            e = ekf.pose - truth
            e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
            nees.append(e @ np.linalg.solve(ekf.cov, e))
        assert _spd(ekf.cov)
    assert 1.5 < np.mean(nees) < 5.0


def test_config_validation():
    with pytest.raises(DecodeError):
        EkfConfig(yaw_meas_std_rad=0.0)
    with pytest.raises(DecodeError):
        EkfConfig(trans_noise_frac=-1.0)


def test_pose_only_baseline_replays_a_trace_at_the_frame_history_times():
    """benchmarks/slam_sim.py --replay runs PoseEkf on the agent's traced inputs."""
    from benchmarks.slam_sim import replay_pose_ekf

    trace = [["init", 1.0, 2.0, 0.0, [0.02, 0.02, 0.01]]]
    pose, truth = (1.0, 2.0, 0.0), {}
    for k in range(60):  # 3 s at 20 Hz: walk and turn, yaw from the truth, a frame every 0.1 s
        t = round(0.05 * (k + 1), 3)
        trace.append(["odom", 0.01, 0.0, 0.01, 0.0, t])
        pose = compose_odometry(*pose, 0.01, 0.0, 0.01)
        trace.append(["yaw", pose[2], 0.02])
        if k % 2 == 1:
            trace.append(["feat", t, []])
            truth[t] = pose
    hist = replay_pose_ekf(trace, {})
    assert hist.shape == (3, 10)
    assert np.allclose(hist[:, 0], [0.1, 1.1, 2.1])
    # Noise-free inputs: the filter follows the motion model exactly.
    assert np.allclose(hist[:, 1:4], [truth[t] for t in (0.1, 1.1, 2.1)], atol=1e-9)
    P = hist[-1]
    cov = np.array([[P[4], P[5], P[7]], [P[5], P[6], P[8]], [P[7], P[8], P[9]]])
    assert _spd(cov)
    # Overrides of the pose EKF's config reach it (more heading noise per turn: more variance).
    loose = replay_pose_ekf(trace, {"ekf.rot_noise_frac": "0.5"})
    assert loose[-1, 9] > P[9]
