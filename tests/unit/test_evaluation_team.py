"""Whole-home team metrics (evaluation/team.py) on synthetic snapshots and tracks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation import metrics as run_metrics
from evaluation import team
from shared.scenario import DEFAULT_SCENARIO, load_scenario

INF = np.inf


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(DEFAULT_SCENARIO)


def test_coverage_time_to_95_shares_and_redundancy():
    floor = np.ones((1, 10), bool)
    floor[0, 9] = False  # not floor: never counts
    ff = np.array(
        [
            [[1, 1, 1, 1, 2, INF, INF, INF, INF, 0]],  # a covers the west half
            [[INF, INF, INF, 3, 4, 5, 6, 7, 20, INF]],  # b the east half, overlapping two cells
        ]
    )
    c = team.coverage_metrics(ff, ["a", "b"], floor, duration_s=30.0, step_s=10.0)
    assert c["free_floor_cells"] == 9 and c["coverage"] == 1.0
    assert c["time_to_95_coverage_s"] == 20.0  # the 9th of 9 cells (ceil(0.95 * 9) = 9)
    assert c["coverage_over_time"] == [[10.0, round(8 / 9, 4)], [20.0, 1.0], [30.0, 1.0]]
    assert c["share_of_covered"] == {"a": round(5 / 9, 4), "b": round(6 / 9, 4)}
    assert c["first_share"] == {"a": round(5 / 9, 4), "b": round(4 / 9, 4)}
    assert c["redundant_coverage"] == round(2 / 9, 4) and c["redundant_until_s"] == 20.0


def test_coverage_never_reaching_95_and_ties():
    floor = np.ones((2, 2), bool)
    ff = np.array([[[2, 2], [INF, INF]], [[2, INF], [INF, INF]]])
    c = team.coverage_metrics(ff, ["a", "b"], floor, duration_s=8.0, step_s=4.0)
    assert c["time_to_95_coverage_s"] is None and c["coverage"] == 0.5
    assert c["first_share"] == {"a": 0.75, "b": 0.25}  # the tied cell is split
    assert c["redundant_until_s"] == 8.0 and c["redundant_coverage"] == 0.5


def test_room_unseen_gaps_and_lost_robots(scenario):
    t = np.arange(0.0, 100.0, 0.5)
    in_living = (2.0, 2.0)
    in_kitchen = (8.0, 2.0)
    # a stays in the living room; b in the kitchen until 40 s, then in the living room
    xa, ya = np.full_like(t, in_living[0]), np.full_like(t, in_living[1])
    xb = np.where(t < 40, in_kitchen[0], in_living[0])
    yb = np.full_like(t, 2.0)
    tracks = {"a": (t, xa, ya), "b": (t, xb, yb)}
    r = team.room_unseen_metrics(tracks, scenario, 0.0, 100.0)
    assert r["room_unseen_s"]["living"] == 0.0
    assert r["room_unseen_s"]["kitchen"] == pytest.approx(60.0)
    assert r["worst_room"] == "kitchen" and r["longest_room_unseen_s"] == pytest.approx(60.0)
    r = team.room_unseen_metrics(tracks, scenario, 0.0, 100.0, lost={"a": 50.0, "b": 80.0})
    assert r["room_unseen_s"]["living"] == pytest.approx(20.0)  # nobody counts after 80 s


def test_collisions_split(scenario):
    stats = {
        "collisions": {"a": 3, "b": 1},
        "robot_collisions": {"a": 1, "b": 1},
        "other_collisions": {"a": 2, "b": 0},
    }
    c = team.collision_metrics(stats)
    assert c["robot_robot_collisions"] == 1 and c["other_collisions"] == 2
    assert c["collisions_total"] == 4
    assert team.collision_metrics({"collisions": {"a": 0}}) == {"collisions_total": 0}


def test_hazard_first_detection_and_per_room(scenario):
    truth = {h.id: h for h in scenario.hazards}
    fire, bottle = truth["h-fire-1"], truth["h-bottle-1"]
    hazards = [
        {
            "hazard_id": "hz1",
            "hazard_type": "fire",
            "state": "confirmed",
            "x_m": fire.position_m[0] + 0.1,
            "y_m": fire.position_m[1],
            "first_seen_t_s": 12.5,
            "robots": ["nao2"],
        },
        {
            "hazard_id": "hz2",
            "hazard_type": "bottle",
            "state": "confirmed",
            "x_m": bottle.position_m[0],
            "y_m": bottle.position_m[1],
            "first_seen_t_s": 3.0,
            "robots": ["nao1"],
        },
    ]
    hm = run_metrics.hazard_metrics(hazards, scenario)
    h = team.hazard_timing_metrics(hazards, scenario, hm["matches"])
    by = {p["truth_id"]: p for p in h["first_detection"]}
    assert by["h-fire-1"]["first_detection_s"] == 12.5 and by["h-fire-1"]["room"] == "kitchen"
    assert by["h-bottle-1"]["first_detection_s"] == 3.0 and by["h-bottle-1"]["room"] == "living"
    assert not by["h-plate-1"]["found"]
    assert h["max_time_to_first_detection_s"] == 12.5
    assert h["per_room"]["kitchen"]["found"] == 1 and h["per_room"]["living"]["found"] == 1
    assert sum(r["truth"] for r in h["per_room"].values()) == len(scenario.hazards)


def test_compute_reads_the_snapshots(tmp_path, scenario):
    res, origin = 0.1, (-0.2, -0.2)
    shape = (54, 114)  # the default home (11 x 5 m) and a margin
    ff = np.full((2,) + shape, np.inf, np.float32)
    ff[0][:, : shape[1] // 2] = 5.0
    ff[1][:, shape[1] // 2 :] = 9.0
    (tmp_path / "team_map").mkdir()
    snap = {
        "t_s": np.asarray(60.0),
        "origin": np.asarray(origin),
        "resolution": np.asarray(res),
        "logodds": np.zeros(shape, np.float32),
        "robots": np.asarray(["nao1", "nao2"]),
        "first_free_s": ff,
    }
    np.savez_compressed(tmp_path / "team_map" / "map_0010.0.npz", **snap)
    np.savez_compressed(tmp_path / "team_map" / "map_final.npz", **snap)
    t = np.arange(0, 60, 0.5)
    for rid, x in (("nao1", 2.0), ("nao2", 8.0)):
        rows = [f"{ti:.3f} {x} 2.0 0 0 0 0 1" for ti in t]
        (tmp_path / f"truth_{rid}.tum").write_text("\n".join(rows) + "\n")
    stats = {"sim_time_s": 60.0, "collisions": {"nao1": 0, "nao2": 0}}
    (tmp_path / "sim_stats.json").write_text(json.dumps(stats))
    out = team.compute(tmp_path, scenario, ["nao1", "nao2"], stats, [], [])
    assert out["snapshots"] == 2 and out["coverage"] == 1.0
    assert out["time_to_95_coverage_s"] == 9.0
    assert out["redundant_coverage"] == 0.0
    assert out["patrol"]["window"] == "after 95 % coverage"
    assert out["patrol"]["longest_room_unseen_s"] == 0.0
    assert "home free floor" in out["definitions"]
