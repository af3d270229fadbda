"""The grid's faster sonar update (candidate cells by range and cone before the exact tests)
leaves exactly what the full-square update left: same log-odds, counts and first-free times
over a random walk with echoes, no echoes, readings at the limit and poses near the edges."""

from __future__ import annotations

import math

import numpy as np

from services.robot_agent.mapping import OccupancyGrid
from shared.robot_model import NAO
from shared.scenario import DEFAULT_SCENARIO, load_scenario


def reference_update_sonar(
    g: OccupancyGrid, pose, left_m, right_m, t_s, max_range_m=NAO.sonar_max_range_m
) -> None:
    """The full-square form the candidate version replaced."""
    g.t_s = t_s
    x, y, th = pose
    sx = x + NAO.sonar_forward_m * math.cos(th)
    sy = y + NAO.sonar_forward_m * math.sin(th)
    cx, cy = g.cell_of(sx, sy)
    ix, iy = cx + g._off[:, 0], cy + g._off[:, 1]
    dx = g.origin[0] + (ix + 0.5) * g.res - sx
    dy = g.origin[1] + (iy + 0.5) * g.res - sy
    rng = np.hypot(dx, dy)
    bearing = np.arctan2(dy, dx) - th
    half = math.radians(NAO.sonar_cone_deg) / 2
    c = g.cfg
    for side, reading in ((1.0, left_m), (-1.0, right_m)):
        rel = (bearing - side * math.radians(NAO.sonar_yaw_deg) + math.pi) % (2 * math.pi)
        in_cone = np.abs(rel - math.pi) <= half
        if reading is None:
            free = in_cone & (rng <= c.sonar_noecho_range_m)
            g._apply(ix[free], iy[free], c.sonar_noecho_free)
            continue
        r = float(reading)
        free = in_cone & (rng < r - c.sonar_hit_tol_m)
        arc = in_cone & (np.abs(rng - r) <= c.sonar_hit_tol_m)
        if r >= max_range_m - 1e-3:
            arc[:] = False
        g._apply(ix[free], iy[free], c.sonar_free)
        ok = arc & g.inside(ix, iy)
        aix, aiy = ix[ok], iy[ok]
        if c.sonar_explained:
            lo_arc = g.logodds[aiy, aix]
            if (
                (lo_arc > c.sonar_occ_cap) | (g.prior_occ[aiy, aix] & (lo_arc >= c.known_logodds))
            ).any():
                continue
        cand = g.logodds[aiy, aix] > -c.known_logodds
        if not cand.any():
            continue
        aix, aiy = aix[cand], aiy[cand]
        arc_len = max(len(aix) * c.resolution_m**2 / (2 * c.sonar_hit_tol_m), c.resolution_m)
        occ = c.sonar_occ * min(1.0, c.sonar_arc_ref_m / arc_len)
        room = np.clip(c.sonar_occ_cap - g.logodds[aiy, aix], 0.0, occ)
        g._apply(aix, aiy, room)


def test_candidate_sonar_update_equals_the_full_square_update():
    plan = load_scenario(DEFAULT_SCENARIO).plan()
    fast, ref = OccupancyGrid.for_plan(plan), OccupancyGrid.for_plan(plan)
    rng = np.random.default_rng(3)
    x0, y0 = fast.origin
    x1, y1 = x0 + fast.width * fast.res, y0 + fast.height * fast.res
    choices = [None, NAO.sonar_max_range_m, NAO.sonar_min_range_m]
    for k in range(300):
        # Mostly inside, some beyond the edges; a few headings on exact multiples of 45 deg.
        pose = (
            rng.uniform(x0 - 0.5, x1 + 0.5),
            rng.uniform(y0 - 0.5, y1 + 0.5),
            rng.uniform(-4, 4) if k % 10 else (k // 10 % 8) * math.pi / 4,
        )
        if k % 3 == 0:  # revisit: evidence accumulates on the same cells
            pose = (x0 + 1.5 + 0.01 * k, y0 + 1.5, 0.3 * k)
        left, right = (
            choices[i] if (i := rng.integers(0, 6)) < 3 else rng.uniform(0.2, 2.6) for _ in range(2)
        )
        fast.update_sonar(pose, left, right, 0.1 * k)
        reference_update_sonar(ref, pose, left, right, 0.1 * k)
    np.testing.assert_array_equal(fast.logodds, ref.logodds)
    np.testing.assert_array_equal(fast.observed, ref.observed)
    np.testing.assert_array_equal(fast.free_since_s, ref.free_since_s)
    assert (fast.observed > 0).sum() > 2000 and (fast.logodds > 0.5).sum() > 50


def reference_apply(g: OccupancyGrid, ix, iy, delta, count=True) -> None:
    """The (row, column) form with np.unique(return_index) for every call."""
    ok = g.inside(ix, iy)
    ix, iy = ix[ok], iy[ok]
    delta = np.broadcast_to(np.asarray(delta, np.float32), ok.shape)[ok]
    if ix.size == 0:
        return
    lin, first = np.unique(iy * g.width + ix, return_index=True)
    cy, cx = np.divmod(lin, g.width)
    lo = g.logodds
    lo[cy, cx] = np.clip(lo[cy, cx] + delta[first], g.cfg.l_min, g.cfg.l_max)
    if count:
        g.observed[cy, cx] = np.minimum(g.observed[cy, cx] + 1, 65000)
        newly = (lo[cy, cx] < -g.cfg.known_logodds) & ~np.isfinite(g.free_since_s[cy, cx])
        g.free_since_s[cy[newly], cx[newly]] = g.t_s


def test_flat_apply_equals_the_row_column_apply():
    plan = load_scenario(DEFAULT_SCENARIO).plan()
    fast, ref = OccupancyGrid.for_plan(plan), OccupancyGrid.for_plan(plan)
    rng = np.random.default_rng(5)
    for k in range(400):
        n = int(rng.integers(0, 300))
        ix = rng.integers(-5, fast.width + 5, n)
        iy = rng.integers(-5, fast.height + 5, n)
        # A scalar (free rays, sonar, footprint), or one per point (duplicates, different values).
        delta = float(rng.uniform(-1, 1)) if k % 2 else rng.uniform(-1, 1, n)
        fast.t_s = ref.t_s = 0.1 * k
        fast._apply(ix, iy, delta, count=bool(k % 5))
        reference_apply(ref, ix, iy, delta, count=bool(k % 5))
    np.testing.assert_array_equal(fast.logodds, ref.logodds)
    np.testing.assert_array_equal(fast.observed, ref.observed)
    np.testing.assert_array_equal(fast.free_since_s, ref.free_since_s)
    assert np.isfinite(fast.free_since_s).sum() > 100
