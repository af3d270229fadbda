"""The scenario generator: valid, seeded, nothing overlapping, hazards reachable, round trip."""

from __future__ import annotations

import math

import pytest

from services.sim.generator import generate, main
from shared.scenario import load_scenario


@pytest.mark.parametrize("seed", range(6))
def test_generated_homes_are_valid_and_clear(seed):
    sc = generate(seed)  # generate() runs the loader's validation itself
    assert sc == generate(seed)
    kinds = sorted(o.kind for o in sc.objects)
    assert kinds.count("fire") == 1 and "red_box" in kinds and kinds.count("bottle") == 2
    assert {h.type for h in sc.hazards} == {
        "fire",
        "bottle",
        "plate",
        "misplaced_object",
        "misaligned_furniture",
    }
    assert any(o.lying for o in sc.objects if o.kind == "bottle")
    objs = sc.objects
    for i, a in enumerate(objs):
        for b in objs[i + 1 :]:
            assert math.dist(a.center_m, b.center_m) > a.radius_m + b.radius_m, (a.name, b.name)
    starts = [r.start_m for r in sc.robots]
    assert math.dist(*starts) > 1.0
    mis = [f for f in sc.furniture if f.expected_yaw_deg is not None]
    assert len(mis) == 1 and abs(mis[0].yaw_deg - mis[0].expected_yaw_deg) >= 15


def test_other_seeds_give_other_homes():
    assert generate(1).rooms != generate(2).rooms


def test_cli_round_trip(tmp_path):
    out = tmp_path / "home.toml"
    assert main(["--seed", "4", "--out", str(out)]) == 0
    assert load_scenario(out) == generate(4)


def test_generated_home_runs_in_the_sim():
    from services.sim.config import SimConfig
    from services.sim.engine import Simulation

    sc = generate(2)
    sim = Simulation(sc, [r.id for r in sc.robots], SimConfig(), seed=0, render=False)
    for _ in range(10):
        ts = sim.sense()
        sim.advance()
    assert set(ts.robots) == {"nao1", "nao2"}
    assert sim.collisions() == {"nao1": 0, "nao2": 0}  # starts are clear
