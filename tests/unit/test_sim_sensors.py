"""Sim sensors: sonar ranges, seeded noise, odometry error, IMU, and the noise models alone."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from services.sim.config import SimConfig
from services.sim.engine import Simulation
from services.sim.sensors import (
    OdometryModel,
    OdometryParams,
    SonarModel,
    SonarParams,
)
from shared.geometry import relative_pose
from shared.messages import MotionCommand
from shared.scenario import DEFAULT_SCENARIO, load_scenario


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(DEFAULT_SCENARIO)


def _drive(sim: Simulation, ticks: int, vx: float = 0.15, wz: float = 0.0):
    out = []
    for _ in range(ticks):
        ts = sim.sense()
        out.append(ts)
        for rid in sim.ids:
            sim.apply(rid, MotionCommand(rid, ts.tick, "Forwards", vx_mps=vx, wz_radps=wz))
        sim.advance()
    return out


def test_sonar_sees_a_wall_at_the_right_distance(scenario):
    sim = Simulation(scenario, ["nao1"], SimConfig(), seed=1, render=False)
    # Facing the south wall (y = 0, 0.1 m thick, so its face is at y = 0.05) from y = 1.0:
    # the chest sonars sit 0.05 m forward, so the perpendicular range is 0.90 m.
    sim.place("nao1", 1.5, 1.0, -math.pi / 2)
    rays = sim.sonar_ranges("nao1", 1.5, 1.0, -math.pi / 2)
    for side in ("left", "right"):
        hits = rays[side][rays[side] >= 0]
        assert hits.min() == pytest.approx(0.90, abs=0.005)
    readings = [sim._sonar_reading("nao1", 1.5, 1.0, -math.pi / 2) for _ in range(200)]
    left = np.array([r.left_m for r in readings if r.left_m is not None])
    assert 150 < len(left) < 200  # a few dropouts, not many
    assert abs(left.mean() - 0.90) < 0.01 and 0.005 < left.std() < 0.05


def test_sonar_model_range_limits_and_dropouts():
    model = SonarModel(SonarParams(dropout_prob=0.0), 0.25, 2.55, np.random.default_rng(0))
    assert model.measure(np.array([-1.0, -1.0])) is None  # no echo at all
    assert model.measure(np.array([3.0, 4.0])) is None  # beyond the maximum range
    assert model.measure(np.array([0.05, 3.0])) == 0.25  # too close: saturates at the minimum
    assert model.measure(np.array([1.0, 2.0, 1.5])) == pytest.approx(1.0, abs=0.06)
    dropping = SonarModel(SonarParams(dropout_prob=0.5), 0.25, 2.55, np.random.default_rng(0))
    n_none = sum(dropping.measure(np.array([1.0])) is None for _ in range(400))
    assert 150 < n_none < 250


def test_same_seed_same_sensors_other_seed_other_noise(scenario):
    def run(seed):
        sim = Simulation(scenario, ["nao1", "nao2"], SimConfig(), seed=seed, render=False)
        return [
            (rs.imu.gyro_radps, rs.odometry.x_m, rs.sonar.left_m if rs.sonar else 0.0, rs.truth.x_m)
            for ts in _drive(sim, 40, wz=0.3)
            for rs in ts.robots.values()
        ]

    a, b, c = run(5), run(5), run(6)
    assert a == b
    assert [x[0] for x in a] != [x[0] for x in c]  # noise differs
    assert [x[3] for x in a] == [x[3] for x in c]  # ground truth does not depend on the noise seed


def test_odometry_is_biased_but_close(scenario):
    sim = Simulation(scenario, ["nao1"], SimConfig(), seed=3, render=False)
    ticks = _drive(sim, 200, vx=0.15, wz=0.05)  # from the start (1, 1) facing east
    last = ticks[-1].robots["nao1"]
    truth, odo = last.truth, last.odometry
    walked = math.hypot(truth.x_m - 1.0, truth.y_m - 1.0)
    err = math.hypot(odo.x_m - truth.x_m, odo.y_m - truth.y_m)
    assert walked > 1.2
    assert 1e-3 < err < 0.15 * walked
    assert sim.collisions()["nao1"] == 0


def test_odometry_model_scale_error():
    model = OdometryModel(
        OdometryParams(
            scale_sigma=0.05,
            slip_sigma_frac=0.0,
            turn_slip_sigma_frac=0.0,
            heading_drift_rad_per_m=0.0,
        ),
        (0.0, 0.0, 0.0),
        np.random.default_rng(1),
    )
    for _ in range(100):
        model.step(0.01, 0.0, 0.0)
    assert model.x == pytest.approx(model.scale * 1.0, rel=1e-9)
    assert model.scale != 1.0
    assert relative_pose((1, 1, math.pi / 2), (1, 2, math.pi / 2)) == pytest.approx((1.0, 0.0, 0.0))


def test_imu_sees_gravity_at_rest_and_the_gait_when_walking(scenario):
    cfg = SimConfig()
    sim = Simulation(scenario, ["nao1"], cfg, seed=2, render=False)
    sim.place("nao1", 1.0, 2.5, 0.0)
    rest = _drive(sim, 20, vx=0.0)
    walk = _drive(sim, 60, vx=0.2)
    acc_rest = np.array([a for ts in rest[5:] for a in ts.robots["nao1"].imu.accel_mps2])
    acc_walk = np.array([a for ts in walk[20:] for a in ts.robots["nao1"].imu.accel_mps2])
    gyro_rest = np.array([g for ts in rest[5:] for g in ts.robots["nao1"].imu.gyro_radps])
    gyro_walk = np.array([g for ts in walk[20:] for g in ts.robots["nao1"].imu.gyro_radps])
    assert len(rest[3].robots["nao1"].imu.sample_t_s) == cfg.imu_samples
    assert acc_rest[:, 2].mean() == pytest.approx(9.81, abs=0.2)
    assert acc_walk[:, 2].std() > 3 * acc_rest[:, 2].std()  # vertical bob
    assert gyro_walk[:, 0].std() > 3 * gyro_rest[:, 0].std()  # lateral sway (roll rate)


def test_sonar_sees_the_other_robot(scenario):
    sim = Simulation(scenario, ["nao1", "nao2"], SimConfig(), seed=1, render=False)
    sim.place("nao1", 3.0, 1.9, 0.0)
    sim.place("nao2", 4.0, 1.9, math.pi)
    rays = sim.sonar_ranges("nao1", 3.0, 1.9, 0.0)
    # centre 1.0 m ahead, body radius 0.16 m, sonar 0.05 m forward of the centre
    assert min(
        rays["left"][rays["left"] >= 0].min(), rays["right"][rays["right"] >= 0].min()
    ) == pytest.approx(1.0 - 0.16 - 0.05, abs=0.01)
