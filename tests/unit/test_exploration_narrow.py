"""Narrow gaps (the seed-32 kitchen wedge) on synthetic grids: the planner keeps out of a gap
narrower than about twice the sonar guard, a robot already inside one plans its way out (the
pocket it stands in, never a goal), and the motion layer's driven turn walks on along the
planned path where no heading reads the clear distance."""

from __future__ import annotations

import math

import numpy as np

from services.robot_agent.exploration import Explorer, ExplorerConfig, plan_bounds, pool_grid
from services.robot_agent.motion import MotionConfig, MotionController
from tests.support.three_rooms import ROOMS
from tests.support.three_rooms import home as _home

# Room A (x 0-4, y 0-3) gets two 0.4 m blocks at x in [1.8, 2.2]: y < 1.2 and y in [1.8, 2.2].
# Between them a 0.6 m gap (y 1.2-1.8) on the straight line to the door to B (x = 4, y 1-2);
# above the upper block a 0.8 m passage (y 2.2-3.0) round it.
GAP_Y = (1.2, 1.8)


def _home_with_gap(gap=GAP_Y, known=("A",)):
    g = _home(known=known)
    blocks = (g.xx > 1.8) & (g.xx < 2.2) & ((g.yy < gap[0]) | ((g.yy > gap[1]) & (g.yy < 2.2)))
    g.logodds[blocks] = 3.0
    return g


def _pool(g, cfg, xy=None):
    return pool_grid(
        g.logodds,
        g.origin,
        g.res,
        g.cfg.known_logodds,
        plan_bounds(ROOMS),
        cfg.plan_resolution_m,
        cfg,
        escape_from=xy,
    )


def _in_gap(p) -> bool:
    return 1.8 < p[0] < 2.2 and GAP_Y[0] < p[1] < GAP_Y[1]


def test_a_gap_below_the_hard_clearance_is_closed_and_a_wider_one_is_open():
    cfg = ExplorerConfig()
    pg = _pool(_home_with_gap(), cfg)
    mid = pg.cell(2.0, 1.5)
    assert pg.clearance_m[mid] < cfg.hard_clearance_m
    assert pg.clearance_m[mid] > cfg.robot_radius_m + 0.02  # passable before the hard clearance
    assert not np.isfinite(pg.cost[mid])
    assert np.isfinite(pg.cost[pg.cell(2.0, 2.6)])  # the 0.8 m passage
    assert pg.pocket is not None and not pg.pocket.any()
    # A 0.9 m gap (a door's width) stays open.
    wide = _pool(_home_with_gap((1.1, 2.0)), cfg)
    assert np.isfinite(wide.cost[wide.cell(2.0, 1.55)])


def test_the_planner_keeps_out_of_a_narrow_gap_that_was_its_only_way():
    # The blocks span the room but for the gap (a wall with a 0.6 m hole): the west part's
    # only way to the door to B. The old rule (blocked only below the robot radius + 0.02)
    # sent the robot through it; the hard clearance keeps it out (B is out of reach).
    g = _home_with_gap(known=("A", "C"))
    g.logodds[(g.xx > 1.8) & (g.xx < 2.2) & (g.yy > GAP_Y[1])] = 3.0
    pose = (0.7, 1.5, 0.0)
    old = Explorer(ExplorerConfig(hard_clearance_m=0.16), plan_bounds(ROOMS), ROOMS)
    old.step(0.0, pose, g)
    assert old.goal is not None and old.goal.room == "B"
    assert any(_in_gap(p) for p in old.goal.path)
    ex = Explorer(ExplorerConfig(), plan_bounds(ROOMS), ROOMS)
    ex.step(0.0, pose, g)
    assert "B" not in ex.room_cost_m
    assert ex.goal is None or not any(_in_gap(p) for p in ex.goal.path)
    assert ex.escape_plans == 0


def test_a_robot_inside_a_narrow_gap_plans_its_way_out_and_no_goal_inside():
    g = _home_with_gap()
    cfg = ExplorerConfig()
    pose = (2.0, 1.5, math.pi)
    pg = _pool(g, cfg, pose[:2])
    assert pg.pocket is not None and pg.pocket[pg.cell(2.0, 1.5)]
    assert np.isfinite(pg.cost[pg.cell(2.0, 1.5)])
    # The pocket is the gap only: cells below the hard clearance elsewhere stay closed.
    assert not pg.pocket[pg.cell(0.1, 0.1)] and not np.isfinite(pg.cost[pg.cell(0.1, 0.1)])
    ex = Explorer(cfg, plan_bounds(ROOMS), ROOMS)
    ex.step(0.0, pose, g)
    assert ex.escape_plans == 1
    assert ex.goal is not None and len(ex.goal.path) >= 2
    assert not _in_gap(ex.goal.xy)
    # The path leaves the gap within its half length (+ a cell) and does not come back.
    out = [i for i, p in enumerate(ex.goal.path) if not _in_gap(p)]
    assert out and math.dist(ex.goal.path[out[0]], pose[:2]) <= 0.5 + 0.15
    assert all(not _in_gap(p) for p in ex.goal.path[out[0] :])


def _turn_until(mc: MotionController, t0: float, side_m: float, drive, until_s: float):
    """Step the controller (already turning) with both cones at ``side_m``; the first time
    it walks again, or None."""
    t = t0
    while t < until_s:
        cmd = mc.step(t, side_m, side_m, drive=drive)
        if cmd.action == "Forwards":
            return t
        t += 0.05
    return None


def test_a_driven_turn_between_close_walls_walks_on_along_the_planned_path():
    cfg = MotionConfig()
    walk = (0.15, 0.0, 0.0)  # the planner's path is ahead
    side = 0.38  # a 55 deg ray meets a side wall 0.31 m away at ~0.38 m
    mc = MotionController(cfg)
    mc.step(0.0, 0.30, 0.40, drive=walk)  # a side echo below the guard: stop, turn
    t = _turn_until(mc, 0.05, side, walk, 30.0)
    assert (
        t is not None and cfg.narrow_after_s <= t <= cfg.narrow_after_s + cfg.stop_duration_s + 0.2
    )
    assert mc.narrow_resumes == 1
    # Without the narrow escape (the old rule) the turn never ends at these readings.
    old = MotionController(MotionConfig(narrow_after_s=1e6))
    old.step(0.0, 0.30, 0.40, drive=walk)
    assert _turn_until(old, 0.05, side, walk, 30.0) is None
    # The cones still protect it: a reading below guard + narrow_resume_m keeps it turning.
    mc = MotionController(cfg)
    mc.step(0.0, 0.30, 0.40, drive=walk)
    close = cfg.guarded_obstacle_distance_m + cfg.narrow_resume_m - 0.01
    assert _turn_until(mc, 0.05, close, walk, 30.0) is None
    # While the planner still turns towards its path, the controller turns its way.
    mc = MotionController(cfg)
    mc.step(0.0, 0.40, 0.30, drive=walk)  # more room on the left: it starts turning left
    cmd = None
    for k in range(1, 120):
        cmd = mc.step(k * 0.05, side, side, drive=(0.0, -0.7, 0.0))
    assert cmd is not None and cmd.action == "TurnRight" and cmd.wz_radps < 0
    # Not driven (Algorithm 3 alone), nothing changes: the old clear distance rules.
    mc = MotionController(cfg)
    mc.step(0.0, 0.30, 0.40)
    assert _turn_until(mc, 0.05, 0.6, None, 30.0) is None
