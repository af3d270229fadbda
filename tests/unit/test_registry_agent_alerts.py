"""Agent alerts that the registry can deduplicate: a misplaced toy seen by two robots, one of
them from far away with a poor floor projection, becomes ONE registry hazard because each
alert carries the toy track's realistic covariance (range-grown, shared pose error kept)."""

from __future__ import annotations

import math

import numpy as np

from services.hazard_registry.fusion import FusionParams, HazardFusion, _mahalanobis2
from services.robot_agent.config import AgentConfig
from services.robot_agent.core import AgentCore
from shared.messages import Alert, CameraFrame, Hazard, ImuBatch, OdometryIncrement
from shared.robot_model import NAO
from shared.scenario import DEFAULT_SCENARIO, load_scenario
from tests.support.synthetic import Thing, default_intrinsics, paint

DT = 0.05
TOY = (4.9, 2.4)  # the default home's toy; the plan puts it at (0.75, 1.6)


def _feed(core: AgentCore, rid: str, pose, ticks, pitch_bias=lambda k: 0.0, pitch=0.3):
    """Frames of the toy seen from ``pose``; the painted head pitch is off by pitch_bias(k)
    (the gait pitch the encoders do not report). Returns the alerts."""
    intr = default_intrinsics()
    alerts = []
    for k in ticks:
        core.on_odometry(OdometryIncrement(rid, k, k * DT, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        core.on_imu(
            ImuBatch(rid, k, k * DT, [k * DT], [(0.0, 0.0, 0.0)], [(0.0, 0.0, 9.81)], 0.0, 0.0, 0.0)
        )
        img = paint(
            [Thing("toy", TOY)], pose, 0.0, pitch + pitch_bias(k), intr, np.random.default_rng(k)
        )
        frame = CameraFrame(
            rid, k, k * DT, 0.0, pitch, NAO.fovy_deg(320, 240), (0.05, 0.0, 0.52), img
        )
        alerts += [a for a in core.on_camera(frame) if a.hazard_type == "misplaced_object"]
    return alerts


def test_toy_seen_near_and_far_is_one_registry_hazard():
    sc = load_scenario(DEFAULT_SCENARIO)
    near_pose = (3.4, 2.4, 0.0)  # 1.5 m from the toy
    far_pose = (9.3, 2.25, math.pi)  # 4.4 m away, through the door
    near = AgentCore("nao1", AgentConfig(), near_pose[:2], near_pose[2], sc.plan("nao1"))
    far = AgentCore("nao2", AgentConfig(), far_pose[:2], far_pose[2], sc.plan("nao2"))
    a_near = _feed(near, "nao1", near_pose, range(0, 60, 2))
    # A short, unlucky look from far: every frame's pitch error has the same sign.
    a_far = _feed(far, "nao2", far_pose, range(0, 6, 2), pitch_bias=lambda k: -0.018)
    assert a_near and a_far
    # One alert id per toy track, re-published with growing evidence (seq 0, 1, ...).
    assert {a.alert_id for a in a_near} == {a_near[0].alert_id}
    assert [a.seq for a in a_near] == list(range(len(a_near))) and len(a_near) >= 2
    assert a_near[-1].observations > a_near[0].observations
    f_err = math.dist((a_far[-1].x_m, a_far[-1].y_m), TOY)
    assert f_err > 0.3, f_err  # the far robot's projection is poor ...
    # ... and with the old fixed 0.15 m alert covariance the registry gate kept them apart.
    fixed = [0.15**2, 0.0, 0.0, 0.15**2]
    p = FusionParams()
    floor = (p.cov_floor_m2, 0.0, 0.0, p.cov_floor_m2)
    s_old = tuple(2 * fixed[i] + 2 * floor[i] for i in range(4))
    r = (a_far[-1].x_m - a_near[-1].x_m, a_far[-1].y_m - a_near[-1].y_m)
    assert _mahalanobis2(*r, s_old) > p.gate_chi2
    fusion = HazardFusion()
    for a in a_near + a_far:
        fusion.ingest(a)
    (hz,) = fusion.hazards()
    assert hz.hazard_type == "misplaced_object" and hz.robots == ["nao1", "nao2"]
    assert math.dist((hz.x_m, hz.y_m), TOY) < 0.15  # the near robot's position dominates
    # The far alert's covariance is long along its line of sight (range-grown).
    c = np.array(a_far[-1].cov).reshape(2, 2)
    w, v = np.linalg.eigh(c)
    assert math.sqrt(w[1]) > 2.5 * math.sqrt(w[0])
    assert abs(v[0, 1]) > 0.9  # major axis along x, the viewing direction


def _hazard(hid, kind, xy, last_seen):
    return Hazard(
        hid,
        kind,
        "confirmed",
        xy[0],
        xy[1],
        [0.01, 0.0, 0.0, 0.01],
        0.9,
        10,
        ["nao2"],
        1.0,
        last_seen,
        3,
        "",
    )


def _look(core, things, ticks, pose=(1.5, 1.5, 0.0), pitch=0.35):
    intr = default_intrinsics()
    alerts = []
    for k in ticks:
        core.on_odometry(OdometryIncrement("nao1", k, k * DT, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        core.on_imu(
            ImuBatch(
                "nao1", k, k * DT, [k * DT], [(0.0, 0.0, 0.0)], [(0.0, 0.0, 9.81)], 0.0, 0.0, 0.0
            )
        )
        img = paint(things, pose, 0.0, pitch, intr, np.random.default_rng(k))
        frame = CameraFrame(
            "nao1", k, k * DT, 0.0, pitch, NAO.fovy_deg(320, 240), (0.05, 0.0, 0.52), img
        )
        alerts += core.on_camera(frame)
    return alerts


def test_agent_reports_a_known_hazard_gone_only_when_it_is_not_there():
    sc = load_scenario(DEFAULT_SCENARIO)
    ticks = range(100, 160, 2)  # 30 frames, 3 s, from t = 5 s
    # Another robot's bottle, 2 m ahead, last seen at t = 1 s.
    there = AgentCore("nao1", AgentConfig(), (1.5, 1.5), 0.0, sc.plan("nao1"))
    there.on_hazard(_hazard("bottle-1", "bottle", (3.5, 1.5), 1.0))
    seen = _look(there, [Thing("bottle_lying", (3.5, 1.5))], ticks)
    assert not [a for a in seen if a.status == "gone"]
    gone_core = AgentCore("nao1", AgentConfig(), (1.5, 1.5), 0.0, sc.plan("nao1"))
    gone_core.on_hazard(_hazard("bottle-1", "bottle", (3.5, 1.5), 1.0))
    (g,) = _look(gone_core, [], ticks)
    assert (g.status, g.hazard_id, g.hazard_type, g.robot_id) == (
        "gone",
        "bottle-1",
        "bottle",
        "nao1",
    )
    assert g.missed_since_t_s == 5.0 and g.observations == 20 and g.alert_id == "nao1-g1"
    # The registry clears it on that report (nobody saw it since 1 s).
    fusion = HazardFusion()
    fusion.ingest(
        Alert("nao2", "nao2-1", 0, 20, 1.0, "bottle", 3.5, 1.5, [0.01, 0, 0, 0.01], 0.8, 10)
    )
    assert fusion.ingest(g).changed[0].state == "cleared"
