"""Teammate masking (perception.teammates): the other robot's published pose, projected into
the camera, explains detections on its coloured body; geometry on synthetic poses and the
real case on sim-rendered images (an orange and a blue NAO in view)."""

from __future__ import annotations

import math
import os

import pytest

from services.robot_agent.perception import HazardDetector, PerceptionConfig
from services.robot_agent.perception.absence import _hidden_by_discs
from services.robot_agent.perception.teammates import TeammateConfig, TeammateMask
from shared.codec import DecodeError
from shared.robot_model import NAO, Intrinsics
from tests.support import require

INTR = Intrinsics.from_fovy(320, 240, NAO.fovy_deg(320, 240))
POSE = (0.0, 0.0, 0.0)
PITCH = 0.35
SMALL_COV = [1e-4, 0.0, 0.0, 1e-4]


def _mask(x=2.0, y=0.0, t=10.0) -> TeammateMask:
    m = TeammateMask("nao1")
    m.update("nao2", t, x, y, SMALL_COV)
    return m


def test_a_teammate_ahead_has_a_box_around_the_image_centre_column():
    boxes = _mask().boxes(10.0, POSE, 0.0, PITCH, INTR)
    x, y, w, h = boxes["nao2"]
    assert x < INTR.cx < x + w
    assert 10 < w < 120 and h > 40  # a 0.5 m wide, 0.57 m tall body at 2 m


def test_boxes_inside_explain_and_boxes_elsewhere_do_not():
    m = _mask()
    boxes = m.boxes(10.0, POSE, 0.0, PITCH, INTR)
    bx, by, bw, bh = boxes["nao2"]
    assert m.explains((bx + 2, by + 2, bw // 2, bh // 2), None, 10.0, boxes) == "nao2"
    assert m.explains((0, 0, 10, 10), None, 10.0, boxes) is None
    # The floor position alone (e.g. a detection below the box) also explains it.
    assert m.explains((0, 0, 10, 10), (2.05, 0.1), 10.0, boxes) == "nao2"
    assert m.explains((0, 0, 10, 10), (3.0, 0.0), 10.0, boxes) is None


def test_behind_old_or_own_poses_mask_nothing():
    assert _mask(x=-2.0).boxes(10.0, POSE, 0.0, PITCH, INTR) == {}
    m = _mask()
    assert m.boxes(10.0 + TeammateConfig().max_age_s + 0.1, POSE, 0.0, PITCH, INTR) == {}
    own = TeammateMask("nao1")
    own.update("nao1", 10.0, 2.0, 0.0, SMALL_COV)
    assert own.discs(10.0) == {}


def test_the_disc_grows_with_the_pose_uncertainty_and_the_age():
    m = _mask()
    r0 = m.discs(10.0)["nao2"][1]
    assert r0 == pytest.approx(NAO.body_radius_m + 0.05 + 2 * 0.01, abs=1e-6)
    assert m.discs(11.0)["nao2"][1] == pytest.approx(r0 + 0.3, abs=1e-6)
    m.update("nao2", 10.0, 2.0, 0.0, [0.04, 0.0, 0.0, 0.01])  # 0.2 m std along x
    assert m.discs(10.0)["nao2"][1] == pytest.approx(NAO.body_radius_m + 0.05 + 0.4, abs=1e-6)


def test_an_older_sample_does_not_replace_a_newer_one():
    m = _mask(t=10.0)
    m.update("nao2", 9.0, 5.0, 5.0, SMALL_COV)
    assert m.discs(10.0)["nao2"][0] == (2.0, 0.0)


def test_a_teammate_on_the_sight_line_hides_a_hazard_behind_it():
    disc = [((1.0, 0.0), 0.3)]
    assert _hidden_by_discs((0.0, 0.0), (2.0, 0.0), disc)
    assert not _hidden_by_discs((0.0, 0.0), (2.0, 1.5), disc)
    assert not _hidden_by_discs((0.0, 0.0), (0.8, 0.0), disc)  # the hazard is in front of it


def test_config_is_validated():
    with pytest.raises(DecodeError):
        TeammateConfig(min_overlap=1.5)


# --- the real case: sim-rendered teammates ------------------------------------------------
mujoco = pytest.importorskip("mujoco")
world_mod = pytest.importorskip("services.sim.world")
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="module")
def two_robot_world():
    from shared.scenario import DEFAULT_SCENARIO, load_scenario

    sc = load_scenario(DEFAULT_SCENARIO)
    try:
        w = world_mod.build_world(sc, ["nao1", "nao2"])
        renderer = mujoco.Renderer(w.model, 240, 320)
    except Exception as exc:  # noqa: BLE001 - no EGL on this machine
        require(False, f"cannot render: {exc}")
    yield w, renderer, mujoco.MjData(w.model)
    renderer.close()


@pytest.mark.parametrize(
    "viewer,mate,colour_kind", [("nao2", "nao1", "red"), ("nao1", "nao2", "bottle")]
)
def test_a_rendered_teammate_is_detected_as_its_colour_and_masked(
    two_robot_world, viewer, mate, colour_kind
):
    """nao1 is orange (a flame's colour), nao2 blue (a bottle's): the detector alone reports the
    teammate's chest; with the teammate's pose that detection is explained, while the toy in
    front is not. (The real fire seen through the door right beside the teammate's shoulder
    falls inside its inflated box and is masked in this frame: the mask is conservative, the
    fire is found from other viewpoints.)"""
    w, renderer, data = two_robot_world
    me, other = w.robots[viewer], w.robots[mate]
    data.qpos[:] = 0.0
    my_xy, mate_xy = (4.0, 2.6), (5.5, 2.6)  # living room, 1.5 m apart, the door behind
    data.qpos[other.qpos["x"]], data.qpos[other.qpos["y"]] = mate_xy
    data.qpos[other.qpos["yaw"]] = math.pi  # facing the viewer: its chest plate in view
    yaw = math.atan2(mate_xy[1] - my_xy[1], mate_xy[0] - my_xy[0])
    data.qpos[me.qpos["x"]], data.qpos[me.qpos["y"]], data.qpos[me.qpos["yaw"]] = *my_xy, yaw
    data.qpos[me.qpos["head_pitch"]] = 0.2
    mujoco.mj_forward(w.model, data)
    renderer.update_scene(data, camera=me.camera)
    img = renderer.render().copy()
    det = HazardDetector(PerceptionConfig())
    det.detect(img, 0.0)
    dets = det.detect(img, 0.1)  # the second frame has the flicker evidence
    m = TeammateMask(viewer)
    m.update(mate, 0.1, *mate_xy, SMALL_COV)
    boxes = m.boxes(0.1, (*my_xy, yaw), 0.0, 0.2, INTR)
    chest = [
        d
        for d in dets
        if d.kind.startswith(colour_kind)
        or d.kind == "fire"
        and colour_kind == "red"
        and d.bbox[2] > 20
    ]
    # Issue #19: bottles are found by shape; nao2's blue chest (a box on a body) is no bottle
    # to the detector any more, so only the orange one must be reported, and any chest
    # detection must be explained by the teammate.
    if colour_kind == "red":
        assert chest, [(d.kind, d.bbox) for d in dets]
    assert all(m.explains(d.bbox, None, 0.1, boxes) == mate for d in chest), (chest, boxes)
    toy = [d for d in dets if d.kind == "toy"]
    assert toy and m.explains(toy[0].bbox, None, 0.1, boxes) is None
