"""benchmarks/hazards.py scoring cannot flatter (issue #19): duplicates are false positives,
a failed run counts as all missed, hard negatives are scored apart, tuning seeds refused."""

from __future__ import annotations

import math

import pytest

from benchmarks import hazards as bench
from evaluation.tuning_seeds import TUNING_SEEDS, refused
from services.sim.generator import generate


def _h(hid, typ, xy, t=10.0):
    return {
        "hazard_id": hid,
        "hazard_type": typ,
        "state": "confirmed",
        "x_m": xy[0],
        "y_m": xy[1],
        "first_seen_t_s": t,
    }


@pytest.fixture(scope="module")
def home():
    return generate(13)


def test_duplicates_and_hard_negative_reports_are_false_positives(home):
    fire = next(t for t in home.hazards if t.type == "fire")
    rug = next(o for o in home.objects if o.kind == "rug")
    reports = [
        _h("a", "fire", fire.position_m, 12.0),
        _h("b", "fire", (fire.position_m[0] + 0.1, fire.position_m[1])),  # a duplicate
        _h("c", "fire", rug.center_m),  # the rug called fire
    ]
    r = bench.score(reports, home)
    assert r["matched"] == 1 and r["false_positives"] == 2
    assert r["per_class"]["fire"]["precision"] == pytest.approx(1 / 3)
    assert r["hard_negatives"]["reported"] == 1
    assert r["hard_negatives"]["as"] == {"rug->fire": 1}
    agg = bench.aggregate([r])
    assert agg["hard_negatives"]["reported_as_fire"] == 1
    assert agg["per_class"]["fire"]["median_first_detection_s"] == 12.0


def test_a_report_on_the_edge_of_the_rug_is_the_rug(home):
    # The 1.4 m rug's red blobs are located all over it: a fire reported 0.9 m from its centre
    # along its long side is still the rug's (issue #19: no hard negative reported as fire).
    rug = next(o for o in home.objects if o.kind == "rug")
    a = math.radians(rug.yaw_deg)
    xy = (rug.center_m[0] + 0.9 * math.cos(a), rug.center_m[1] + 0.9 * math.sin(a))
    assert all(math.dist(xy, t.position_m) > 0.5 for t in home.hazards if t.type == "fire")
    r = bench.score([_h("c", "fire", xy)], home)
    assert r["hard_negatives"]["as"] == {"rug->fire": 1}


def test_a_failed_run_counts_every_hazard_missed(home):
    ok = bench.score([_h("a", t.type, t.position_m) for t in home.hazards], home)
    failed = bench.failed_run(home, "rc 1")
    agg = bench.aggregate([ok, failed])
    assert agg["failed_runs"] == 1
    assert agg["recall"] == pytest.approx(0.5)
    for c in agg["per_class"].values():
        assert c["recall"] == pytest.approx(0.5)


def test_tuning_seeds_are_refused(capsys):
    assert refused([1, 5, 11]) == sorted({1, 5, 11} & TUNING_SEEDS)
    with pytest.raises(SystemExit):
        bench.main(["--seeds", f"{min(TUNING_SEEDS)}", "--duration", "1"])
    assert "tuning" in capsys.readouterr().err


def test_every_seed_a_perception_test_generates_is_a_tuning_seed():
    import re
    from pathlib import Path

    root = Path(__file__).parent
    for name in ("test_perception_generated.py", "test_perception_regression.py"):
        text = (root / name).read_text()
        seeds = {int(s) for s in re.findall(r"homes\((\d+)\)", text)}
        seeds |= {int(s) for m in re.findall(r"SEEDS = \(([\d, ]+)\)", text) for s in m.split(",")}
        assert seeds and seeds <= TUNING_SEEDS, (name, seeds - TUNING_SEEDS)
