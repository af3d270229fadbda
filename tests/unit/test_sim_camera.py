"""The sim's head camera agrees with shared.robot_model: a marker at a known world point
renders at the pixel project_world_point predicts (perception relies on it)."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest

from services.sim.world import build_spec
from shared.robot_model import NAO, Intrinsics, project_world_point
from shared.scenario import DEFAULT_SCENARIO, load_scenario

W, H = 320, 240
ROBOT = "nao1"
POSE = (1.0, 1.0, 0.3)
MARKERS = [(2.6, 1.2, 0.3), (3.0, 2.2, 0.05), (2.2, 0.4, 0.5), (1.9, 1.6, 0.02)]


@pytest.fixture(scope="module")
def scene():
    sc = load_scenario(DEFAULT_SCENARIO)
    spec, _ = build_spec(sc, [ROBOT], W, H, 0.005)
    sites = []
    for i, p in enumerate(MARKERS):
        g = spec.worldbody.add_geom(
            name=f"marker{i}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[0.02, 0, 0],
            pos=list(p),
            rgba=[0, 1, 0, 1],
            contype=0,
            conaffinity=0,
        )
        sites.append(g)
    m = spec.compile()
    mat = mujoco.MjvOption()
    r = mujoco.Renderer(m, H, W)
    yield m, r, mat
    r.close()


def _render(m, renderer, opt, pose, head_yaw, head_pitch, marker):
    d = mujoco.MjData(m)

    def q(j):
        return m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{ROBOT}/{j}")]

    d.qpos[q("x")], d.qpos[q("y")], d.qpos[q("yaw")] = pose
    d.qpos[q("head_yaw")], d.qpos[q("head_pitch")] = head_yaw, head_pitch
    for i in range(len(MARKERS)):  # show one marker at a time
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"marker{i}")
        m.geom_rgba[gid, 3] = 1.0 if i == marker else 0.0
    mujoco.mj_forward(m, d)
    renderer.update_scene(d, camera=f"{ROBOT}/CameraTop", scene_option=opt)
    return renderer.render()


@pytest.mark.parametrize("head_yaw, head_pitch", [(0.0, 0.0), (0.25, 0.3), (-0.2, 0.45)])
def test_marker_renders_where_the_model_projects_it(scene, head_yaw, head_pitch):
    m, renderer, opt = scene
    intr = Intrinsics.from_fovy(W, H, NAO.fovy_deg(W, H))
    checked = 0
    for i, p in enumerate(MARKERS):
        u, v, depth = project_world_point(np.array(p), POSE, head_yaw, head_pitch, intr)
        if depth <= 0 or not (10 <= u <= W - 10 and 10 <= v <= H - 10):
            continue
        img = _render(m, renderer, opt, POSE, head_yaw, head_pitch, i).astype(int)
        green = (img[:, :, 1] > 150) & (img[:, :, 0] < 80) & (img[:, :, 2] < 80)
        assert green.sum() >= 3, f"marker {i} at {p} not visible (expected at {u:.1f}, {v:.1f})"
        vs, us = np.nonzero(green)
        # pixel centres are at +0.5 in the projection's continuous coordinates
        du, dv = us.mean() + 0.5 - u, vs.mean() + 0.5 - v
        assert math.hypot(du, dv) < 2.0, (
            f"marker {i}: rendered {du:+.2f}, {dv:+.2f} px off the model"
        )
        checked += 1
    assert checked >= 2
