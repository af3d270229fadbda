"""The sim's world: builds from the default scenario, looks textured, the fire flickers
while the red box does not, collisions are counted, config validation refuses nonsense."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import mujoco
import numpy as np
import pytest

from services.sim import textures
from services.sim.config import SimConfig
from services.sim.engine import Simulation
from services.sim.world import build_world
from shared.codec import DecodeError
from shared.messages import MotionCommand
from shared.robot_model import NAO, Intrinsics, project_world_point
from shared.scenario import DEFAULT_SCENARIO, load_scenario


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(DEFAULT_SCENARIO)


def test_world_builds_from_the_default_scenario(scenario):
    w = build_world(scenario, ["nao1", "nao2"])
    m = w.model
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(m.ngeom)}
    assert {f"wall/{i}" for i in range(len(scenario.walls))} <= names
    assert {f"furniture/{f.name}" for f in scenario.furniture} <= names
    assert {"floor/living", "floor/kitchen", "object/plate-1", "object/red-cushion"} <= names
    assert len(w.fire_geoms) == 2 and len(w.fire_materials) == SimConfig().fire_flicker_frames
    assert set(w.robots) == {"nao1", "nao2"}
    assert all(ri.camera >= 0 and ri.gyro_adr >= 0 for ri in w.robots.values())
    assert m.nlight >= 1 and not any(m.light_castshadow)
    assert m.vis.quality.offsamples == 0
    plate = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object/plate-1")
    assert 2 * m.geom_size[plate][0] == pytest.approx(0.24)


@pytest.mark.parametrize("name", sorted(textures.SURFACES))
def test_surface_textures_have_corners(name):
    img = textures.surface(name)
    assert img.dtype == np.uint8 and img.shape == (textures.SIZE, textures.SIZE, 3)
    assert np.array_equal(img, textures.surface(name))  # deterministic
    if name != "plain":
        n = len(
            cv2.FastFeatureDetector_create(threshold=10).detect(
                cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
            )
        )
        assert n >= 8, f"{name}: only {n} FAST corners"


def test_camera_images_have_corners(scenario):
    sim = Simulation(scenario, ["nao1", "nao2"], SimConfig(), seed=0)
    fast = cv2.FastFeatureDetector_create()
    for rid, rs in sim.sense().robots.items():
        gray = cv2.cvtColor(rs.camera.image, cv2.COLOR_RGB2GRAY)
        assert rs.camera.image.shape == (240, 320, 3)
        assert len(fast.detect(gray)) > 50, rid
    sim.close()


def _window(img, center, pose, head, half=6):
    intr = Intrinsics.from_fovy(320, 240, NAO.fovy_deg(320, 240))
    u, v, _ = project_world_point(np.array(center), pose, head[0], head[1], intr)
    u, v = int(round(u)), int(round(v))
    return img[v - half : v + half, u - half : u + half].astype(float)


def test_fire_flickers_and_the_red_box_stays_uniform(scenario):
    sim = Simulation(scenario, ["nao1", "nao2"], SimConfig(), seed=0)
    box_pose = (3.6, 3.6, math.atan2(0.5, 1.0))
    fire_pose = (9.3, 3.6, 0.0)
    sim.place("nao1", *box_pose, head_pitch=0.3)
    sim.place("nao2", *fire_pose)
    fires, boxes = [], []
    for _ in range(6):
        ts = sim.sense()
        if ts.robots["nao2"].camera is not None:
            fires.append(
                _window(ts.robots["nao2"].camera.image, (10.3, 3.6, 0.3), fire_pose, (0, 0))
            )
            # a point on the cushion's face towards the robot (its centre is 0.17 m behind it)
            boxes.append(
                _window(
                    ts.robots["nao1"].camera.image, (4.45, 4.02, 0.08), box_pose, (0, 0.3), half=3
                )
            )
        sim.advance()
    sim.close()
    assert len(fires) == 3
    fire_changes = [np.abs(a - b).mean() for a, b in zip(fires, fires[1:], strict=False)]
    box_changes = [np.abs(a - b).mean() for a, b in zip(boxes, boxes[1:], strict=False)]
    assert min(fire_changes) > 2.0, fire_changes
    assert max(box_changes) < 1.0, box_changes
    box = boxes[0]
    assert box[..., 0].mean() > 100 and box[..., 0].mean() > 3 * box[..., 1].mean()  # red
    assert box.reshape(-1, 3).std(axis=0).max() < 10  # smooth
    fire = fires[0]
    assert fire[..., 0].mean() > 150  # bright, red-orange-yellow
    assert fire.reshape(-1, 3).std(axis=0).max() > 10  # textured


def test_walking_into_a_wall_counts_one_collision(scenario):
    sim = Simulation(scenario, ["nao1"], SimConfig(), seed=0, render=False)
    sim.place("nao1", 1.5, 0.6, -math.pi / 2)  # 0.55 m from the south wall's face
    for k in range(120):
        sim.sense()
        sim.apply("nao1", MotionCommand("nao1", k, "Forwards", vx_mps=0.2))
        sim.advance()
    x, y, _ = sim.truth_pose("nao1")
    assert sim.collisions()["nao1"] == 1
    assert sim.other_collisions()["nao1"] == 1 and sim.robot_collisions()["nao1"] == 0
    assert y == pytest.approx(0.05 + NAO.body_radius_m, abs=0.02)  # stopped by the wall


def test_robots_collide_with_each_other(scenario):
    sim = Simulation(scenario, ["nao1", "nao2"], SimConfig(), seed=0, render=False)
    sim.place("nao1", 3.0, 1.9, 0.0)  # clear floor between the bottle and the coffee table
    sim.place("nao2", 4.0, 1.9, math.pi)
    for k in range(80):
        sim.sense()
        for rid in sim.ids:
            sim.apply(rid, MotionCommand(rid, k, "Forwards", vx_mps=0.2))
        sim.advance()
    assert sim.collisions() == {"nao1": 1, "nao2": 1}
    assert sim.robot_collisions() == {"nao1": 1, "nao2": 1}  # told apart from walls
    assert sim.other_collisions() == {"nao1": 0, "nao2": 0}
    assert (
        math.dist(sim.truth_pose("nao1")[:2], sim.truth_pose("nao2")[:2])
        > 2 * NAO.body_radius_m - 0.02
    )


def test_commands_are_clamped(scenario):
    sim = Simulation(scenario, ["nao1"], SimConfig(), seed=0, render=False)
    sim.apply(
        "nao1", MotionCommand("nao1", 0, "Forwards", vx_mps=5.0, wz_radps=-9.0, head_pitch_rad=3.0)
    )
    st = sim.state["nao1"]
    assert tuple(st.cmd_v) == (0.2, 0.0, -1.0)
    assert st.head[1] == pytest.approx(NAO.head_pitch_max_rad)


def test_config_validation():
    with pytest.raises(DecodeError):
        SimConfig(physics_timestep_s=0.003)
    with pytest.raises(DecodeError):
        SimConfig(imu_rate_hz=30.0)
    assert SimConfig().substeps == 10 and SimConfig().imu_samples == 5
