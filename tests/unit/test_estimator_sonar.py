"""Sonar against the plan: cone prediction vs brute-force ray casting, Jacobians, the cases
that are skipped, and the EKF update (recovery from an offset, gating of unplanned echoes)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robot_agent.estimator.agent import AgentEstimator
from services.robot_agent.estimator.pose_ekf import EkfConfig
from services.robot_agent.estimator.sonar_map import (
    EDGE,
    PERP,
    VERTEX,
    SonarMap,
    SonarUpdateConfig,
    rectangle_faces,
)
from shared.scenario import DEFAULT_SCENARIO, load_scenario


def room(w=4.0, h=4.0, extra=()):
    """A w x h room (walls as 0.1 m thick rectangles around it) plus extra boxes
    ((cx, cy), hx, hy, yaw)."""
    faces, kinds = [], []
    for c, hx, hy in (
        ((w / 2, -0.05), w / 2 + 0.1, 0.05),
        ((w / 2, h + 0.05), w / 2 + 0.1, 0.05),
        ((-0.05, h / 2), 0.05, h / 2 + 0.1),
        ((w + 0.05, h / 2), 0.05, h / 2 + 0.1),
    ):
        faces += rectangle_faces(c, hx, hy, 0.0)
        kinds += ["wall"] * 4
    for c, hx, hy, yaw in extra:
        faces += rectangle_faces(c, hx, hy, yaw)
        kinds += ["furniture"] * 4
    return SonarMap(faces, kinds)


def cast(smap: SonarMap, pose, side: str, rays: int) -> float:
    """Minimum hit distance of a fan of ``rays`` rays across the cone (brute force)."""
    o = smap.origin(pose)
    a0, a1 = (pose[2] + e for e in smap.edges[side])
    a = np.linspace(a0, a1, rays)[:, None]
    ux, uy = np.cos(a), np.sin(a)
    AO, D = smap.A - o, smap.D
    den = ux * D[:, 1] - uy * D[:, 0]
    with np.errstate(all="ignore"):
        t = (AO[:, 0] * D[:, 1] - AO[:, 1] * D[:, 0]) / den
        s = (AO[:, 0] * uy - AO[:, 1] * ux) / den
    t = np.where((t > 0) & (s >= 0) & (s <= 1), t, np.inf)
    return float(t.min())


def outside_obstacles(smap: SonarMap, pose) -> bool:
    sd = np.sum(smap.N * (smap.origin(pose) - smap.A), axis=1).reshape(-1, 4)
    return not (sd < 0.02).all(axis=1).any()


def test_prediction_matches_ray_casting_and_jacobian_matches_differences():
    smap = SonarMap.from_plan(load_scenario(DEFAULT_SCENARIO).plan())
    rng = np.random.default_rng(3)
    checked = 0
    while checked < 40:
        pose = np.array([rng.uniform(0.2, 10.8), rng.uniform(0.2, 4.8), rng.uniform(-3.1, 3.1)])
        if not outside_obstacles(smap, pose):
            continue
        for side in ("left", "right"):
            p = smap.predict(pose, side)
            ref = cast(smap, pose, side, 1201)
            if not math.isfinite(ref):
                assert not math.isfinite(p.range_m)
                continue
            assert p.range_m == pytest.approx(ref, abs=2e-3)
            assert p.range_m <= ref + 1e-9  # a fan of rays never sees nearer than the cone
            num = np.zeros(3)
            for i, h in enumerate((1e-5, 1e-5, 1e-6)):
                d = np.zeros(3)
                d[i] = h
                num[i] = (
                    smap.predict(pose + d, side).range_m - smap.predict(pose - d, side).range_m
                ) / (2 * h)
            assert np.allclose(p.H, num, atol=1e-3), (pose, side, p.kind)
            checked += 1


def test_cases_perp_edge_vertex_and_second_surface():
    smap = room(extra=[((3.0, 2.0), 0.3, 0.3, math.radians(45.0))])
    # Facing the west wall from 1 m: the perpendicular foot is inside the left cone.
    p = smap.predict(np.array([1.05, 1.0, math.pi]), "left")
    assert p.kind == PERP and p.range_m == pytest.approx(1.0, abs=1e-9)
    assert np.allclose(p.H, [1.0, 0.0, 0.0])
    # Walking along the south wall (x forward), 0.5 m from it: the right cone sees it
    # obliquely, its nearest echo is where the outer edge ray (-55 deg) meets the wall.
    p = smap.predict(np.array([1.0, 0.5, 0.0]), "right")
    assert p.kind == EDGE
    assert p.range_m == pytest.approx(0.5 / math.sin(math.radians(55.0)), abs=1e-9)
    # A box turned 45 deg straight ahead: its corner points at the robot.
    p = smap.predict(np.array([2.0, 2.0 - math.tan(math.radians(25.0)) * 0.5, 0.0]), "left")
    assert p.kind == VERTEX
    # Near a room corner, two walls nearly equally near: the second surface is reported.
    p = smap.predict(np.array([0.5, 0.5, math.radians(-160.0)]), "left")
    assert p.kind == EDGE and p.second_m - p.range_m < 0.05


def simulate(est, truth, smap_true, steps, rng, turn=0.35, speed=0.1, sonar_map=None):
    """Drive a loop in the room: perfect odometry, sonar from a 13-ray fan of the true
    geometry with the sim's noise (0.01 + 0.01 r); returns the truth pose."""
    dt = 0.05
    x, y, th = truth
    for k in range(steps):
        # Stay off the walls: turn when the truth gets near one.
        w = turn if (x < 0.8 or x > 3.2 or y < 0.8 or y > 3.2) else 0.05
        dx, dth = speed * dt, w * dt
        x, y, th = x + dx * math.cos(th), y + dx * math.sin(th), th + dth
        t = (k + 1) * dt
        est.predict_odometry(dx, 0.0, dth, t_s=t)
        if k % 2 == 0:
            z = []
            for side in ("left", "right"):
                r = cast(smap_true, (x, y, th), side, 13)
                r += rng.standard_normal() * (0.01 + 0.01 * r)
                z.append(r if r < 2.55 else None)
            est.update_sonar(t, z[0], z[1], sonar_map)
    return np.array([x, y, th])


def test_sonar_alone_recovers_from_an_offset():
    smap = room()
    cfg = SonarUpdateConfig(enabled=True)
    truth = np.array([2.0, 1.5, 0.3])
    # The filter starts 0.3 m off (x and y), told its start is that uncertain.
    est = AgentEstimator(EkfConfig(), 2.3, 1.2, 0.3, pose_std=(0.3, 0.3, 0.02), sonar=cfg)
    rng = np.random.default_rng(1)
    pose = simulate(est, truth, smap, 400, rng, sonar_map=smap)
    err = math.hypot(*(est.pose[:2] - pose[:2]))
    assert err < 0.05
    assert est.sonar_stats["used"] > 50
    # The same drive without the sonar map keeps the offset.
    est2 = AgentEstimator(EkfConfig(), 2.3, 1.2, 0.3, pose_std=(0.3, 0.3, 0.02), sonar=cfg)
    pose2 = simulate(est2, truth, smap, 400, np.random.default_rng(1), sonar_map=None)
    assert math.hypot(*(est2.pose[:2] - pose2[:2])) > 0.3


def test_gating_rejects_an_unplanned_obstacle():
    plan_map = room()
    # The real room has a box the plan does not know, 0.6 m ahead of the robot.
    true_map = room(extra=[((2.8, 2.0), 0.15, 0.4, 0.0)])
    cfg = SonarUpdateConfig(enabled=True)
    est = AgentEstimator(EkfConfig(), 2.0, 2.0, 0.0, pose_std=(0.02, 0.02, 0.01), sonar=cfg)
    rng = np.random.default_rng(2)
    for k in range(100):  # standing still in front of the box for 10 s
        t = (k + 1) * 0.1
        est.predict_odometry(0.0, 0.0, 0.0, t_s=t)
        z = [cast(true_map, (2.0, 2.0, 0.0), s, 13) for s in ("left", "right")]
        z = [r + rng.standard_normal() * (0.01 + 0.01 * r) for r in z]
        est.update_sonar(t, z[0], z[1], plan_map)
    assert est.sonar_stats["rejected"] >= 150
    assert math.hypot(est.x_m - 2.0, est.y_m - 2.0) < 0.01


def test_reading_waits_for_its_ticks_odometry():
    smap = room()
    cfg = SonarUpdateConfig(enabled=True)
    est = AgentEstimator(EkfConfig(), 1.0, 2.0, math.pi, pose_std=(0.05, 0.05, 0.01), sonar=cfg)
    est.predict_odometry(0.0, 0.0, 0.0, t_s=0.0)
    z = cast(smap, (0.9, 2.0, math.pi), "left", 13)
    # The reading of t = 0.05 arrives before the increment that takes the robot there.
    assert est.update_sonar(0.05, z, None, smap) == 0
    assert est.sonar_stats["readings"] == 0
    est.predict_odometry(0.1, 0.0, 0.0, t_s=0.05)
    assert est.sonar_stats["used"] == 1
    assert est.x_m == pytest.approx(0.9, abs=0.01)


def test_misplaced_furniture_is_doubted_and_walls_still_used():
    # The plan has a box 1.3 m ahead; in the room it stands 0.25 m farther and turned 30 deg.
    plan_map = room(extra=[((2.8, 2.0), 0.3, 0.5, 0.0)])
    true_map = room(extra=[((3.05, 2.0), 0.3, 0.5, math.radians(30.0))])
    cfg = SonarUpdateConfig(enabled=True)
    est = AgentEstimator(EkfConfig(), 1.5, 2.0, 0.0, pose_std=(0.02, 0.02, 0.01), sonar=cfg)
    rng = np.random.default_rng(4)
    th = 0.0
    for k in range(600):  # turning on the spot: the cones sweep the box and the walls
        t = (k + 1) * 0.1
        th += 0.05
        est.predict_odometry(0.0, 0.0, 0.05, t_s=t)
        z = [cast(true_map, (1.5, 2.0, th), s, 13) for s in ("left", "right")]
        z = [r + rng.standard_normal() * (0.01 + 0.01 * r) for r in z]
        est.update_sonar(t, z[0], z[1], plan_map)
    assert est.sonar_distrusted == ["object/4"]
    assert est.sonar_stats["doubtful"] > 50 and est.sonar_stats["used"] > 300
    assert math.hypot(est.x_m - 1.5, est.y_m - 2.0) < 0.02


def drive_with_sim_noise(seed: int, features=None, seconds: float = 60.0) -> float:
    """The sim's noise models in a 4 x 4 room (odometry scale, per-step slip and heading
    drift; inertial yaw with a drifting offset; sonar 0.01 + 0.01 r): average pose NEES at
    1 Hz of the agent's estimator fusing odometry, yaw and sonar."""
    from services.robot_agent.estimator.agent import FeatureSlamConfig

    rng = np.random.default_rng(seed)
    smap = room()
    est = AgentEstimator(EkfConfig(), 2.0, 1.5, 0.3, features=features or FeatureSlamConfig())
    x, y, th = 2.0, 1.5, 0.3
    scale, drift = 1.0 + rng.normal(0, 0.04), 0.02 * rng.choice([-1.0, 1.0])
    b, bdot = 0.0, 3e-4 * rng.choice([-1.0, 1.0])
    dt, vals = 0.05, []
    for k in range(int(seconds / dt)):
        w = 0.35 if (x < 0.8 or x > 3.2 or y < 0.8 or y > 3.2) else 0.05
        dx, dth = 0.1 * dt, w * dt
        x, y, th = x + dx * math.cos(th), y + dx * math.sin(th), th + dth
        t = (k + 1) * dt
        z = rng.standard_normal(3)
        est.predict_odometry(
            dx * scale + z[0] * 0.05 * dx,
            z[1] * 0.05 * dx,
            dth + z[2] * 0.05 * abs(dth) + drift * dx,
            t_s=t,
        )
        b += bdot * dt + rng.normal(0, 5e-4 * math.sqrt(dt))
        est.update_yaw(th + b + rng.normal(0, 0.002))
        if k % 2 == 0:
            r = [cast(smap, (x, y, th), s, 13) for s in ("left", "right")]
            r = [v + rng.standard_normal() * (0.01 + 0.01 * v) for v in r]
            est.update_sonar(t, *(v if v < 2.55 else None for v in r), smap)
        if k % 20 == 19 and t > 5.0:
            e = est.pose - np.array([x, y, th])
            e[2] = math.remainder(e[2], 2 * math.pi)
            vals.append(float(e @ np.linalg.solve(est.cov, e)))
    return float(np.mean(vals))


def test_filter_is_consistent_under_the_sims_noise():
    from services.robot_agent.estimator.agent import FeatureSlamConfig

    nees = [drive_with_sim_noise(s, seconds=30.0) for s in range(3)]
    # Average pose NEES of a consistent filter is 3 (3 dof); 25 samples per run.
    assert 1.5 < np.mean(nees) < 4.5, nees
    # The former odometry random walk (0.01 per sqrt m / rad) was over-cautious.
    loose = FeatureSlamConfig(
        trans_std_per_sqrt_m=0.01,
        rot_std_per_sqrt_rad=0.01,
        imu_yaw_white_std_rad=0.003,
        imu_yaw_walk_rad_per_sqrt_s=7e-4,
    )
    assert np.mean([drive_with_sim_noise(s, loose, 30.0) for s in range(3)]) < np.mean(nees)


def test_confident_but_wrong_pose_is_recovered_from_the_walls():
    # Pushed 0.3 m while it believes its pose to 2 cm: every wall reading fails the gate
    # until the filter takes itself to be lost and widens its covariance.
    smap = room()
    truth = np.array([2.0, 1.5, 0.3])
    runs = {}
    for lost in (40, 0):
        cfg = SonarUpdateConfig(enabled=True, lost_after_rejects=lost)
        est = AgentEstimator(EkfConfig(), 2.3, 1.2, 0.3, pose_std=(0.02, 0.02, 0.01), sonar=cfg)
        pose = simulate(est, truth, smap, 400, np.random.default_rng(5), sonar_map=smap)
        runs[lost] = (math.hypot(*(est.pose[:2] - pose[:2])), est.sonar_stats["lost"])
    assert runs[40][0] < 0.05 and runs[40][1] >= 1
    assert runs[0][0] > 0.2


def test_agent_core_fuses_sonar_against_its_plan():
    from services.robot_agent.config import AgentConfig
    from services.robot_agent.core import AgentCore
    from shared.messages import OdometryIncrement, SonarReading

    plan = load_scenario(DEFAULT_SCENARIO).plan("nao1")
    # The robot believes it starts 5 cm north of where it stands (1.0, 1.0), facing the
    # south wall (0.95 m from its sonar): the sonar pulls the estimate back.
    core = AgentCore("nao1", AgentConfig(), (1.0, 1.05), -math.pi / 2, plan)
    core.ekf._P[1, 1] = 0.05**2  # as unsure as it is wrong
    true_pose = (1.0, 1.0, -math.pi / 2)
    for k in range(1, 41):
        core.on_odometry(OdometryIncrement("nao1", k, k * 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        if k % 2 == 0:
            r = [cast(core.sonar_map, true_pose, s, 13) for s in ("left", "right")]
            core.on_sonar(SonarReading("nao1", k, k * 0.05, *(v if v < 2.55 else None for v in r)))
    assert core.ekf.sonar_stats["used"] >= 10
    assert abs(core.ekf.y_m - 1.0) < 0.01
