"""AgentCore driven with synthetic messages: EKF fusion, hazards from pixels, margins."""

import math

import numpy as np
import pytest

from services.robot_agent.config import AgentConfig
from services.robot_agent.core import AgentCore, TickSync
from shared.messages import (
    CameraFrame,
    ClockTick,
    Hazard,
    ImuBatch,
    OdometryIncrement,
    SonarReading,
)
from shared.robot_model import NAO
from tests.support.synthetic import Thing, default_intrinsics, paint

DT = 0.05


def imu(tick, yaw):
    return ImuBatch(
        "nao1", tick, tick * DT, [tick * DT], [(0.0, 0.0, 0.0)], [(0.0, 0.0, 9.81)], 0.0, 0.0, yaw
    )


def odo(tick, dx=0.0, dth=0.0):
    return OdometryIncrement("nao1", tick, tick * DT, dx, 0.0, dth, 0.0, 0.0, 0.0)


def frame(tick, things, pose, pitch=0.38, seed=0):
    intr = default_intrinsics()
    img = paint(
        things, pose, 0.0, pitch, intr, np.random.default_rng(seed + tick), flame_phase=tick
    )
    return CameraFrame(
        "nao1", tick, tick * DT, 0.0, pitch, NAO.fovy_deg(320, 240), (0.05, 0.0, 0.52), img
    )


def test_tick_sync_waits_for_listed_sensors():
    s = TickSync()
    c = ClockTick(4, 0.2, DT, sensors=["imu", "odometry", "camera"])
    s.mark(4, "imu")
    s.mark(4, "odometry")
    assert not s.ready(c)
    s.mark(3, "camera")
    assert not s.ready(c)
    s.mark(4, "camera")
    assert s.ready(c)


def test_ekf_follows_odometry_and_imu_yaw_anchors_to_start():
    core = AgentCore("nao1", AgentConfig(), (1.0, 1.0), math.pi / 2)
    for k in range(20):
        core.on_odometry(odo(k, dx=0.01))
        core.on_imu(imu(k, yaw=0.3))  # the inertial unit's own zero is arbitrary
    x, y, th = core.pose_array()
    assert x == pytest.approx(1.0, abs=0.02) and y == pytest.approx(1.2, abs=0.02)
    assert th == pytest.approx(math.pi / 2, abs=0.01)
    assert core.dead_reckoning[1] == pytest.approx(1.2, abs=1e-9)


def test_bottle_in_view_gives_one_alert_track_and_paper_warning():
    core = AgentCore("nao1", AgentConfig(), (1.0, 1.0), 0.0)
    pose = (1.0, 1.0, 0.0)
    alerts, logs = [], []
    for k in range(0, 40, 2):
        core.on_odometry(odo(k))
        core.on_imu(imu(k, 0.0))
        alerts += core.on_camera(frame(k, [Thing("bottle_lying", (2.2, 1.1), 0.4)], pose))
        out = core.tick(ClockTick(k, k * DT, DT))
        logs += [t for _, t in out.logs]
    assert alerts, "no alert for a bottle in plain view"
    assert {a.alert_id for a in alerts} == {alerts[0].alert_id}  # one object, one track
    last = alerts[-1]
    assert last.hazard_type == "bottle"
    assert math.dist((last.x_m, last.y_m), (2.2, 1.1)) < 0.2
    assert "WARNING: Bottle detected on the floor - hazard!" in logs
    assert any(t.startswith("Added bottle hazard to map at") for t in logs)
    assert any(t.startswith("Current position: X=1.00, Y=1.00, Heading=0.00°") for t in logs)


def test_red_object_is_not_fire():
    core = AgentCore("nao1", AgentConfig(), (1.0, 1.0), 0.0)
    pose = (1.0, 1.0, 0.0)
    alerts, logs = [], []
    for k in range(0, 40, 2):
        core.on_odometry(odo(k))
        alerts += core.on_camera(frame(k, [Thing("red_box", (2.4, 1.0))], pose))
        logs += [t for _, t in core.tick(ClockTick(k, k * DT, DT)).logs]
    assert not [a for a in alerts if a.hazard_type == "fire"]
    assert "Red object detected, but not fire (based on texture analysis)" in logs


def test_known_fire_from_another_robot_is_kept_at_a_margin():
    core = AgentCore("nao1", AgentConfig(), (1.0, 1.0), 0.0)
    fire = Hazard(
        "fire-1", "fire", "confirmed", 1.9, 1.05, [0.01, 0, 0, 0.01], 0.9, 5, ["nao2"], 0.0, 1.0
    )
    line = core.on_hazard(fire)
    assert line and "nao2" in line and "fire" in line
    core.on_sonar(SonarReading("nao1", 0, 0.0, None, None))
    actions = [core.tick(ClockTick(k, k * DT, DT)).command.action for k in range(5)]
    assert actions[0] == "Stop" and "Forwards" not in actions
    core.on_hazard(
        Hazard(
            "fire-1", "fire", "cleared", 2.2, 1.05, [0.01, 0, 0, 0.01], 0.9, 5, ["nao2"], 0.0, 2.0
        )
    )
    assert "fire-1" not in core.known_hazards


def test_restart_bridges_the_odometry_gap_since_the_checkpoint():
    core = AgentCore("nao1", AgentConfig(), (1.0, 1.0), 0.0)
    for k in range(10):
        core.on_odometry(
            OdometryIncrement("nao1", k, k * DT, 0.01, 0.0, 0.0, 0.01 * (k + 1), 0.0, 0.0)
        )
    state = core.checkpoint()
    assert state["odometry"] == pytest.approx([0.1, 0.0, 0.0])
    restarted = AgentCore("nao1", AgentConfig(), (1.0, 1.0), 0.0)
    restarted.restore(state)
    # The robot walked 0.5 m more (odometry frame) while the agent was down.
    restarted.on_odometry(OdometryIncrement("nao1", 60, 3.0, 0.01, 0.0, 0.0, 0.6, 0.0, 0.0))
    assert restarted.pose_array()[0] == pytest.approx(1.6, abs=0.02)
    restarted.on_odometry(OdometryIncrement("nao1", 61, 3.05, 0.01, 0.0, 0.0, 0.61, 0.0, 0.0))
    assert restarted.pose_array()[0] == pytest.approx(1.61, abs=0.02)
