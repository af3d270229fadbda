"""The wide-prior sonar consensus: RANSAC over pooled readings finds the correction most of
them agree on, refuses a split or symmetric pool, and in the filter keeps an unplanned echo
from moving a hand-placed robot's pose (while a real start error is still corrected)."""

from __future__ import annotations

import math

import numpy as np

from services.robot_agent.estimator.agent import AgentEstimator
from services.robot_agent.estimator.pose_ekf import EkfConfig
from services.robot_agent.estimator.sonar_consensus import Consensus, pose_consensus
from services.robot_agent.estimator.sonar_map import SonarUpdateConfig
from tests.unit.test_estimator_sonar import cast, room, simulate

WIDE = np.diag([0.3**2, 0.3**2, 0.1**2])


def readings(delta, n, rng, noise=0.01):
    """n readings of walls in random directions, innovations from a true pose error."""
    a = rng.uniform(-math.pi, math.pi, n)
    H = np.stack([-np.cos(a), -np.sin(a), rng.uniform(-0.3, 0.3, n)], axis=1)
    return H, H @ delta + rng.normal(0.0, noise, n)


def consensus(H, y, **kw):
    args = dict(min_inliers=6, min_fraction=0.6, distinct_m=0.15)
    args.update(kw)
    return pose_consensus(H, y, np.full(len(y), 1e-4), WIDE, np.full(len(y), 0.08), **args)


def test_consensus_finds_the_error_and_outvotes_clutter():
    rng = np.random.default_rng(4)
    delta = np.array([0.22, -0.17, 0.04])
    H, y = readings(delta, 14, rng)
    y[[2, 7, 11]] -= np.array([0.6, 0.45, 0.9])  # echoes from things not in the plan
    res = consensus(H, y)
    assert isinstance(res, Consensus)
    assert np.hypot(*(res.delta_pose[:2] - delta[:2])) < 0.03
    assert not res.inliers[[2, 7, 11]].any() and res.inliers.sum() == 11


def test_consensus_refuses_too_few_and_a_split_pool():
    rng = np.random.default_rng(5)
    H, y = readings(np.array([0.2, 0.0, 0.0]), 5, rng)
    assert consensus(H, y) == "few"
    # Half the readings say one thing, half another: no majority.
    H1, y1 = readings(np.array([0.25, 0.0, 0.0]), 6, rng)
    H2, y2 = readings(np.array([-0.25, 0.1, 0.0]), 6, rng)
    assert consensus(np.vstack([H1, H2]), np.concatenate([y1, y2])) in ("split", "ambiguous")


def test_consensus_needs_readings_from_both_sides_and_optionally_several_directions():
    rng = np.random.default_rng(6)
    n = 10
    delta = np.array([0.2, -0.15, 0.0])
    # Walls along x only (a corridor): y is not seen. With a spread asked for, no consensus;
    # without (the default), a correction along x only, the prior keeping y.
    sx = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    Hx = np.stack([sx, np.zeros(n), np.zeros(n)], axis=1)
    yx = Hx @ delta + rng.normal(0.0, 0.01, n)
    assert consensus(Hx, yx, min_spread=0.1) == "few"
    res = consensus(Hx, yx)
    assert isinstance(res, Consensus)
    assert abs(res.delta_pose[0] - delta[0]) < 0.02 and abs(res.delta_pose[1]) < 1e-6
    # The same shift seen from one side only: one object, or a wall, ahead.
    Hs = np.stack([-np.ones(n), rng.uniform(-0.3, 0.3, n), np.zeros(n)], axis=1)
    Hs[:, :2] /= np.linalg.norm(Hs[:, :2], axis=1)[:, None]
    assert consensus(Hs, Hs @ delta) == "few"
    # Walls all around: found.
    H, y = readings(delta, 12, rng)
    res = consensus(H, y)
    assert isinstance(res, Consensus) and np.allclose(res.delta_pose[:2], delta[:2], atol=0.02)


def test_consensus_refuses_two_hypotheses_that_explain_the_pool_alike():
    # Two groups of readings, each all around the robot, 0.4 m apart in x.
    rng = np.random.default_rng(8)
    H1, y1 = readings(np.array([0.2, 0.0, 0.0]), 8, rng)
    H2, y2 = readings(np.array([-0.2, 0.0, 0.0]), 8, rng)
    H, y = np.vstack([H1, H2]), np.concatenate([y1, y2])
    assert consensus(H, y, min_fraction=0.4) == "ambiguous"


def test_wide_prior_filter_stays_honest_when_an_unplanned_box_hides_a_wall():
    # A robot put down by hand (0.3 m prior) 1.35 m from a box the plan does not know,
    # which hides the wall behind it. Alone, each of the box's echoes (0.6 m short) passes
    # the wide gate: the filter moves 0.55 m towards the box and is sure of it. Pooled, the
    # box's echoes and the wall behind the robot disagree: no correction is taken, and the
    # filter keeps its prior (wrong by its start error, but not overconfident).
    plan_map = room()
    true_map = room(extra=[((3.45, 2.0), 0.1, 0.3, 0.0)])
    truth = (2.0, 2.0)
    out = {}
    for std in (0.10, 0.0):
        cfg = SonarUpdateConfig(enabled=True, consensus_std_m=std)
        est = AgentEstimator(EkfConfig(), 2.1, 1.95, 0.0, pose_std=(0.3, 0.3, 0.05), sonar=cfg)
        rng = np.random.default_rng(7)
        th = 0.0
        for k in range(240):  # two turns in place, as the agent scans at its start
            t = (k + 1) * 0.05
            th += 0.05 * 0.6
            est.predict_odometry(0.0, 0.0, 0.05 * 0.6, t_s=t)
            if k % 2 == 0:
                z = [cast(true_map, (truth[0], truth[1], th), s, 13) for s in ("left", "right")]
                z = [r + rng.standard_normal() * (0.01 + 0.01 * r) for r in z]
                est.update_sonar(t, *(r if r < 2.55 else None for r in z), plan_map)
        e = np.array([est.x_m - truth[0], est.y_m - truth[1]])
        out[std] = (float(np.hypot(*e)), float(e @ np.linalg.solve(est._P[:2, :2], e)))
        out[std, "stats"] = dict(est.sonar_stats)
    assert out[0.10, "stats"]["pooled"] > 20
    assert out[0.10][0] < 0.15 and out[0.10][1] < 6.0  # its start error, inside its covariance
    assert out[0.0][0] > 0.5 and out[0.0][1] > 1000.0  # moved to the box, and sure of it


def test_start_error_is_still_corrected_through_the_pool():
    smap = room()
    truth = np.array([2.0, 1.5, 0.3])
    cfg = SonarUpdateConfig(enabled=True)
    est = AgentEstimator(EkfConfig(), 2.3, 1.2, 0.3, pose_std=(0.3, 0.3, 0.02), sonar=cfg)
    pose = simulate(est, truth, smap, 400, np.random.default_rng(1), sonar_map=smap)
    assert math.hypot(*(est.pose[:2] - pose[:2])) < 0.05
    assert est.sonar_stats["consensus"] >= 1
