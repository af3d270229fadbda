"""Occupancy grid: sonar inverse model, camera rays, footprint, plan prior, scores, message."""

import math

import numpy as np
import pytest

from evaluation.coverage import grid_scores
from services.robot_agent.mapping import GridConfig, OccupancyGrid
from shared.codec import DecodeError
from shared.messages import GRID_UNKNOWN
from shared.messages import OccupancyGrid as GridMessage
from shared.scenario import DEFAULT_SCENARIO, load_scenario


def _grid() -> OccupancyGrid:
    return OccupancyGrid((0.0, 0.0, 6.0, 4.0), GridConfig())


def _lo(g, x, y):
    ix, iy = g.cell_of(x, y)
    return float(g.logodds[iy, ix])


def test_sonar_echo_clears_the_cone_and_marks_the_arc():
    g = _grid()
    for k in range(10):
        g.update_sonar((1.0, 2.0, 0.0), 1.5, 1.5, 0.1 * k)  # both cones see a wall 1.55 m ahead
    # Free inside the left cone (axis +25 deg), occupied on the arc at 1.5 m from the sensor.
    a = math.radians(25)
    sx = 1.05
    assert _lo(g, sx + 0.8 * math.cos(a), 2.0 + 0.8 * math.sin(a)) < -0.4
    assert _lo(g, sx + 1.5 * math.cos(a), 2.0 + 1.5 * math.sin(a)) > 0.4
    # Behind the robot and beyond the echo: untouched.
    assert _lo(g, 0.3, 2.0) == 0.0
    assert _lo(g, sx + 2.2, 2.0) == 0.0


def test_sonar_no_echo_clears_weakly_and_reading_at_limit_marks_nothing():
    g = _grid()
    g.update_sonar((1.0, 2.0, 0.0), None, 2.55, 0.0)
    assert -0.2 < _lo(g, 2.0, 2.0 + 0.4) < 0.0
    assert g.occupied().sum() == 0


def test_camera_rays_free_the_floor_and_mark_the_obstacle():
    g = _grid()
    ends = np.column_stack([np.full(20, 2.0), np.linspace(-0.5, 0.5, 20)])
    for k in range(4):
        g.update_camera((1.0, 1.5, math.pi / 2), ends, ends, 0.1 * k)  # facing +y
    # Robot x forward = world +y: the obstacle line is at y = 3.5, x in [0.5, 1.5].
    assert _lo(g, 1.0, 2.5) < -0.4
    assert _lo(g, 1.0, 3.5 + 0.01) > 0.4
    assert _lo(g, 1.0, 1.7) == 0.0  # nearer than the camera sees the floor
    assert np.isfinite(g.free_since_s[g.cell_of(1.0, 2.5)[1], g.cell_of(1.0, 2.5)[0]])


def test_footprint_is_free_and_plan_prior_is_not_observed():
    sc = load_scenario(DEFAULT_SCENARIO)
    g = OccupancyGrid.for_plan(sc.plan("nao1"))
    assert _lo(g, 3.0, 0.0) > 2.0  # the south wall
    assert _lo(g, 2.2, 4.5) > 0.4  # the planned sofa
    assert g.observed.sum() == 0 and (g.cells_uint8() == GRID_UNKNOWN).sum() > 0
    g.update_footprint(1.0, 1.0, 5.0)
    assert _lo(g, 1.0, 1.0) < -0.4 and _lo(g, 1.1, 1.0) < -0.4
    assert g.free_since_s[g.cell_of(1.0, 1.0)[1], g.cell_of(1.0, 1.0)[0]] == 5.0


def test_scores_against_truth():
    sc = load_scenario(DEFAULT_SCENARIO)
    g = OccupancyGrid.for_plan(sc.plan("nao1"))
    room = g.room_mask(sc.room("living").bounds_m)
    args = (g.origin, g.res, g.cfg.known_logodds)
    empty = grid_scores(sc, "living", g.logodds, g.observed, g.free_since_s, *args, 10.0)
    assert empty["coverage"] == 0.0 and empty["time_to_90_coverage_s"] is None
    # A grid that calls the whole room free at t=3 s: full coverage, accuracy below 1
    # (the furniture cells are wrong).
    g.logodds[room] = -2.0
    g.observed[room] = 1
    g.free_since_s[room] = 3.0
    s = grid_scores(sc, "living", g.logodds, g.observed, g.free_since_s, *args, 10.0)
    assert s["coverage"] == 1.0 and s["time_to_90_coverage_s"] == 3.0
    assert 0.6 < s["occupancy_accuracy"] < 0.99
    assert s["coverage_over_time"][-1] == [10.0, 1.0]


def test_grid_message_roundtrip_and_rejects_bad_cells():
    cells = np.arange(12, dtype=np.uint8).reshape(3, 4)
    msg = GridMessage.from_cells("nao1", 4, 0.2, (-0.3, -0.3), 0.05, cells, "explore", "living")
    back = GridMessage.decode(msg.encode())
    assert back.width == 4 and back.height == 3 and back.mode == "explore"
    assert np.array_equal(back.cells(), cells)
    bad = msg.to_json_dict() | {"width": 5}
    with pytest.raises(DecodeError):
        GridMessage.from_json_dict(bad)
    with pytest.raises(DecodeError):
        GridMessage.from_json_dict(msg.to_json_dict() | {"cells_b64": "!!"})


def test_camera_ray_stops_at_a_known_wall():
    g = _grid()
    wall = (g.yy > 2.5) & (g.yy < 2.6)
    g.logodds[wall] = 3.0
    ends = np.array([[2.5, 0.0]])  # the edge image missed the wall's base: the ray goes on
    g.update_camera((1.0, 1.5, math.pi / 2), np.zeros((0, 2)), ends, 0.0)
    assert _lo(g, 1.0, 2.3) < 0.0
    assert _lo(g, 1.0, 3.2) == 0.0  # behind the wall: not seen


def test_camera_obstacle_points_wear_known_free_floor_down_slowly():
    g = OccupancyGrid((0.0, 0.0, 4.0, 4.0), GridConfig())
    pt = np.array([[1.0, 0.0]])
    ix, iy = g.cell_of(2.0, 2.0)
    g.logodds[iy, ix] = -0.5  # known free
    jx, jy = g.cell_of(2.0, 2.5)  # an unknown cell gets the full weight
    for _ in range(2):
        g.update_camera((1.0, 2.0, 0.0), pt, np.zeros((0, 2)), 0.0)
        g.update_camera((1.0, 2.5, 0.0), pt, np.zeros((0, 2)), 0.0)
    c = g.cfg
    assert g.logodds[jy, jx] == pytest.approx(2 * c.camera_occ)
    assert g.logodds[iy, ix] == pytest.approx(-0.5 + 2 * c.camera_occ * c.camera_occ_on_free)


def test_sonar_echo_explained_by_a_known_wall_builds_no_band_in_front_of_it():
    g = _grid()
    wall = (g.xx > 2.6) & (g.xx < 2.7)
    g.logodds[wall] = 2.5
    g.prior_occ[wall] = True
    for k in range(10):
        g.update_sonar((1.0, 2.0, 0.0), 1.58, 1.58, 0.1 * k)  # the wall's face, 1.6 m ahead
    band = (g.xx > 2.5) & (g.xx < 2.6) & (np.abs(g.yy - 2.0) < 0.3)
    assert g.logodds[band].max() <= 0.0  # no false occupied band
    # Without the wall, the same echoes still mark the arc (an unmapped obstacle).
    h = _grid()
    for k in range(10):
        h.update_sonar((1.0, 2.0, 0.0), 1.58, 1.58, 0.1 * k)
    assert h.logodds[band].max() > 0.4
