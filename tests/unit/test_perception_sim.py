"""Perception on images rendered by the sim's world builder (MuJoCo, default home).

The robot is placed by hand (qpos) facing one object at a time; truth positions come from
the scenario file and the camera pose from shared.robot_model, as in the agent."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from tests.support import require

mujoco = pytest.importorskip("mujoco")
world_mod = pytest.importorskip("services.sim.world")

from services.robot_agent.perception import (  # noqa: E402
    HazardDetector,
    HazardTracker,
    PerceptionConfig,
    locate,
)
from shared.robot_model import NAO, Intrinsics  # noqa: E402
from shared.scenario import DEFAULT_SCENARIO, load_scenario  # noqa: E402

os.environ.setdefault("MUJOCO_GL", "egl")
PITCH = 0.35
INTR = Intrinsics.from_fovy(320, 240, NAO.fovy_deg(320, 240))
# view name -> (robot xy, object looked at, the detection kind expected for it)
VIEWS = {
    "fire": ((9.0, 3.3), "fire-1", "fire"),
    "cushion": ((4.6, 2.7), "red-cushion", "red_object"),
    "bottle_lying": ((2.9, 1.4), "bottle-1", "bottle"),
    "bottle_standing": ((7.4, 2.5), "bottle-2", "bottle"),
    "plate_on_tiles": ((7.2, 2.0), "plate-2", "plate"),
    "toy": ((3.5, 2.4), "toy-1", "toy"),
}


@pytest.fixture(scope="module")
def sim():
    sc = load_scenario(DEFAULT_SCENARIO)
    try:
        w = world_mod.build_world(sc, ["nao1"])
        renderer = mujoco.Renderer(w.model, 240, 320)
    except Exception as exc:  # noqa: BLE001 - no EGL on this machine
        require(False, f"cannot render: {exc}")
    data = mujoco.MjData(w.model)
    objects = {o.name: o for o in sc.objects}
    yield w, renderer, data, objects
    renderer.close()


def _render(sim, xy, target, flame: int, pitch: float = PITCH):
    w, renderer, data, _ = sim
    ri = w.robots["nao1"]
    yaw = math.atan2(target[1] - xy[1], target[0] - xy[0])
    data.qpos[:] = 0.0
    data.qpos[ri.qpos["x"]], data.qpos[ri.qpos["y"]], data.qpos[ri.qpos["yaw"]] = xy[0], xy[1], yaw
    data.qpos[ri.qpos["head_pitch"]] = pitch
    mujoco.mj_forward(w.model, data)
    w.model.geom_matid[w.fire_geoms] = w.fire_materials[flame % len(w.fire_materials)]
    renderer.update_scene(data, camera=ri.camera)
    return renderer.render().copy(), (xy[0], xy[1], yaw)


@pytest.mark.parametrize("view", list(VIEWS))
def test_each_object_found_and_located(sim, view):
    xy, obj_name, kind = VIEWS[view]
    obj = sim[3][obj_name]
    det = HazardDetector(PerceptionConfig())
    for k in range(2):  # two frames: the second has flicker evidence
        img, pose = _render(sim, xy, obj.center_m, k)
        dets = det.detect(img, 0.1 * k)
    located = []
    for d in dets:
        loc = locate(d, pose, 0.0, PITCH, INTR, np.diag([1e-4, 1e-4, 1e-5]))
        if loc is not None:
            located.append((d.kind, float(math.dist(loc[0], obj.center_m)), d))
    near = [(k, e) for k, e, _ in located if e < 0.5]
    assert near, f"nothing located near {obj_name}: {[(k, round(e, 2)) for k, e, _ in located]}"
    tol = 0.2 if kind == "red_object" else 0.15  # a 0.34 m box: its front edge is 0.17 m off
    assert min(e for k, e in near if k == kind) < tol, near
    assert all(k == kind for k, _ in near), near  # e.g. the cushion is never called fire
    assert not [k for k, _, _ in located if k == "plate" and kind != "plate"], (
        "tiles taken for a plate"
    )


def test_fire_view_gives_one_fire_alert_and_the_paper_lines(sim):
    xy, name, _ = VIEWS["fire"]
    target = sim[3][name].center_m
    det, tr = HazardDetector(), HazardTracker(PerceptionConfig(), "nao2")
    events = []
    for k in range(6):
        img, pose = _render(sim, xy, target, k)
        obs = []
        for d in det.detect(img, 0.1 * k):
            loc = locate(d, pose, 0.0, PITCH, INTR, np.diag([1e-4, 1e-4, 1e-5]))
            if loc is not None:
                obs.append((d.kind, *loc))
        events += tr.update(0.1 * k, obs)
    new = [e for e in events if e.is_new]
    assert [e.hazard_type for e in new] == ["fire"]
    assert new[0].console[1] == "WARNING: Fire detected - hazard!"
    assert math.dist(events[-1].xy, target) < 0.15


@pytest.mark.parametrize("dist_m", [3.0, 4.0])
def test_the_cushion_far_away_is_never_called_fire(sim, dist_m):
    """Seen from 4 m past the coffee table, the cushion's blob splits; a 97 px piece once
    scored as fire (a 30-minute run reported the cushion as a fire). Small blobs are skipped."""
    c = sim[3]["red-cushion"].center_m
    xy = (c[0] - dist_m / math.sqrt(2), c[1] - dist_m / math.sqrt(2))
    det = HazardDetector(PerceptionConfig())
    kinds = []
    for k in range(4):
        img, _ = _render(sim, xy, c, k, pitch=0.15)  # the scan's far look
        kinds += [d.kind for d in det.detect(img, 0.1 * k)]
    assert "fire" not in kinds, kinds
    assert "red_object" in kinds, kinds
