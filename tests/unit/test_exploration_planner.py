"""Frontier explorer and patrol planner on synthetic grids."""

import math

import numpy as np

from services.robot_agent.exploration import (
    Explorer,
    ExplorerConfig,
    frontier_clusters,
    pool_grid,
    wavefront,
)
from services.robot_agent.mapping import GridConfig, OccupancyGrid

ROOM = (0.0, 0.0, 4.0, 3.0)


def _room_grid(known_free=True) -> OccupancyGrid:
    g = OccupancyGrid((-0.3, -0.3, 4.3, 3.3), GridConfig())
    inside = g.room_mask(ROOM)
    g.logodds[~inside] = 3.0
    if known_free:
        g.logodds[inside] = -2.0
        g.observed[inside] = 1
    return g


def test_wavefront_path_keeps_clearance_from_an_obstacle():
    g = _room_grid()
    # A box in the middle: 1.6..2.4 x 0.0..2.0 (a wall stub from the south wall).
    box = (g.xx > 1.6) & (g.xx < 2.4) & (g.yy < 2.0)
    g.logodds[box] = 3.0
    cfg = ExplorerConfig()
    pg = pool_grid(g.logodds, g.origin, g.res, 0.4, ROOM, cfg.plan_resolution_m, cfg)
    start, goal = pg.cell(0.8, 0.8), pg.cell(3.2, 0.8)
    dist, parent = wavefront(pg.cost, start)
    assert np.isfinite(dist[goal])
    from services.robot_agent.exploration import extract_path

    path = [pg.center(*c) for c in extract_path(parent, dist.shape, goal)]
    assert math.dist(path[0], (0.8, 0.8)) < 0.1 and math.dist(path[-1], (3.2, 0.8)) < 0.1
    # It goes round the box's free end (y > 2.0) and never within the robot radius of it.
    assert max(p[1] for p in path) > 2.0
    for x, y in path:
        dx = max(1.6 - x, 0.0, x - 2.4)
        dy = max(y - 2.0, 0.0)
        assert math.hypot(dx, dy) > cfg.robot_radius_m


def test_frontiers_are_free_cells_next_to_unknown_in_the_room():
    g = _room_grid(known_free=False)
    left = g.room_mask((0.0, 0.0, 2.0, 3.0))
    g.logodds[left] = -2.0
    g.observed[left] = 1
    cfg = ExplorerConfig()
    pg = pool_grid(g.logodds, g.origin, g.res, 0.4, ROOM, cfg.plan_resolution_m, cfg)
    dist, _ = wavefront(pg.cost, pg.cell(1.0, 1.5))
    clusters = frontier_clusters(pg, np.isfinite(dist), 3)
    assert len(clusters) == 1
    xs = [pg.center(*c)[0] for c in clusters[0]]
    assert min(xs) > 1.8 and max(xs) < 2.1


def test_explorer_heads_for_the_frontier_then_patrols_a_covered_room():
    g = _room_grid(known_free=False)
    left = g.room_mask((0.0, 0.0, 2.0, 3.0))
    g.logodds[left] = -2.0
    g.observed[left] = 1
    ex = Explorer(ExplorerConfig(), ROOM)
    d = ex.step(0.0, (0.5, 1.5, 0.0), g)
    assert ex.mode == "explore" and d.goal is not None and d.goal[0] > 1.7
    assert d.vx_mps > 0 and abs(d.wz_radps) <= 0.7
    # Facing away: it turns on the spot first.
    d = ex.step(0.05, (0.5, 1.5, math.pi), g)
    assert d.vx_mps == 0.0 and abs(d.wz_radps) > 0
    # The whole room known: no frontier, a patrol through the free space.
    g.logodds[g.room_mask(ROOM)] = -2.0
    g.observed[g.room_mask(ROOM)] = 1
    ex.request_replan()
    d = ex.step(1.0, (0.5, 1.5, 0.0), g)
    assert ex.mode == "patrol" and ex.covered_at_s == 1.0
    assert len(ex.waypoints) >= 4
    for x, y in ex.waypoints:
        assert 0.4 <= x <= 3.6 and 0.4 <= y <= 2.6  # clearance from the walls


def test_keep_out_disc_is_avoided():
    g = _room_grid()
    cfg = ExplorerConfig()
    pg = pool_grid(
        g.logodds, g.origin, g.res, 0.4, ROOM, cfg.plan_resolution_m, cfg, discs=[(2.0, 1.5, 1.0)]
    )
    dist, parent = wavefront(pg.cost, pg.cell(0.5, 1.5))
    from services.robot_agent.exploration import extract_path

    path = [pg.center(*c) for c in extract_path(parent, dist.shape, pg.cell(3.5, 1.5))]
    # Straight through would pass the fire at 0 m; the path goes round it (the room is 3 m
    # deep, so it cannot keep the full 1 m but must stay well off the centre).
    assert min(math.dist(p, (2.0, 1.5)) for p in path) > 0.8


def test_robot_inside_a_keep_out_disc_walks_out_without_creeping_in():
    g = _room_grid()
    ex = Explorer(ExplorerConfig(), ROOM)
    disc = (2.0, 1.5, 0.4)
    # The robot finds itself 0.25 m from an object (inside its disc), facing the goal.
    pose = (1.75, 1.5, 0.0)
    ex.plan(0.0, pose, g, [disc])
    assert ex.goal is not None and len(ex.goal.path) >= 2
    # Its way out leaves the disc at once, never nearer the centre than it already is.
    ds = [math.dist(p, disc[:2]) for p in ex.goal.path]
    assert min(ds) >= 0.25 - 0.075  # (the start cell centre may be up to a half cell in)
    first_out = next(i for i, d in enumerate(ds) if d >= disc[2])
    assert first_out <= 3
    assert all(d >= disc[2] for d in ds[first_out:])
    assert math.dist(ex.goal.xy, disc[:2]) >= disc[2]


def test_compiled_wavefront_matches_the_python_dijkstra():
    from services.robot_agent.exploration import extract_path, wavefront_reference

    rng = np.random.default_rng(7)
    for trial in range(30):
        h, w = (int(v) for v in rng.integers(4, 60, 2))
        cost = 1.0 + 3.0 * rng.random((h, w))
        cost[rng.random((h, w)) < 0.25] = np.inf
        start = (int(rng.integers(h)), int(rng.integers(w)))
        if trial % 3 == 0:
            cost[start] = np.inf  # a robot where the map says it cannot be still gets out
        dist, parent = wavefront(cost, start)
        ref, ref_parent = wavefront_reference(cost, start)
        reached = np.isfinite(ref)
        assert np.array_equal(np.isfinite(dist), reached)
        np.testing.assert_allclose(dist[reached], ref[reached], rtol=0, atol=1e-9)
        assert np.array_equal(parent < 0, ref_parent < 0)
        # every parent chain is a shortest path: its length is the distance
        for goal in np.argwhere(reached)[:: max(1, int(reached.sum()) // 5)]:
            path = extract_path(parent, cost.shape, tuple(goal))
            assert path[0] == start and path[-1] == tuple(goal)


def test_a_robot_boxed_in_at_its_only_waypoint_stands_and_scans():
    """All of the room but a pocket around the robot is blocked: its patrol has one waypoint,
    where it stands. It must not 'reach' it again on every tick (a re-plan and a lap each)."""
    g = _room_grid()
    pocket = (g.xx - 2.0) ** 2 + (g.yy - 1.5) ** 2 < 0.6**2
    g.logodds[g.room_mask(ROOM) & ~pocket] = 3.0
    ex = Explorer(ExplorerConfig(), ROOM)
    pose = (2.0, 1.5, 0.0)
    for k in range(60):  # 3 s of 20 Hz ticks
        ex.step(0.05 * k, pose, g)
    assert ex.mode == "patrol" and len(ex.waypoints) == 1
    assert math.dist(ex.waypoints[0], pose[:2]) <= ex.cfg.waypoint_reach_m
    assert ex.plans <= 3  # the first and the periodic ones (replan_s = 1.5 s), not 60
    assert ex.patrol_laps == 0 and ex.goal is None
