"""Two robots that share a start room: the one of lower priority is not held at the room's
only door by a teammate that explores that room (it only works near the door), so it goes
out at once; the door rule still makes exactly one robot yield to a teammate that passes."""

from __future__ import annotations

import math

from services.robot_agent.config import AgentConfig
from services.robot_agent.core import AgentCore
from services.robot_agent.exploration import room_at
from services.robot_agent.team import TeamConfig, make_claim, must_yield, yield_limit_s
from shared.messages import ClockTick, ImuBatch, OdometryIncrement, PoseEstimate, SonarReading
from shared.scenario import DEFAULT_SCENARIO, load_scenario

CFG = TeamConfig()
DOOR = (0.0, 0.0)
DT = 0.05
COV = [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.001]


def test_a_teammate_working_beside_the_door_is_not_waited_for():
    # I head out through the door (x = 0) to the east; nao1 sweeps its room along the wall
    # 1.0 m south of the door: within door_radius_m of the door, not through it.
    me, mine = (-1.2, 0.1), [(-0.6, 0.0), (0.0, 0.0), (0.6, 0.0), (1.2, 0.0)]
    mate, theirs = (-1.4, -1.0), [(-0.8, -1.0), (-0.2, -1.0), (0.4, -1.3)]
    assert must_yield("nao2", me, mine, "nao1", mate, theirs, [DOOR], CFG) is None
    # The old rule (the door near both routes, 1.6 m) made me wait for it.
    old = TeamConfig(door_pass_m=CFG.door_radius_m)
    assert must_yield("nao2", me, mine, "nao1", mate, theirs, [DOOR], old) == DOOR
    # A teammate that goes through the door is still given way, and never the other way.
    through = [(-0.8, -0.4), (-0.2, -0.1), (0.5, 0.0), (1.5, 0.0)]
    assert must_yield("nao2", me, mine, "nao1", mate, through, [DOOR], CFG) == DOOR
    assert must_yield("nao1", mate, through, "nao2", me, mine, [DOOR], CFG) is None


def test_the_yield_to_a_teammate_exploring_its_own_room_is_short():
    in_room = make_claim("nao1", 1, 1.0, "explore", (1.0, 1.0), "kitchen", 0.0, [(1.0, 1.0)])
    assert yield_limit_s(CFG, in_room, "kitchen") == CFG.yield_in_room_s < CFG.yield_timeout_s
    # On its way to another room, or patrolling, or unknown: the full bound.
    assert yield_limit_s(CFG, in_room, "hallway") == CFG.yield_timeout_s
    patrol = make_claim("nao1", 1, 1.0, "patrol", (1.0, 1.0), "kitchen", 0.0, [(1.0, 1.0)])
    assert yield_limit_s(CFG, patrol, "kitchen") == CFG.yield_timeout_s
    assert yield_limit_s(CFG, None, "kitchen") == CFG.yield_timeout_s


def _tick(core, k):
    rid, t = core.robot_id, k * DT
    core.on_odometry(OdometryIncrement(rid, k, t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    core.on_imu(ImuBatch(rid, k, t, [t], [(0.0, 0.0, 0.0)], [(0.0, 0.0, 9.81)], 0.0, 0.0, 0.0))
    core.on_sonar(SonarReading(rid, k, t, None, None, 0.25, 2.55))
    return core.tick(ClockTick(k, t, DT, sensors=["imu", "odometry", "sonar"]))


def test_core_stops_yielding_to_a_teammate_that_explores_the_room_it_stands_in():
    sc = load_scenario(DEFAULT_SCENARIO)
    nao2 = AgentCore("nao2", AgentConfig(), (6.7, 2.5), math.pi, sc.plan("nao2"))
    # nao1 stands west of the living-kitchen door (6.0, 2.5) and shuffles through the door
    # area while it explores the room it is in (its claim is that room): it moves (no stall).
    here = room_at(sc.plan("nao2").rooms, 5.3, 2.5)
    assert here
    east = [(5.5 + 0.3 * i, 2.5) for i in range(8)]
    logs: list[str] = []
    k = 0
    while k * DT <= CFG.yield_in_room_s + 3.0:
        t = k * DT
        x = 5.3 + (0.35 if (k // 30) % 2 else 0.0)
        nao2.on_teammate_pose(PoseEstimate("nao1", k, t, x, 2.5, 0.0, COV))
        nao2.on_team_claim(make_claim("nao1", k, t, "explore", east[-1], here, 0.0, east))
        logs += [text for _, text in _tick(nao2, k).logs]
        k += 1
    st = nao2.yield_stats
    assert st["yields"] == 1 and st["in_room_ends"] == 1 and st["timeouts"] == 0
    assert CFG.yield_in_room_s - 0.1 <= st["wait_max_s"] <= CFG.yield_in_room_s + 0.2
    assert any("it works in its room, going on" in t for t in logs), logs
    assert nao2.explorer.yield_discs is None and not nao2.explorer.blacklist
    # The same teammate on its way to another room is given way to the full bound.
    other = AgentCore("nao2", AgentConfig(), (6.7, 2.5), math.pi, sc.plan("nao2"))
    for k in range(int((CFG.yield_in_room_s + 3.0) / DT)):
        t = k * DT
        x = 5.3 + (0.35 if (k // 30) % 2 else 0.0)
        other.on_teammate_pose(PoseEstimate("nao1", k, t, x, 2.5, 0.0, COV))
        other.on_team_claim(make_claim("nao1", k, t, "explore", east[-1], "kitchen", 3.0, east))
        _tick(other, k)
    assert other.yield_stats["in_room_ends"] == 0 and other.explorer.yield_discs is not None
