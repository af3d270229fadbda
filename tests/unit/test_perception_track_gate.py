"""The red cushion seen from 4.4 m (the e2e run of #17: nao1 walking east from (1.4, 1.0), the
cushion at (4.6, 4.1) behind the coffee table's corner) is one track even when a few frames
read it as fire: a far floor point's range is uncertain (gait pitch), and the fire model's
contact plane (6 cm up, 0.17 m offset) puts the same blob ~0.3 m nearer than the red_object
model. With the old isotropic 0.8 m hard gate those two fire frames opened a second track,
0.9 m from the cushion's, which was announced as a fire at (3.92, 3.33)."""

from __future__ import annotations

import math

import numpy as np

from services.robot_agent.perception import HazardTracker, PerceptionConfig
from services.robot_agent.perception.hazards import Detection
from services.robot_agent.perception.locate import locate_full
from shared.robot_model import NAO, Intrinsics

INTR = Intrinsics.from_fovy(320, 240, NAO.fovy_deg(320, 240))
POSE = (1.42, 1.0, math.radians(44.0))  # nao1 at t=26.4 s, the cushion in the image centre
POSE_COV = np.diag([1e-4, 1e-4, 1e-5])
WALK_PITCH = 0.38


def _obs(kind: str, v: float, cfg: PerceptionConfig):
    fire = kind == "fire"
    det = Detection(
        kind=kind,  # type: ignore[arg-type]
        bbox=(142, int(v) - 14, 22, 14),
        contact_px=(153.0, v),
        area_px=300.0,
        score=0.6,
        centre_offset_m=cfg.centre_offset_fire_m if fire else cfg.centre_offset_other_m,
        contact_height_m=cfg.contact_height_fire_m if fire else 0.0,
    )
    loc = locate_full(det, POSE, 0.0, WALK_PITCH, INTR, POSE_COV, cfg)
    assert loc is not None
    return kind, loc


def _run(cfg: PerceptionConfig):
    tr = HazardTracker(cfg, "nao1")
    events = []
    t = 0.0
    # Ten cushion frames, the contact row at 48 (about where the cushion is, 4.4 m away) ...
    for _ in range(10):
        events += tr.update(t, [_obs("red_object", 48.0, cfg)])
        t += 0.1
    # ... then two frames that the texture analysis reads as fire, with the gait's nose-down
    # pitch (~0.03 rad, unreported) moving the contact row down to 54.
    for _ in range(2):
        events += tr.update(t, [_obs("fire", 54.0, cfg)])
        t += 0.1
    return tr, events


def test_the_scene_reproduces_the_e2e_geometry():
    cfg = PerceptionConfig()
    red = _obs("red_object", 48.0, cfg)[1]
    fire = _obs("fire", 54.0, cfg)[1]
    assert math.dist(red.xy, (4.4, 4.0)) < 0.1 and math.dist(fire.xy, (3.8, 3.4)) < 0.1
    assert math.dist(red.xy, fire.xy) > cfg.track_gate_max_m  # outside the old hard gate
    # ... but along the viewing ray, within the far observation's own uncertainty.
    along = np.asarray(red.xy) - POSE[:2]
    along /= np.linalg.norm(along)
    d = np.asarray(fire.xy) - red.xy
    assert abs(d @ np.array([-along[1], along[0]])) < 0.05


def test_a_few_fire_frames_of_a_far_red_object_join_its_track():
    tr, events = _run(PerceptionConfig())
    assert not [e for e in events if e.hazard_type == "fire"], events
    red = tr.tracks()
    assert len(red) == 1 and red[0].counts == {"red_object": 10, "fire": 2}


def test_with_the_old_isotropic_gate_they_were_a_fire():
    # (With #17's confirmation of a fire after two frames; issue #19 asks for three, which
    # alone keeps these two frames from being announced.)
    cfg = PerceptionConfig(track_gate_ray_max_m=0.8, fire_confirm_observations=2)
    _, events = _run(cfg)
    assert [e.hazard_type for e in events if e.is_new] == ["fire"]
    _, events = _run(PerceptionConfig(track_gate_ray_max_m=0.8))
    assert not [e for e in events if e.is_new]


def test_the_ray_gate_does_not_widen_across_the_ray_or_for_near_points():
    cfg = PerceptionConfig()
    tr = HazardTracker(cfg, "nao1")
    # A precise observation keeps the 0.8 m gate.
    assert tr._hard_gate(np.diag([0.01, 0.01])) == cfg.track_gate_max_m
    # A far one widens it, up to the cap.
    assert tr._hard_gate(np.diag([0.0025, 0.09])) == math.sqrt(cfg.track_gate_chi2 * 0.09)
    assert tr._hard_gate(np.diag([0.0025, 4.0])) == cfg.track_gate_ray_max_m
    # Two red blobs 0.9 m apart *across* the ray of a far observation stay two tracks.
    cov = np.array([[0.09, 0.0], [0.0, 0.0025]])  # long axis along x
    tr.update(0.0, [("red_object", (4.0, 3.0), cov)])
    tr.update(0.1, [("red_object", (4.0, 3.9), cov)])
    assert len(tr.tracks()) == 2
