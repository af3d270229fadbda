"""Consumers of room bounds on an L-shaped room (scenarios/apartment_6rooms.toml: the kitchen
is an L): the agent's grid prior, the obstacle detector's room lookup, the evaluation's room
masks and the viewer's home drawing all see the arm as the room's floor."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.coverage import room_truth_mask, truth_occupancy
from services.robot_agent.mapping.grid import GridConfig, OccupancyGrid, grid_bounds_for_plan
from services.robot_agent.perception.obstacles import PlanFootprints
from services.viewer.home import home_geometry
from shared.scenario import REPO_ROOT, load_scenario


@pytest.fixture(scope="module")
def sc():
    return load_scenario(REPO_ROOT / "scenarios" / "apartment_6rooms.toml")


@pytest.fixture(scope="module")
def lroom(sc):
    rooms = [r for r in sc.rooms if r.extra_bounds_m]
    assert rooms, "the example apartment has an L-shaped room"
    return rooms[0]


def _arm(lroom, shrink=0.2):
    x0, y0, x1, y1 = lroom.extra_bounds_m[0]
    return x0 + shrink, y0 + shrink, x1 - shrink, y1 - shrink


def _in(xx, yy, rect):
    x0, y0, x1, y1 = rect
    return (xx >= x0) & (xx <= x1) & (yy >= y0) & (yy <= y1)


def test_room_lookup_covers_the_arm(sc, lroom):
    x0, y0, x1, y1 = _arm(lroom)
    c = ((x0 + x1) / 2, (y0 + y1) / 2)
    assert sc.room_at(*c) is lroom and sc.plan().room_at(*c).name == lroom.name
    fp = PlanFootprints(sc.plan())
    i = [r.name for r in sc.rooms].index(lroom.name)
    bx0, by0, bx1, by1 = lroom.bounds_m
    assert fp.room_of(c) == i == fp.room_of(((bx0 + bx1) / 2, (by0 + by1) / 2))
    assert fp.explains(c, 0.0, 0.0, i) in (None, "furniture")  # not "outside"


def test_grid_prior_is_floor_in_the_arm(sc, lroom):
    plan = sc.plan()
    cfg = GridConfig()
    g = OccupancyGrid(grid_bounds_for_plan(plan, 0.5), cfg)
    g.seed_plan(plan)
    arm = _in(g.xx, g.yy, _arm(lroom))
    assert arm.sum() > 100
    assert not (g.logodds[arm] >= cfg.prior_wall).any()  # no "outside" prior on the arm
    outside = (g.xx < sc.home_bounds_m[0] - 0.2) | (g.yy < sc.home_bounds_m[1] - 0.2)
    assert (g.logodds[outside] >= cfg.prior_wall).all()


def test_evaluation_masks_include_the_arm(sc, lroom):
    xs = np.arange(-0.5, sc.home_bounds_m[2] + 0.5, 0.05)
    ys = np.arange(-0.5, sc.home_bounds_m[3] + 0.5, 0.05)
    xx, yy = np.meshgrid(xs, ys)
    arm = _in(xx, yy, _arm(lroom))
    occ = truth_occupancy(sc, xx, yy)
    assert (~occ[arm]).mean() > 0.5  # the arm is floor (its furniture aside)
    floor = room_truth_mask(sc, lroom.name, xx, yy)
    assert (floor & arm).sum() > 0.8 * (arm & ~occ).sum()  # erosion trims only the edges


def test_viewer_draws_every_rectangle(sc):
    g = home_geometry(sc)
    assert len(g.rooms) == sum(len(r.rects) for r in sc.rooms)
    assert [n for n, _ in g.rooms if n] == [r.name for r in sc.rooms]
    x0, y0, x1, y1 = g.bounds(0.0)
    hx0, hy0, hx1, hy1 = sc.home_bounds_m
    assert x0 <= hx0 and y0 <= hy0 and x1 >= hx1 and y1 >= hy1


def test_door_graph_joins_every_room(sc):
    g = sc.plan().door_graph()
    assert set(g) == {r.name for r in sc.rooms}
    seen, todo = set(), [sc.rooms[0].name]
    while todo:
        r = todo.pop()
        if r not in seen:
            seen.add(r)
            todo += [other for _, other in g[r]]
    assert seen == set(g)
    assert sum(len(v) for v in g.values()) == 2 * len(sc.doors)


def test_plan_keeps_the_l_shape(sc, lroom, tmp_path):
    from shared.scenario import load_plan

    p = tmp_path / "plan.toml"
    p.write_text(sc.plan("nao1").to_toml())
    plan = load_plan(p)
    assert plan == sc.plan("nao1")
    assert plan.room(lroom.name).rects == lroom.rects
    assert plan.room(lroom.name).room_kind == lroom.room_kind
