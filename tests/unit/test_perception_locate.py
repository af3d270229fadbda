"""Floor-plane location covariance (perception.locate) and the tracker's fusion of frames
that share one pose error (perception.tracker): Jacobians against finite differences and
Monte Carlo, growth with range, NEES against the sim's rendered truth."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from services.robot_agent.perception import (
    Detection,
    HazardTracker,
    Location,
    PerceptionConfig,
    floor_point,
    locate_full,
)
from shared.robot_model import NAO, Intrinsics
from tests.support import require

INTR = Intrinsics.from_fovy(320, 240, NAO.fovy_deg(320, 240))
POSE = (1.0, 2.0, 0.3)
PITCH = 0.35


def _det(u: float, v: float, kind: str = "bottle") -> Detection:
    return Detection(
        kind, (int(u) - 5, int(v) - 20, 10, 20), (u, v), 200.0, 1.0, centre_offset_m=0.035
    )


def test_pose_jacobian_is_the_derivative_of_the_projection():
    det = _det(200.0, 150.0)
    loc = locate_full(det, POSE, 0.1, PITCH, INTR, np.diag([1e-3, 1e-3, 1e-3]))
    num = np.zeros((2, 3))
    for i in range(3):
        p = np.array(POSE)
        p[i] += 1e-6
        q = floor_point(200.0, 150.0, p, 0.1, PITCH, INTR, 0.035)
        num[:, i] = (q - loc.xy) / 1e-6
    np.testing.assert_allclose(loc.jac_pose, num, atol=1e-4)
    np.testing.assert_allclose(loc.cov, loc.cov_frame + loc.cov_pose, atol=1e-12)
    assert loc.range_m == pytest.approx(math.dist(loc.xy, POSE[:2]), rel=1e-9)


def test_covariance_grows_with_range_like_r2_over_h():
    cfg = PerceptionConfig()
    radial = []
    for v in (230.0, 200.0, 170.0, 150.0, 135.0):  # rows toward the horizon: farther points
        loc = locate_full(_det(160.0, v), POSE, 0.0, PITCH, INTR, np.zeros((3, 3)), cfg)
        d = (loc.xy - np.array(POSE[:2])) / loc.range_m
        radial.append((loc.range_m, math.sqrt(d @ loc.cov_frame @ d)))
    r, s = np.array(radial).T
    assert np.all(np.diff(r) > 0) and np.all(np.diff(s) > 0)
    # Range derivative of a floor point w.r.t. the viewing angle is (h^2 + r^2) / h: the ratio
    # of sigmas follows it within 25 % (pixel and pitch errors are both angle errors).
    pred = NAO.head_pivot_height_m**2 + r**2
    assert np.allclose((s / s[0]) / (pred / pred[0]), 1.0, atol=0.25)


def test_frame_covariance_matches_monte_carlo_of_its_noise_sources():
    cfg = PerceptionConfig(
        pixel_sigma_px=2.0,
        head_pitch_sigma_rad=0.01,
        head_yaw_sigma_rad=0.01,
        camera_roll_sigma_rad=0.02,
    )
    u0, v0 = 250.0, 190.0
    loc = locate_full(_det(u0, v0), POSE, 0.2, PITCH, INTR, np.zeros((3, 3)), cfg)
    rng = np.random.default_rng(3)
    pts = []
    for _ in range(4000):
        du, dv = rng.normal(0.0, cfg.pixel_sigma_px, 2)
        roll = rng.normal(0.0, cfg.camera_roll_sigma_rad)
        # Roll rotates the image about its centre (small angle).
        u = u0 + du - roll * (v0 - INTR.cy)
        v = v0 + dv + roll * (u0 - INTR.cx)
        q = floor_point(
            u,
            v,
            POSE,
            0.2 + rng.normal(0.0, cfg.head_yaw_sigma_rad),
            PITCH + rng.normal(0.0, cfg.head_pitch_sigma_rad),
            INTR,
            0.035,
        )
        pts.append(q)
    mc = np.cov(np.array(pts).T)
    w_mc, w_lin = np.linalg.eigvalsh(mc), np.linalg.eigvalsh(loc.cov_frame)
    np.testing.assert_allclose(np.sqrt(w_lin), np.sqrt(w_mc), rtol=0.15)


def test_pose_covariance_enters_the_total():
    det = _det(160.0, 170.0)
    small = locate_full(det, POSE, 0.0, PITCH, INTR, np.diag([1e-6, 1e-6, 1e-6]))
    big = locate_full(det, POSE, 0.0, PITCH, INTR, np.diag([0.04, 0.04, 0.01]))
    np.testing.assert_allclose(small.cov_frame, big.cov_frame)
    assert np.all(np.linalg.eigvalsh(big.cov - small.cov) > 0.01)


# --- tracker: frames that share one pose error -----------------------------------------------


def _synthetic_location(truth, eps, rng, w_sd=0.08, p_sd=(0.08, 0.08, 0.03)):
    """One frame of an object at ``truth`` from a robot at POSE whose estimate is off by the
    pose error ``eps`` (shared by every frame of a trial) plus independent frame noise."""
    pcov = np.diag(np.square(p_sd))
    dx, dy = truth[0] - POSE[0], truth[1] - POSE[1]
    jac = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx]])
    w = np.diag([w_sd**2, (w_sd / 3) ** 2])
    xy = truth + jac @ eps + rng.multivariate_normal(np.zeros(2), w)
    return Location(xy, w + jac @ pcov @ jac.T, w, jac, pcov), pcov


def test_tracker_keeps_the_shared_pose_error_and_stays_consistent():
    truth = np.array([3.0, 2.5])
    rng = np.random.default_rng(11)
    nees_new, nees_indep = [], []
    for trial in range(100):
        _, pcov = _synthetic_location(truth, np.zeros(3), rng)
        eps = rng.multivariate_normal(np.zeros(3), pcov)
        new = HazardTracker(PerceptionConfig(), "r1")
        old = HazardTracker(PerceptionConfig(), "r1")
        for k in range(30):
            loc, _ = _synthetic_location(truth, eps, rng)
            new.update(0.1 * k, [("bottle", loc)])
            old.update(0.1 * k, [("bottle", loc.xy, loc.cov)])  # as if frames were independent
        for tr, out in ((new, nees_new), (old, nees_indep)):
            (t,) = tr.tracks("bottle")
            e = t.xy - truth
            out.append(float(e @ np.linalg.solve(t.cov, e)))
        if trial == 0:  # never below the pose part the frames share
            (t,) = new.tracks("bottle")
            assert np.linalg.eigvalsh(t.cov - loc.cov_pose).min() > -1e-9
    assert 1.0 < np.mean(nees_new) < 2.6, np.mean(nees_new)  # chi2(2) mean is 2
    assert np.mean(nees_indep) > 5.0  # independent fusion is over-confident


def test_tracker_weights_frames_by_their_own_noise():
    # Two frames with the same pose error part: the precise one dominates the position.
    tr = HazardTracker(PerceptionConfig(), "r1")
    z = np.zeros((2, 3))
    tr.update(
        0.0,
        [
            (
                "bottle",
                Location(
                    np.array([1.0, 1.0]), np.eye(2) * 0.01, np.eye(2) * 0.01, z, np.zeros((3, 3))
                ),
            )
        ],
    )
    tr.update(
        0.1,
        [
            (
                "bottle",
                Location(
                    np.array([1.3, 1.0]), np.eye(2) * 0.09, np.eye(2) * 0.09, z, np.zeros((3, 3))
                ),
            )
        ],
    )
    (t,) = tr.tracks("bottle")
    assert t.xy[0] == pytest.approx(1.0 + 0.3 * 0.01 / (0.01 + 0.09), abs=1e-9)


# --- against the sim's rendered truth ----------------------------------------------------------


def test_nees_of_located_objects_against_sim_truth():
    """Robot estimates off by a drawn pose error, objects located in rendered images: the
    covariance covers the error (no over-confident location)."""
    mujoco = pytest.importorskip("mujoco")
    world_mod = pytest.importorskip("services.sim.world")
    from services.robot_agent.perception import HazardDetector
    from shared.scenario import DEFAULT_SCENARIO, load_scenario

    os.environ.setdefault("MUJOCO_GL", "egl")
    sc = load_scenario(DEFAULT_SCENARIO)
    try:
        w = world_mod.build_world(sc, ["nao1"])
        renderer = mujoco.Renderer(w.model, 240, 320)
    except Exception as exc:  # noqa: BLE001 - no EGL on this machine
        require(False, f"cannot render: {exc}")
    kinds = {"bottle": "bottle", "plate": "plate", "toy": "toy"}
    objs = [o for o in sc.objects if o.kind in kinds]
    data = mujoco.MjData(w.model)
    ri = w.robots["nao1"]
    rng = np.random.default_rng(5)
    pcov = np.diag([0.05**2, 0.05**2, 0.03**2])
    values = []
    try:
        for o in objs:
            for rng_m in (1.2, 2.0, 3.0):
                for _ in range(2):
                    ang = rng.uniform(-math.pi, math.pi)
                    x = o.center_m[0] - rng_m * math.cos(ang)
                    y = o.center_m[1] - rng_m * math.sin(ang)
                    room = next(
                        (
                            r
                            for r in sc.rooms
                            if r.bounds_m[0] + 0.3 < x < r.bounds_m[2] - 0.3
                            and r.bounds_m[1] + 0.3 < y < r.bounds_m[3] - 0.3
                        ),
                        None,
                    )
                    if room is None:
                        continue
                    yaw = ang + rng.normal(0.0, 0.1)
                    data.qpos[:] = 0.0
                    data.qpos[ri.qpos["x"]], data.qpos[ri.qpos["y"]] = x, y
                    data.qpos[ri.qpos["yaw"]] = yaw
                    data.qpos[ri.qpos["head_pitch"]] = PITCH
                    mujoco.mj_forward(w.model, data)
                    renderer.update_scene(data, camera=ri.camera)
                    img = renderer.render().copy()
                    est = np.array([x, y, yaw]) + rng.multivariate_normal(np.zeros(3), pcov)
                    for d in HazardDetector().detect(img, 0.0):
                        loc = locate_full(d, est, 0.0, PITCH, INTR, pcov)
                        if loc is None or d.kind not in kinds:
                            continue
                        e = loc.xy - np.array(o.center_m[:2])
                        if d.kind == kinds[o.kind] and np.hypot(*e) < 0.8:
                            values.append(float(e @ np.linalg.solve(loc.cov, e)))
    finally:
        renderer.close()
    assert len(values) >= 10, values
    v = np.array(values)
    assert np.mean(v <= 9.21) >= 0.9, np.round(v, 2)  # chi2(2) 99 %: covers the error
    assert np.mean(v) < 4.0, np.round(v, 2)
