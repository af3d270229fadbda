"""The rough-start match against the plan (estimator/start_fix.py), on synthetic boundary
points: it finds a start that was off by decimetres and degrees, refuses an ambiguous
corridor, waits for enough points, gives up in time, and its config refuses bad values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robot_agent.estimator.start_fix import (
    PlanField,
    StartFix,
    StartFixConfig,
    StartLocalizer,
)
from shared.codec import DecodeError
from shared.scenario import PlanFurniture, Wall


def _room_walls(w: float, h: float) -> list[Wall]:
    c = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]
    return [Wall(c[i], c[(i + 1) % 4]) for i in range(4)]


def _outline_points(walls, furniture, near, radius, rng, n=600) -> np.ndarray:
    """Points on the planned outlines (the inner wall faces, furniture edges) within
    ``radius`` of ``near``, with 1.5 cm noise."""
    pts = []
    for w in walls:
        a, b = np.asarray(w.start_m), np.asarray(w.end_m)
        t = rng.uniform(0, 1, 400)
        p = a + t[:, None] * (b - a)
        # Onto the face towards the room's middle (the walls are 0.1 m thick).
        mid = np.array([3.0, 2.0])
        nrm = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
        nrm *= np.sign((mid - a) @ nrm)
        pts.append(p + nrm * (w.thickness_m / 2))
    for f in furniture:
        hx, hy = f.size_m[0] / 2, f.size_m[1] / 2
        yaw = math.radians(f.yaw_deg)
        c, s = math.cos(yaw), math.sin(yaw)
        u = rng.uniform(-1, 1, 200)
        side = rng.integers(4, size=200)
        lx = np.where(side < 2, u * hx, np.where(side == 2, hx, -hx))
        ly = np.where(side < 2, np.where(side == 0, hy, -hy), u * hy)
        pts.append(
            np.column_stack([f.center_m[0] + c * lx - s * ly, f.center_m[1] + s * lx + c * ly])
        )
    p = np.vstack(pts)
    p = p[np.hypot(*(p - near).T) <= radius]
    p = p[rng.permutation(len(p))[:n]]
    return p + rng.normal(0, 0.015, p.shape)


def _to_robot(world: np.ndarray, pose) -> np.ndarray:
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    d = world - (x, y)
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


CFG = StartFixConfig()
ROOM = _room_walls(6.0, 4.0)
TABLE = [PlanFurniture("table", "table", (4.2, 1.2), (1.2, 0.7, 0.75), 20.0)]


def _localizer(walls, furniture, true_start, prior, cfg=CFG, frames=10, clutter=0.15, seed=1):
    rng = np.random.default_rng(seed)
    loc = StartLocalizer(PlanField(walls, furniture, cfg.res_m), prior, (0.3, 0.3, 0.1), cfg)
    # The robot turns in place at its (true) start; the filter believes the prior pose
    # turned by the same odometry.
    for k in range(frames):
        turn = k * 0.35
        truth = (true_start[0], true_start[1], true_start[2] + turn)
        belief = (prior[0], prior[1], prior[2] + turn)
        w = _outline_points(walls, furniture, np.asarray(true_start[:2]), 3.5, rng, n=60)
        n_c = int(clutter * len(w))
        w = np.vstack([w, rng.uniform((0.3, 0.3), (5.7, 3.7), (n_c, 2))])  # objects, feet
        loc.add(0.5 * k, belief, _to_robot(w, truth))
    return loc


def test_a_start_off_by_decimetres_and_degrees_is_found():
    true_start = (2.0, 2.0, 0.3)
    prior = (2.25, 1.8, 0.3 - 0.08)  # 0.32 m and 4.6 degrees off
    loc = _localizer(ROOM + [], TABLE, true_start, prior)
    fix = loc.solve()
    assert fix is not None, loc.last_reason
    x, y, th = fix.apply(prior, prior)
    assert math.hypot(x - true_start[0], y - true_start[1]) < 0.04
    assert abs(th - true_start[2]) < 0.012
    assert fix.inlier_fraction > 0.7 and fix.margin >= CFG.min_margin
    # The same correction moves a later pose of the run the same rigid way.
    later_belief = (prior[0] + 1.0, prior[1], prior[2])
    lx, ly, _ = fix.apply(prior, later_belief)
    c, s = math.cos(-0.08), math.sin(-0.08)
    assert lx == pytest.approx(true_start[0] + (c * 1.0), abs=0.05)
    assert ly == pytest.approx(true_start[1] + (-s * 1.0), abs=0.05)


def test_a_corridor_without_ends_in_view_is_ambiguous():
    # Two long parallel walls: sliding along them fits as well; no fix is made.
    walls = [Wall((-10.0, 0.0), (16.0, 0.0)), Wall((-10.0, 2.0), (16.0, 2.0))]
    loc = _localizer(walls, [], (3.0, 1.0, 0.0), (3.2, 1.1, 0.03), clutter=0.0)
    assert loc.solve() is None
    assert loc.last_reason.startswith("ambiguous")


def test_a_match_far_out_in_the_prior_is_refused():
    # The robot really is 0.75 m and 0.2 rad off (2.5 sigma in x, 2 in heading): the
    # match finds it, but a start that far out is taken for a wrong match.
    true_start = (2.0, 2.0, 0.3)
    prior = (2.75, 2.0, 0.5)
    loc = _localizer(ROOM, TABLE, true_start, prior)
    assert loc.solve() is None and "far out in the prior" in loc.last_reason
    relaxed = StartFixConfig(max_prior_chi2=20.0)
    fix = _localizer(ROOM, TABLE, true_start, prior, cfg=relaxed).solve()
    assert fix is not None and abs(fix.dx_m + 0.75) < 0.05


def test_points_stop_after_the_track_walked_too_far():
    loc = StartLocalizer(PlanField(ROOM, [], CFG.res_m), (2.0, 2.0, 0.0), (0.3, 0.3, 0.1), CFG)
    for k in range(40):  # walking 0.1 m a frame
        loc.add(0.1 * k, (2.0 + 0.1 * k, 2.0, 0.0), np.array([[1.0, 0.0]]))
    assert loc._n == int(CFG.max_track_m / 0.1) + 1


def test_it_waits_for_points_and_gives_up_in_time():
    cfg = StartFixConfig(first_solve_s=1.0, solve_every_s=1.0, give_up_s=3.0)
    field = PlanField(ROOM, [], cfg.res_m)
    loc = StartLocalizer(field, (2.0, 2.0, 0.0), (0.3, 0.3, 0.1), cfg)
    t = 0.0
    while not loc.done and t < 10.0:
        loc.add(t, (2.0, 2.0, 0.0), np.array([[0.5, 0.0]]))  # one point a frame: too few
        assert loc.step(t) is None
        t += 0.1
    assert loc.done and loc.fix is None and 3.0 <= t <= 4.5
    assert "boundary points" in loc.last_reason and loc.attempts >= 2


def test_step_accepts_once_and_then_stops_collecting():
    loc = _localizer(ROOM, TABLE, (2.0, 2.0, 0.3), (2.1, 2.1, 0.35))
    assert loc.step(CFG.first_solve_s - 0.1) is None  # not due yet
    fix = loc.step(CFG.first_solve_s)
    assert isinstance(fix, StartFix) and loc.done
    n = loc._n
    loc.add(20.0, (0, 0, 0), np.ones((10, 2)))
    assert loc._n == n and loc.step(30.0) is None


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"give_up_s": 0.0}, "give_up_s"),
        ({"min_points": 0}, "min_points"),
        ({"min_inlier_fraction": 1.5}, "min_inlier_fraction"),
        ({"fix_yaw_std_rad": -1.0}, "fix_std_m"),
        ({"max_prior_chi2": 0.0}, "max_prior_chi2"),
    ],
)
def test_bad_config_names_the_field(kw, field):
    with pytest.raises(DecodeError) as err:
        StartFixConfig(**kw)
    assert err.value.field == field
