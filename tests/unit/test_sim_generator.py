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
    # Issue #19: the four fire look-alikes and two pieces of clutter in every home.
    for k in ("rug", "lampshade", "sweater", "poster"):
        assert kinds.count(k) == 1, k
    assert sum(kinds.count(k) for k in ("shoe", "bag", "cushion")) == 2
    objs = sc.objects
    for i, a in enumerate(objs):
        for b in objs[i + 1 :]:
            assert math.dist(a.center_m, b.center_m) > a.radius_m + b.radius_m, (a.name, b.name)
    starts = [r.start_m for r in sc.robots]
    assert math.dist(*starts) > 1.0
    mis = [f for f in sc.furniture if f.expected_yaw_deg is not None]
    assert len(mis) == 1
    turn = abs(mis[0].yaw_deg - mis[0].expected_yaw_deg)
    shift = math.dist(mis[0].center_m, mis[0].expected_center_m)
    assert turn >= 5 or shift >= 0.1, (turn, shift)  # shifted, turned or both


def test_catalogue_and_misalignment_vary_over_seeds():
    homes = [generate(s) for s in range(5, 17)]
    bottles = [o for sc in homes for o in sc.objects if o.kind == "bottle"]
    assert {o.variant for o in bottles} == {"green", "brown", "clear", "blue"}
    assert {o.lying for o in bottles} == {True, False}
    assert len({o.scale for o in bottles}) > 5
    plates = [o for sc in homes for o in sc.objects if o.kind == "plate"]
    assert {o.variant for o in plates} == {"plate", "bowl"}
    assert {o.pattern for o in plates} == {"plain", "rim", "centre"}
    assert len({o.rgb for o in plates}) >= 4
    fires = {o.variant for sc in homes for o in sc.objects if o.kind == "fire"}
    assert fires == {"embers", "small", "blaze"}
    moved = [f for sc in homes for f in sc.furniture if f.expected_yaw_deg is not None]
    assert len({f.kind for f in moved}) >= 3  # not only tables
    modes = set()
    for f in moved:
        turned = abs(f.yaw_deg - f.expected_yaw_deg) > 1e-6
        shifted = math.dist(f.center_m, f.expected_center_m) > 1e-6
        modes.add((turned, shifted))
    assert modes == {(True, False), (False, True), (True, True)}
    # a misplaced toy's place: anywhere, also in another room
    toys = [(sc, o) for sc in homes for o in sc.objects if o.expected_center_m is not None]
    assert any(
        sc.room_at(*o.center_m) != sc.room_at(*o.expected_center_m) for sc, o in toys
    ) and all(math.dist(o.center_m, o.expected_center_m) >= 0.8 for _, o in toys)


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
