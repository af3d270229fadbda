"""The explorer wired into AgentCore: the grid fills from sonar, the planner steers, and a
known fire keeps the path away."""

import math

from services.robot_agent.config import AgentConfig
from services.robot_agent.core import AgentCore
from shared.messages import ClockTick, Hazard, ImuBatch, OdometryIncrement, SonarReading
from shared.scenario import DEFAULT_SCENARIO, load_scenario

DT = 0.05


def _core():
    sc = load_scenario(DEFAULT_SCENARIO)
    start = sc.robot("nao1")
    return AgentCore(
        "nao1", AgentConfig(), start.start_m, math.radians(start.start_yaw_deg), sc.plan("nao1")
    )


def _tick(core, k, left=None, right=None):
    t = k * DT
    core.on_odometry(OdometryIncrement("nao1", k, t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    core.on_imu(ImuBatch("nao1", k, t, [t], [(0.0, 0.0, 0.0)], [(0.0, 0.0, 9.81)], 0.0, 0.0, 0.0))
    core.on_sonar(SonarReading("nao1", k, t, left, right, 0.25, 2.55))
    return core.tick(ClockTick(k, t, DT, sensors=["imu", "odometry", "sonar"]))


def test_agent_explores_the_home_with_the_grid():
    core = _core()
    assert core.explorer is not None and core.room_name == "living"
    out = _tick(core, 0, 1.8, None)
    assert core.grid.observed.sum() > 0  # sonar cone and footprint
    assert core.explorer.mode == "explore" and core.explorer.goal is not None
    gx, gy = core.explorer.goal.xy
    assert 0.0 < gx < 11.0 and 0.0 < gy < 5.0  # in the home (the whole home is planned)
    assert out.command.action in ("Forwards", "TurnLeft", "TurnRight")
    assert out.command.vx_mps <= 0.2 and abs(out.command.wz_radps) <= 1.0


def test_known_fire_is_a_keep_out_zone():
    core = _core()
    core.on_hazard(
        Hazard("h1", "fire", "confirmed", 2.0, 1.0, [0.01, 0, 0, 0.01], 0.9, 3, ["nao2"], 0.0, 0.0)
    )
    discs = core.keep_out_discs()
    assert discs == [(2.0, 1.0, core.cfg.fire_margin_m)]
    _tick(core, 0, None, None)
    path = core.explorer.goal.path
    assert path and min(math.dist(p, (2.0, 1.0)) for p in path) >= core.cfg.fire_margin_m - 0.1


def test_floor_object_found_close_ahead_stops_the_walk_and_is_a_keep_out_zone():
    core = _core()
    x, y, _th = core.pose_array()
    # The camera located a plate 0.45 m straight ahead twice (the sonar cannot see it).
    core.floor_objects.observe(0.0, [("plate", (x + 0.45, y))])
    core.floor_objects.observe(0.1, [("plate", (x + 0.45, y))])
    out = _tick(core, 0, None, None)
    assert out.command.vx_mps == 0.0  # stopped: the plate is in the body's corridor
    (disc,) = core.keep_out_discs()
    assert math.dist(disc[:2], (x + 0.45, y)) < 1e-6
    assert disc[2] >= core.floor_objects.contact_radius_m(core.floor_objects.objects()[0])
    # Its heading does not change here (zero odometry): it keeps turning, never walks on.
    cmds = [_tick(core, k, None, None).command for k in range(1, 60)]
    assert all(c.vx_mps == 0.0 for c in cmds)
    assert any(c.action.startswith("Turn") and c.wz_radps != 0.0 for c in cmds)
