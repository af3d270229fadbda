"""Two whole-home failures of the seed-32 campaign on synthetic grids: a floor object in a
narrow passage must not close it on the relaxed grid (its disc shrinks to contact), and
repeated sonar-guard stops in one spot make the planner go another way (a stuck spot)."""

from __future__ import annotations

import math

from services.robot_agent.exploration import Explorer, ExplorerConfig, plan_bounds
from tests.support.three_rooms import ROOMS
from tests.support.three_rooms import home as _home

# Room A (west) and room B (east), a 1 m door at x = 4, y in [1, 2]; room C north of A with
# a door at y = 3, x in [1.5, 2.5].
DOOR_AB = (4.0, 1.5)
# An object near the door's south jamb: a 0.41 m disc leaves no cell of the door passable,
# its contact disc (0.38 m + 0.01) leaves the northmost row (0.40 m from it).
BOOK = (4.0, 1.3)


def _explorer() -> Explorer:
    return Explorer(ExplorerConfig(), plan_bounds(ROOMS), ROOMS)


def _near(path, xy, r) -> bool:
    return any(math.dist(p, xy) < r for p in path)


def test_relaxed_grid_shrinks_a_floor_object_disc_to_contact():
    g = _home(known=("A", "C"))
    pose = (2.0, 1.5, 0.0)
    wide = [(BOOK[0], BOOK[1], 0.41)]  # max(object_margin_m, contact 0.38 + 0.03)
    contact = [(BOOK[0], BOOK[1], 0.38 + ExplorerConfig().relaxed_contact_pad_m)]
    # With the wide disc on both grids, room B stays out of reach: no way through the door.
    ex = _explorer()
    ex.step(0.0, pose, g, wide, wide)
    assert ex.relaxed_plans == 1
    assert "B" not in ex.room_cost_m
    # The relaxed grid takes the object's contact disc: the door is open, B is explored.
    ex = _explorer()
    ex.step(0.0, pose, g, wide, contact)
    assert ex.relaxed_plans == 1 and "B" in ex.room_cost_m
    assert ex.goal is not None and ex.goal.xy[0] > 3.5
    # The path keeps the centre outside the contact disc (the virtual sonar's stop).
    assert min(math.dist(p, BOOK) for p in ex.goal.path) >= contact[0][2] - 0.02
    # Where every room is in reach the normal grid (and its wide disc) is the plan.
    ex = _explorer()
    far = [(2.0, 0.6, 0.41)]
    ex.step(0.0, pose, g, far, [(2.0, 0.6, 0.39)])
    assert ex.relaxed_plans == 0 and ex.goal is not None
    assert min(math.dist(p, far[0][:2]) for p in ex.goal.path) >= 0.41 - 0.02


def test_agent_core_relaxed_discs_are_contact_discs_for_objects_only():
    from services.robot_agent.config import AgentConfig
    from services.robot_agent.core import AgentCore
    from shared.scenario import DEFAULT_SCENARIO, load_scenario

    sc = load_scenario(DEFAULT_SCENARIO)
    start = sc.robot("nao1")
    core = AgentCore(
        "nao1", AgentConfig(), start.start_m, math.radians(start.start_yaw_deg), sc.plan("nao1")
    )
    for t in (0.0, 0.1):
        core.floor_objects.observe(t, [("obstacle", (1.0, 1.0)), ("fire", (3.0, 1.0))])
    objs = {o.kind: o for o in core.floor_objects.objects(confirmed_only=True)}
    ex_cfg = core.explorer.cfg
    normal = {round(d[0]): d[2] for d in core.keep_out_discs()}
    relaxed = {round(d[0]): d[2] for d in core.keep_out_discs(relaxed=True)}
    contact = core.floor_objects.contact_radius_m(objs["obstacle"])
    assert normal[1] == max(ex_cfg.object_margin_m, contact + 0.03)
    assert relaxed[1] == contact + ex_cfg.relaxed_contact_pad_m < normal[1]
    assert relaxed[3] == normal[3] >= core.cfg.fire_margin_m  # fire keeps its margin


def test_repeated_obstacle_stops_make_a_stuck_spot_and_the_robot_goes_another_way():
    g = _home(known=("A",))  # B and C unknown: a frontier at each door
    ex = _explorer()
    pose = (3.0, 1.5, 0.0)  # nearer the door to B
    ex.step(0.0, pose, g)
    assert ex.goal is not None and ex.goal.xy[0] > 3.3  # the door to B
    assert _near(ex.goal.path, DOOR_AB, 0.45) or math.dist(ex.goal.xy, DOOR_AB) < 0.8
    first = ex.goal.xy
    # The sonar guard stops the walk four times in the door (a gap it finds too narrow).
    for k, dy in enumerate((0.0, 0.1, -0.1, 0.05)):
        ex.obstacle_stop(10.0 + 5 * k, (3.6, 1.5 + dy))
    assert ex.stuck_found == 1 and ex.goal is None  # the goal was dropped
    d = ex.step(30.0, pose, g)
    assert any("Stuck near" in e for e in ex.events)
    assert ex.goal is not None and math.dist(ex.goal.xy, first) > 1.0
    assert ex.goal.xy[1] > 2.5  # the door to C
    assert not _near(ex.goal.path, (3.6, 1.5), 0.3)
    assert d.mode == "explore"
    # The spot expires after stuck_hold_s: the door to B is the nearer frontier again.
    ex.blacklist.clear()
    ex.request_replan()
    ex.step(30.0 + ExplorerConfig().stuck_hold_s + 1.0, pose, g)
    assert ex.goal is not None and ex.goal.xy[0] > 3.3 and ex.goal.xy[1] < 2.5


def test_stops_apart_in_space_or_time_make_no_stuck_spot():
    ex = _explorer()
    cfg = ex.cfg
    for k in range(cfg.stuck_stops - 1):
        ex.obstacle_stop(float(k), (1.0, 1.0))
    assert ex.stuck_found == 0  # one stop short
    ex.obstacle_stop(5.0, (3.0, 1.0))  # elsewhere
    assert ex.stuck_found == 0
    ex = _explorer()
    for k in range(cfg.stuck_stops):
        ex.obstacle_stop(k * (cfg.stuck_window_s / 2 + 1.0), (1.0, 1.0))
    assert ex.stuck_found == 0  # too far apart in time
