"""Generated apartments (services/sim/apartment.py): valid for 3-10 rooms, L-shapes and a
hallway where planned, furniture by room kind, K robot starts, deterministic, runnable."""

from __future__ import annotations

import hashlib
import math
import os
import tomllib

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from services.sim import apartment
from services.sim.generator import main
from shared.scenario import REPO_ROOT, load_scenario, parse_scenario, patrol_reach_problem

CASES = [(rooms, seed) for rooms in range(3, 11) for seed in (0, 1)]


def _robots(rooms: int, seed: int) -> int:
    return 1 + (rooms + 3 * seed) % 8


@pytest.fixture(scope="module")
def homes():
    return {(r, s): apartment.generate(s, r, _robots(r, s)) for r, s in CASES}


@pytest.mark.parametrize("rooms, seed", CASES)
def test_apartments_load_validate_and_fit(homes, rooms, seed):
    sc = homes[(rooms, seed)]
    k = _robots(rooms, seed)
    assert parse_scenario(tomllib.loads(sc.to_toml())) == sc  # the loader's validation again
    assert patrol_reach_problem(sc) is None  # and every room is open to the agent's planner
    assert len(sc.rooms) == rooms
    kinds = [r.room_kind for r in sc.rooms]
    assert ("hallway" in kinds) == (rooms >= apartment.HALLWAY_FROM_ROOMS)
    assert "living" in kinds and "kitchen" in kinds
    x0, y0, x1, y1 = sc.home_bounds_m
    assert x1 - x0 <= 14.0 + 1e-6 and y1 - y0 <= 12.0 + 1e-6
    for r in sc.rooms:
        if r.room_kind != "hallway":
            bx0, by0, bx1, by1 = r.bounds_m  # an L's main rectangle; its arm is >= 1.4 m
            assert 2.5 <= bx1 - bx0 <= 6.0 + 1e-6 and 2.5 <= by1 - by0 <= 6.0 + 1e-6, r
            for ax0, ay0, ax1, ay1 in r.extra_bounds_m:
                assert min(ax1 - ax0, ay1 - ay0) >= 1.4 - 1e-6, r
    assert all(0.9 - 1e-6 <= d.width_m <= 1.1 + 1e-6 for d in sc.doors)
    assert len(sc.doors) >= rooms - 1
    # Furniture by room kind.
    for f in sc.furniture:
        room = sc.room_at(*f.plan_center_m)
        assert room is not None and f.name.startswith(room.name + "-"), f.name
        allowed = {s[1] for s in apartment.FURNITURE_BY_KIND[room.room_kind]}
        assert f.kind in allowed, (f.name, room.room_kind)
    for r in sc.rooms:
        if r.room_kind == "bedroom":
            assert {"bed"} <= {f.kind for f in sc.furniture if f.name.startswith(r.name + "-")}
    # Hazards of every class, counts growing with the home.
    assert {h.type for h in sc.hazards} == {
        "fire",
        "bottle",
        "plate",
        "misplaced_object",
        "misaligned_furniture",
    }
    objs = [o.kind for o in sc.objects]
    assert objs.count("bottle") == objs.count("plate") == max(2, round(rooms / 3))
    assert "red_box" in objs and "book" in objs
    # lying or standing is drawn per bottle by the catalogue (issue #19), not fixed per home
    # Robots: K starts, >= 1 m apart.
    assert [r.id for r in sc.robots] == [f"nao{i + 1}" for i in range(k)]
    for i, a in enumerate(sc.robots):
        for b in sc.robots[i + 1 :]:
            assert math.dist(a.start_m, b.start_m) > 1.0


def test_l_shapes_and_hazards_in_many_rooms(homes):
    assert sum(1 for sc in homes.values() for r in sc.rooms if r.extra_bounds_m) >= 4
    rooms_with_hazards = {
        (key, sc.room_at(*h.position_m).name) for key, sc in homes.items() for h in sc.hazards
    }
    assert len(rooms_with_hazards) >= 3 * len(homes)  # hazards spread over rooms


def test_robots_from_one_to_eight():
    for k in range(1, 9):
        sc = apartment.generate(3, 6, k)
        assert len(sc.robots) == k


def test_same_seed_same_file_other_args_other_home(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    args = ["--seed", "3", "--rooms", "6", "--robots", "2"]
    assert main([*args, "--out", str(a)]) == 0
    assert main([*args, "--out", str(b)]) == 0
    assert a.read_text() == b.read_text()
    assert load_scenario(a) == apartment.generate(3, 6, 2)
    assert apartment.generate(3, 6, 2) != apartment.generate(4, 6, 2)
    assert apartment.generate(3, 6, 2).rooms != apartment.generate(3, 7, 2).rooms


# sha256 of `python -m services.sim.generator --seed N --out F` since issue #19 (the
# appearance catalogue, clutter, fire look-alikes, any-kind misalignment: changed on purpose).
TWO_ROOM_SHA = {
    1: "ce096b737ffce96384d95c8e2bea9e23d742a78b2faa66a4320437ffb7c01ef9",
    2: "ade860da3b28d1cd8b6989ba2db2b6074d2c5f1b1bd88a034816d825ba9a106c",
    3: "840c5f4c273fcc1b3b73212a998fa4cc82c4a46cb8a467b6f6900fd942cb1fe1",
    4: "dd9cd35c9a12714d14217569401b866d4e42455f5d3ea2c89ba926cde6550ebb",
    5: "1782e67d152e0faaf7c0dba5df20a4c6d7ff34fa2d5b0d768592528f8ffe61c4",
}


@pytest.mark.parametrize("seed", sorted(TWO_ROOM_SHA))
def test_two_room_generator_unchanged(tmp_path, seed):
    out = tmp_path / "home.toml"
    assert main(["--seed", str(seed), "--out", str(out)]) == 0
    assert hashlib.sha256(out.read_bytes()).hexdigest() == TWO_ROOM_SHA[seed]


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="rooms"):
        apartment.generate(0, 11, 2)
    with pytest.raises(SystemExit):
        main(["--seed", "0", "--rooms", "1", "--robots", "3", "--out", "/dev/null"])


def test_apartment_builds_in_the_sim_and_renders():
    from services.sim.config import SimConfig
    from services.sim.engine import Simulation

    sc = load_scenario(REPO_ROOT / "scenarios" / "apartment_6rooms.toml")
    lshaped = [r for r in sc.rooms if r.extra_bounds_m]
    ids = [r.id for r in sc.robots]
    sim = Simulation(sc, ids, SimConfig(width_px=160, height_px=120, render_helpers=0), seed=0)
    import mujoco

    m = sim.world.model
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(m.ngeom)}
    for r in sc.rooms:
        assert f"floor/{r.name}" in names
    for r in lshaped:
        assert f"floor/{r.name}/1" in names
    for _ in range(3):
        sim.sense()
        sim.advance()
    img = sim.render(ids[0])
    assert img.shape == (120, 160, 3) and img.std() > 5  # a textured view, not a blank frame
    assert sim.collisions() == dict.fromkeys(ids, 0)


def test_a_piece_that_fits_its_wall_exactly_does_not_crash_the_generator():
    # Seed 23 with 4 rooms drew a wall piece whose free span rounded below zero.
    sc = apartment.generate(23, 4, 2)
    assert len(sc.rooms) == 4 and patrol_reach_problem(sc) is None
