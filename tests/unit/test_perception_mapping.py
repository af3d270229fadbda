"""Feature mapping (Algorithm 1), Laplacian edges / floor boundary and placement validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robot_agent.perception import (
    FeatureExtractor,
    FeatureMap,
    PlacementValidator,
    floor_boundary,
    laplacian_edges,
)
from shared.robot_model import project_world_point
from shared.scenario import DEFAULT_SCENARIO, load_scenario
from tests.support.synthetic import default_intrinsics

INTR = default_intrinsics()
PITCH = 0.4


def _floor_image(pose, marks, rng):
    """A dark floor with bright square markers (strong corners) at known world points."""
    img = np.full((240, 320, 3), 60, np.uint8)
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    for mx, my in marks:
        corners = [
            project_world_point(np.array([mx + dx, my + dy, 0.0]), pose, 0.0, PITCH, INTR)
            for dx, dy in ((0, 0), (0.06, 0), (0.06, 0.06), (0, 0.06))
        ]
        if min(c[2] for c in corners) <= 0:
            continue
        import cv2

        cv2.fillPoly(img, [np.array([(c[0], c[1]) for c in corners], np.int32)], (230, 230, 230))
    return img


def test_feature_map_merges_repeated_sightings_in_world_coordinates():
    rng = np.random.default_rng(0)
    marks = [(2.0 + 0.4 * i, 0.6 + 0.5 * j) for i in range(3) for j in range(3)]
    corners = [(mx + dx, my + dy) for mx, my in marks for dx in (0, 0.06) for dy in (0, 0.06)]
    fx, fm = FeatureExtractor(), FeatureMap()
    lines = []
    for k in range(6):  # walk forward 5 cm per frame
        pose = (0.5 + 0.05 * k, 1.1, 0.0)
        uv, desc = fx.extract(_floor_image(pose, marks, rng))
        assert len(uv) >= 9
        obs = fm.update(0.1 * k, uv, desc, pose, 0.0, PITCH, INTR)
        lines += fm.console
        # Range and bearing put the points on the markers' corners. (A range bound would
        # not do: update() drops points outside [min_range_m, max_range_m] itself.)
        seen = [
            (
                pose[0] + o.range_m * math.cos(pose[2] + o.bearing_rad),
                pose[1] + o.range_m * math.sin(pose[2] + o.bearing_rad),
            )
            for o in obs
        ]
        assert seen and np.median([min(math.dist(p, c) for c in corners) for p in seen]) < 0.05
    conf = fm.confirmed()
    assert 9 <= len(conf) <= 9 * 4 + 6  # each marker's corners, not one point per frame
    assert len(fm.points) < 6 * 9 * 4  # sightings were merged
    errs = [min(math.dist(p.xy, c) for c in corners) for p in conf]
    assert np.median(errs) < 0.05
    assert lines and all(line.startswith("New feature detected at (") for line in lines)


def test_edges_and_floor_boundary_find_a_wall_base():
    pose = (0.0, 0.0, 0.0)
    rng = np.random.default_rng(1)
    img = np.full((240, 320), 90, np.uint8)
    # a textured obstacle whose base is 1.5 m ahead: everything above that image row
    _, v_base, _ = project_world_point(np.array([1.5, 0.0, 0.0]), pose, 0.0, PITCH, INTR)
    vb = int(round(v_base))
    img[:vb] = rng.integers(0, 255, (vb, 320))
    img[vb + 20] = 200  # a thin grout line on the floor: not an obstacle
    edges = laplacian_edges(img)
    assert edges.dtype == np.uint8 and set(np.unique(edges)) <= {0, 255}
    obst, free = floor_boundary(edges, 0.0, PITCH, INTR)
    assert len(obst) >= 60
    assert abs(np.median(obst[:, 0]) - 1.5) < 0.08
    assert len(free) >= len(obst)


def test_placement_finds_the_misplaced_toy_and_the_rotated_table():
    sc = load_scenario(DEFAULT_SCENARIO)
    pv = PlacementValidator(sc.plan())
    toy = next(o for o in sc.objects if o.kind == "toy")
    ev = pv.check_object("toy", toy.center_m)
    assert ev is not None and ev.hazard_type == "misplaced_object"
    assert pv.check_object("toy", (toy.center_m[0] + 0.1, toy.center_m[1])) is None  # reported once
    assert pv.check_object("toy", toy.expected_center_m) is None  # where it belongs
    rng = np.random.default_rng(2)
    events = []
    for f in sc.furniture:  # points on the TRUE outlines (the coffee table is turned 25 deg)
        cx, cy = f.center_m
        yaw = math.radians(f.yaw_deg)
        t = rng.uniform(-0.5, 0.5, 300)
        side = rng.integers(0, 4, 300)
        lx = np.where(side < 2, t * f.size_m[0], np.where(side == 2, 0.5, -0.5) * f.size_m[0])
        ly = np.where(side < 2, np.where(side == 0, 0.5, -0.5) * f.size_m[1], t * f.size_m[1])
        pts = np.stack(
            [
                cx + lx * math.cos(yaw) - ly * math.sin(yaw),
                cy + lx * math.sin(yaw) + ly * math.cos(yaw),
            ],
            1,
        ) + rng.normal(0, 0.02, (300, 2))
        events += pv.add_obstacle_points(pts)
    assert [e.name for e in events] == ["coffee-table"]
    assert events[0].hazard_type == "misaligned_furniture"
    assert math.dist(events[0].xy, (2.6, 2.9)) < 0.2
    # The stats' account: only free-standing pieces, the turned one reported with its fit.
    evidence = pv.evidence()
    assert set(evidence) == {f.name for f in pv.free_standing()}
    table = evidence["coffee-table"]
    assert table["reported"] and table["inliers"] > table["plan_inliers"]
    assert abs(table["yaw_deg"] - 25.0) <= 5.0


def _outline_points(f, rng, n=300):
    cx, cy = f.center_m
    yaw = math.radians(f.yaw_deg)
    t = rng.uniform(-0.5, 0.5, n)
    side = rng.integers(0, 4, n)
    lx = np.where(side < 2, t * f.size_m[0], np.where(side == 2, 0.5, -0.5) * f.size_m[0])
    ly = np.where(side < 2, np.where(side == 0, 0.5, -0.5) * f.size_m[1], t * f.size_m[1])
    return np.stack(
        [
            cx + lx * math.cos(yaw) - ly * math.sin(yaw),
            cy + lx * math.sin(yaw) + ly * math.cos(yaw),
        ],
        1,
    ) + rng.normal(0, 0.02, (n, 2))


def test_placement_finds_turned_and_shifted_pieces_at_their_new_centre():
    # Issue #19: a piece may be shifted and turned; it is reported at its new centre. A pure
    # shift is not reported (whole-system runs: only false reports), nor is a piece in place
    # or one against a wall.
    from dataclasses import replace

    sc = load_scenario(DEFAULT_SCENARIO)
    rng = np.random.default_rng(4)
    judged = 0
    for f in sc.furniture:
        f = replace(f, expected_center_m=None, expected_yaw_deg=None)
        pv = PlacementValidator(replace(sc, furniture=[f]).plan())
        against = not pv.free_standing()
        for dx, dy, turn in ((0.3, 0.0, 20.0), (0.0, -0.25, -25.0), (0.3, 0.0, 0.0)):
            moved = replace(
                f, center_m=(f.center_m[0] + dx, f.center_m[1] + dy), yaw_deg=f.yaw_deg + turn
            )
            pv = PlacementValidator(replace(sc, furniture=[f]).plan())
            events = pv.add_obstacle_points(_outline_points(moved, rng))
            if against or turn == 0.0:
                assert events == [], (f.name, dx, dy, turn)
                continue
            assert [e.name for e in events] == [f.name], (f.name, dx, dy, turn)
            assert events[0].hazard_type == "misaligned_furniture"
            assert math.dist(events[0].xy, moved.center_m) < 0.15, (f.name, events[0].xy)
        judged += not against
        pv = PlacementValidator(replace(sc, furniture=[f]).plan())
        assert pv.add_obstacle_points(_outline_points(f, rng)) == [], f.name  # in place
    assert judged >= 2


def test_each_point_is_evidence_for_the_nearest_piece_only():
    # Issue #19 (seed-11 tuning run): an armchair 0.6 m beside a coffee table in place gave the
    # table its outline points (within furniture_margin_m), and the table's fit turned onto
    # them. A point belongs to the piece whose planned outline is nearest.
    from dataclasses import replace

    sc = load_scenario(DEFAULT_SCENARIO)
    table = next(f for f in sc.furniture if f.name == "coffee-table")
    table = replace(
        table, center_m=(2.6, 2.9), yaw_deg=0.0, expected_center_m=None, expected_yaw_deg=None
    )
    chair = replace(
        table,
        name="armchair",
        kind="armchair",
        size_m=(0.7, 0.7, 0.9),
        center_m=(2.6 + table.size_m[0] / 2 + 0.5 + 0.35, 2.9),
    )
    pv = PlacementValidator(replace(sc, furniture=[table, chair], objects=[]).plan())
    rng = np.random.default_rng(6)
    events = pv.add_obstacle_points(
        np.vstack([_outline_points(table, rng), _outline_points(chair, rng)])
    )
    assert events == []
    ev = pv.evidence()
    assert ev["coffee-table"]["points"] == pytest.approx(300, abs=10)  # not the chair's 300 too
    assert ev["armchair"]["points"] == pytest.approx(300, abs=10)
