"""The team protocol's pure parts (services.robot_agent.team): claim resolution, expiry and
release on liveliness loss, coverage summaries, and the door-yielding rule on a toy
kinematic model of two robots meeting in a door."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robot_agent.team import (
    TeamConfig,
    TeamState,
    beats,
    coverage_message,
    decode_seen,
    encode_seen,
    make_claim,
    must_yield,
    pool_seen,
    resample,
    yield_discs,
)
from shared.messages import TeamClaim, TeamCoverage

CFG = TeamConfig()


def _claim(rid, t, goal, cost, mode="explore", room=""):
    return make_claim(rid, int(t * 20), t, mode, goal, room, cost, [goal])


# --- claims -------------------------------------------------------------------------------
def test_lower_cost_wins_then_lower_id():
    assert beats(3.0, "nao2", 4.0, "nao1")
    assert not beats(4.0, "nao1", 3.0, "nao2")
    assert beats(3.0, "nao1", 3.0, "nao2") and not beats(3.0, "nao2", 3.0, "nao1")


def test_two_robots_same_frontier_resolve_the_same_way():
    """nao1 and nao2 both want the frontier at (5, 5); each sees the other's claim. Exactly
    one of them finds it taken, and both agree which."""
    goal = (5.0, 5.0)
    a, b = TeamState("nao1", CFG), TeamState("nao2", CFG)
    ca, cb = _claim("nao1", 10.0, goal, 6.0), _claim("nao2", 10.0, (5.3, 5.1), 4.0)
    a.on_claim(cb)
    b.on_claim(ca)
    assert a.goal_taken(10.5, goal, 6.0) == "nao2"  # nao2 is nearer: nao1 gives it up
    assert b.goal_taken(10.5, (5.3, 5.1), 4.0) is None
    assert a.my_claim_loses(10.5, ca) == "nao2" and b.my_claim_loses(10.5, cb) is None
    # A tie in cost: the lower id wins, on both sides.
    a2, b2 = TeamState("nao1", CFG), TeamState("nao2", CFG)
    a2.on_claim(_claim("nao2", 10.0, goal, 5.0))
    b2.on_claim(_claim("nao1", 10.0, goal, 5.0))
    assert a2.goal_taken(10.5, goal, 5.0) is None
    assert b2.goal_taken(10.5, goal, 5.0) == "nao1"
    # A frontier far from every claim is free.
    assert a.goal_taken(10.5, (0.0, 0.0), 50.0) is None


def test_room_claims_in_patrol():
    s = TeamState("nao2", CFG, ["living", "kitchen"])
    s.on_claim(_claim("nao1", 1.0, (2.0, 2.0), 3.0, mode="patrol", room="living"))
    assert s.room_taken(1.5, "living", 5.0) == "nao1"
    assert s.room_taken(1.5, "living", 2.0) is None  # mine is cheaper
    assert s.room_taken(1.5, "kitchen", 5.0) is None


def test_claims_expire():
    s = TeamState("nao2", CFG)
    s.on_claim(_claim("nao1", 10.0, (1.0, 1.0), 1.0))
    assert s.goal_taken(10.0 + CFG.claim_expiry_s, (1.0, 1.0), 9.0) == "nao1"
    assert s.goal_taken(10.0 + CFG.claim_expiry_s + 0.01, (1.0, 1.0), 9.0) is None


def test_claim_released_at_once_when_liveliness_goes():
    s = TeamState("nao2", CFG)
    s.on_claim(_claim("nao1", 10.0, (1.0, 1.0), 1.0))
    s.on_pose("nao1", 10.0, 1.0, 1.0)
    v = s.version
    s.on_alive("nao1", False)
    assert s.goal_taken(10.1, (1.0, 1.0), 9.0) is None
    assert s.released == ["nao1"] and s.version > v
    assert s.mate_poses(10.1) == []
    # Back alive (a restart): its next claim counts again.
    s.on_alive("nao1", True)
    s.on_claim(_claim("nao1", 12.0, (1.0, 1.0), 1.0))
    assert s.goal_taken(12.1, (1.0, 1.0), 9.0) == "nao1"


def test_own_and_stale_claims_are_ignored():
    s = TeamState("nao1", CFG)
    assert not s.on_claim(_claim("nao1", 1.0, (1.0, 1.0), 0.5))
    assert s.active_claims(1.0) == []
    s.on_claim(_claim("nao2", 5.0, (1.0, 1.0), 0.5))
    assert not s.on_claim(_claim("nao2", 4.0, (8.0, 8.0), 0.5))  # out of order: dropped
    assert s.active_claims(5.0)[0].goal_x_m == 1.0


def test_claim_message_round_trip_and_path_limit():
    path = [(0.1 * i, 0.0) for i in range(100)]
    c = make_claim("nao1", 7, 0.35, "explore", (9.0, 0.0), "living", 9.5, path)
    assert len(c.path) == 8 and math.dist(c.path[0], c.path[1]) >= 0.3
    assert TeamClaim.decode(c.encode()) == c
    idle = make_claim("nao1", 7, 0.35, "explore", None, "", 0.0, [])
    assert idle.mode == "idle"


# --- coverage summaries -----------------------------------------------------------------------
def test_coverage_round_trip_and_merge():
    rng = np.random.default_rng(3)
    observed = rng.random((112, 232)) < 0.2  # 0.05 m cells of an 11.6 x 5.6 m grid
    msg = coverage_message(
        "nao2", 40, 2.0, (-0.3, -0.3), 0.05, observed, 0.2, {"kitchen": 1.5, "living": -1.0}
    )
    back = TeamCoverage.decode(msg.encode())
    mask = decode_seen(back.seen_b64, back.height, back.width)
    assert np.array_equal(mask, pool_seen(observed, 4))
    assert back.resolution_m == pytest.approx(0.2) and back.room_names == ["kitchen", "living"]
    # Merged into a teammate's view and sampled on its 0.1 m planning grid.
    s = TeamState("nao1", CFG, ["kitchen", "living"])
    s.on_coverage(back)
    seen = s.seen_on((-0.3, -0.3), 0.1, (56, 116))
    assert seen is not None and seen.shape == (56, 116)
    assert np.array_equal(seen, pool_seen(observed, 4).repeat(2, 0).repeat(2, 1)[:56, :116])
    assert s.room_seen == {"kitchen": 1.5, "living": -1.0}
    # A 6-room home's summary stays small on the wire.
    assert len(msg.encode()) < 4000


def test_resample_outside_is_unseen_and_encode_is_exact():
    m = np.zeros((3, 4), bool)
    m[1, 2] = True
    assert np.array_equal(decode_seen(encode_seen(m), 3, 4), m)
    out = resample(m, (0.0, 0.0), 1.0, (-1.0, -1.0), 1.0, (5, 6))
    assert out.sum() == 1 and out[2, 3]
    with pytest.raises(ValueError):
        decode_seen(encode_seen(m), 30, 40)


# --- yielding ----------------------------------------------------------------------------------
DOOR = (0.0, 0.0)


def _line(a, b, step=0.3):
    n = max(1, int(math.dist(a, b) / step))
    return [(a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n) for k in range(1, n + 1)]


def test_exactly_one_of_two_robots_in_a_door_yields():
    a, b = (-1.0, 0.0), (0.9, 0.1)
    pa, pb = _line(a, (3.0, 0.0)), _line(b, (-3.0, 0.0))
    ya = must_yield("nao1", a, pa, "nao2", b, pb, [DOOR], CFG)
    yb = must_yield("nao2", b, pb, "nao1", a, pa, [DOOR], CFG)
    assert ya is None and yb == DOOR
    # Far apart, or no door near: nobody yields.
    assert must_yield("nao2", (6.0, 0.0), pb, "nao1", a, pa, [DOOR], CFG) is None
    assert must_yield("nao2", b, pb, "nao1", a, pa, [(20.0, 20.0)], CFG) is None
    # Paths that do not meet (side by side in different rooms' corners): nobody yields.
    assert (
        must_yield(
            "nao2", (1.0, 1.5), [(1.5, 2.0)], "nao1", (-1.0, -1.5), [(-1.5, -2.0)], [DOOR], CFG
        )
        is None
    )


def _toy_run(starts, goals, steps=4000, dt=0.1, v=0.15):
    """Two discs walk to their goals through a 1 m door in the wall x = 0 (|y| < 0.5 open).
    The rule decides who yields; the yielding one walks to the nearest point outside the
    other's corridor discs (on its own side of the wall) and waits; a walker stops short of
    the other's body (the sonar layer). Returns the steps to finish, yields, min distance."""
    ids = ["nao1", "nao2"]
    pos = {r: np.array(s, float) for r, s in zip(ids, starts, strict=True)}
    goal = {r: np.array(g, float) for r, g in zip(ids, goals, strict=True)}
    waiting = {r: 0.0 for r in ids}
    yields = {r: 0 for r in ids}
    was = {r: False for r in ids}
    min_d = 1e9

    def path(r):
        p, g = pos[r], goal[r]
        if np.sign(p[0]) != np.sign(g[0]) and abs(p[0]) > 0.05:  # through the door first
            return _line(tuple(p), (0.0, 0.0)) + _line((0.0, 0.0), tuple(g))
        return _line(tuple(p), tuple(g))

    for k in range(steps):
        done = all(np.linalg.norm(pos[r] - goal[r]) < 0.1 for r in ids)
        if done:
            return k, yields, min_d, waiting
        paths = {r: path(r) for r in ids}
        for r in ids:
            o = ids[1 - ids.index(r)]
            door = must_yield(r, tuple(pos[r]), paths[r], o, tuple(pos[o]), paths[o], [DOOR], CFG)
            if door is not None:
                yields[r] += 0 if was[r] else 1
                was[r] = True
                waiting[r] += dt
                discs = yield_discs(tuple(pos[o]), paths[o], CFG)
                inside = [d for d in discs if math.dist(pos[r], d[:2]) < d[2]]
                if inside:  # step away from the nearest disc centre, staying on my side
                    d = min(inside, key=lambda d: math.dist(pos[r], d[:2]))
                    away = pos[r] - np.array(d[:2])
                    n = np.linalg.norm(away)
                    away = away / n if n > 1e-6 else np.array([np.sign(pos[r][0]) or 1.0, 0.0])
                    if abs(pos[r][0]) < 0.3:  # in the door: back out along x only
                        away = np.array([np.sign(pos[r][0] - pos[o][0]) or 1.0, 0.0])
                    pos[r] = pos[r] + v * dt * away
                continue
            was[r] = False
            nxt = np.array(paths[r][0])
            step = nxt - pos[r]
            n = np.linalg.norm(step)
            if n < 1e-9:
                continue
            new = pos[r] + min(v * dt, n) * step / n
            if np.linalg.norm(new - pos[o]) < 0.4:  # the reactive layer: stop short of it
                continue
            pos[r] = new
        min_d = min(min_d, float(np.linalg.norm(pos["nao1"] - pos["nao2"])))
    return None, yields, min_d, waiting


def test_toy_door_meeting_exactly_one_yields_no_livelock_no_collision():
    k, yields, min_d, waiting = _toy_run([(-3.0, 0.2), (3.0, -0.3)], [(3.0, 0.0), (-3.0, 0.0)])
    assert k is not None, "deadlock or livelock: the robots never both arrived"
    assert yields["nao1"] == 0 and yields["nao2"] >= 1  # nao1 has right of way
    assert min_d >= 0.35  # two 0.16 m bodies never touched
    assert waiting["nao2"] < CFG.yield_timeout_s


@pytest.mark.parametrize("seed", range(8))
def test_toy_door_meetings_from_random_starts_always_finish(seed):
    rng = np.random.default_rng(seed)
    a = (-rng.uniform(1.5, 4.0), rng.uniform(-1.5, 1.5))
    b = (rng.uniform(1.5, 4.0), rng.uniform(-1.5, 1.5))
    ga = (rng.uniform(1.5, 4.0), rng.uniform(-1.5, 1.5))
    gb = (-rng.uniform(1.5, 4.0), rng.uniform(-1.5, 1.5))
    k, yields, min_d, waiting = _toy_run([a, b], [ga, gb])
    assert k is not None
    assert yields["nao1"] == 0
    assert min_d >= 0.35
    assert max(waiting.values()) < CFG.yield_timeout_s


def test_yield_discs_cover_the_corridor():
    discs = yield_discs((0.0, 0.0), [(1.0, 0.0), (2.0, 0.0)], CFG)
    assert all(d[2] >= CFG.corridor_half_width_m for d in discs)
    xs = [d[0] for d in discs]
    assert min(xs) == 0.0 and max(xs) == pytest.approx(2.0)
    gaps = np.diff(sorted(xs))
    assert gaps.max() <= CFG.corridor_half_width_m
