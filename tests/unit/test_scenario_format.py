"""The scenario format: the default home loads; each kind of error names its field."""

import copy
import tomllib

import pytest

from shared.scenario import (
    DEFAULT_SCENARIO,
    ScenarioError,
    load_plan,
    load_scenario,
    parse_scenario,
    patrol_reach_problem,
)


@pytest.fixture(scope="module")
def raw():
    return tomllib.loads(DEFAULT_SCENARIO.read_text())


def test_default_home_loads_and_round_trips(raw):
    sc = load_scenario(DEFAULT_SCENARIO)
    assert [r.name for r in sc.rooms] == ["living", "kitchen"]
    assert {r.id for r in sc.robots} == {"nao1", "nao2"}
    assert {h.type for h in sc.hazards} >= {
        "fire",
        "bottle",
        "plate",
        "misplaced_object",
        "misaligned_furniture",
    }
    assert parse_scenario(tomllib.loads(sc.to_toml())) == sc


def test_plan_hides_truth(tmp_path):
    sc = load_scenario(DEFAULT_SCENARIO)
    plan = sc.plan("nao1")
    text = plan.to_toml()
    assert "hazards" not in text and "fire" not in text.replace("fire_", "")
    assert [r.id for r in plan.robots] == ["nao1"]
    table = next(f for f in plan.furniture if f.name == "coffee-table")
    assert table.yaw_deg == 0.0  # the plan's pose, not the actual misaligned one
    toy = next(o for o in plan.objects if o.name == "toy-1")
    assert toy.center_m == (0.75, 1.6)
    p = tmp_path / "plan.toml"
    p.write_text(text)
    assert load_plan(p) == plan


def _mutate(raw, fn):
    d = copy.deepcopy(raw)
    fn(d)
    return d


@pytest.mark.parametrize(
    "mutate, field, reason",
    [
        (lambda d: d.pop("rooms"), "rooms", "missing"),
        (lambda d: d.update(schema_version=9), "schema_version", "unsupported"),
        (lambda d: d["rooms"][0].update(bounds_m=[0, 0, -1, 5]), "rooms[0].bounds_m", "max > min"),
        (lambda d: d["robots"][0].update(start_m=[50.0, 1.0]), "robots[0].start_m", "inside room"),
        (lambda d: d["robots"][0].update(room="garage"), "robots[0].room", "unknown room"),
        (lambda d: d["robots"][0].update(id="nao/1"), "robots[0].id", "letters"),
        (lambda d: d["objects"][0].update(kind="dragon"), "objects[0].kind", "one of"),
        (
            lambda d: d["objects"][0].update(center_m=[2.2, 4.5]),
            "objects[0].center_m",
            "overlaps furniture",
        ),
        (lambda d: d["furniture"][0].update(size_m=[0, 1, 1]), "furniture[0].size_m", "within"),
        (lambda d: d["walls"][0].update(thickness_m="thin"), "walls[0].thickness_m", "number"),
        (lambda d: d["hazards"][0].update(source="nothing"), "hazards[0].source", "unknown"),
        (lambda d: d["hazards"][0].update(type="plate"), "hazards[0].type", "does not fit"),
        (lambda d: d["doors"][0].update(width_m=0.1), "doors[0].width_m", "NAO"),
        (lambda d: d["objects"].append(dict(d["objects"][0])), "objects[7]", "duplicate"),
        (lambda d: d.update(colour="red"), "colour", "unknown field"),
    ],
)
def test_bad_scenario_names_field_and_reason(raw, mutate, field, reason):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(_mutate(raw, mutate), "test.toml")
    assert err.value.field == field
    assert reason in err.value.reason


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("rooms = [[[")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)


def test_every_scenario_file_loads():
    from shared.scenario import REPO_ROOT

    files = sorted((REPO_ROOT / "scenarios").glob("*.toml")) + sorted(
        (REPO_ROOT / "tests").rglob("*.toml")
    )
    assert len(files) >= 5
    for f in files:
        if "schema_version" in f.read_text():
            load_scenario(f)


def test_l_shaped_room_is_the_union_of_its_rectangles():
    from shared.scenario import Room

    r = Room("bedroom-2", (0.0, 0.0, 4.0, 3.0), extra_bounds_m=[(0.0, 3.0, 2.0, 5.0)])
    assert r.rects == [(0.0, 0.0, 4.0, 3.0), (0.0, 3.0, 2.0, 5.0)]
    assert r.area_m2 == pytest.approx(16.0)
    assert r.contains(1.0, 4.0) and r.contains(3.0, 1.0) and not r.contains(3.0, 4.0)
    assert r.contains(1.0, 3.0, margin=0.5)  # across the join: no wall there
    assert not r.contains(2.2, 3.2, margin=0.3)  # 0.2 m from the inner corner
    assert r.box_m == (0.0, 0.0, 4.0, 5.0)
    assert r.room_kind == "bedroom"
    assert Room("hall", (0, 0, 1, 1)).room_kind == "hallway"
    assert Room("garage", (0, 0, 1, 1)).room_kind == "other"
    assert Room("x", (0, 0, 1, 1), kind="study").room_kind == "study"


def test_l_shaped_room_in_a_file(raw):
    d = copy.deepcopy(raw)
    # The kitchen grows an arm north of its rectangle: an L (new floor behind the outer wall
    # is fine for the format; walls are the file's business).
    d["rooms"][1]["extra_bounds_m"] = [[6.0, 5.0, 8.0, 7.0]]
    d["rooms"][1]["kind"] = "kitchen"
    sc = parse_scenario(d)
    assert sc.room_at(7.0, 6.0).name == "kitchen" and sc.room_at(9.0, 6.0) is None
    assert sc.home_bounds_m == (0.0, 0.0, 11.0, 7.0)
    assert sc.plan("nao1").home_bounds_m == (0.0, 0.0, 11.0, 7.0)
    assert sc.plan("nao1").room_at(7.0, 6.0).name == "kitchen"
    assert parse_scenario(tomllib.loads(sc.to_toml())) == sc
    assert "extra_bounds_m" not in load_scenario(DEFAULT_SCENARIO).to_toml()  # old files: as was


@pytest.mark.parametrize(
    "extra, reason",
    [
        ([[20.0, 20.0, 21.0, 21.0]], "share an edge"),
        ([[7.0, 1.0, 8.0, 2.0]], "overlaps"),
        ([[8.0, 5.0, 7.0, 6.0]], "max > min"),
    ],
)
def test_bad_l_shapes_are_refused(raw, extra, reason):
    d = copy.deepcopy(raw)
    d["rooms"][1]["extra_bounds_m"] = extra
    with pytest.raises(ScenarioError) as err:
        parse_scenario(d, "test.toml")
    assert err.value.field.startswith("rooms[1].extra_bounds_m[0]")
    assert reason in err.value.reason


def test_bad_room_kind_is_refused(raw):
    d = _mutate(raw, lambda d: d["rooms"][0].update(kind="garage"))
    with pytest.raises(ScenarioError) as err:
        parse_scenario(d, "test.toml")
    assert err.value.field == "rooms[0].kind"


def test_blocked_door_is_refused(raw):
    # A cabinet across the only door: the kitchen cannot be reached from the living room.
    cabinet = {
        "name": "blocker",
        "kind": "cabinet",
        "center_m": [6.0, 2.5],
        "size_m": [0.4, 1.3, 1.0],
    }
    d = _mutate(raw, lambda d: d["furniture"].append(cabinet))
    with pytest.raises(ScenarioError) as err:
        parse_scenario(d, "test.toml")
    assert err.value.field == "rooms[1]"
    assert "'kitchen' is not reachable through doors" in err.value.reason
    assert "door blocked" in err.value.reason


def test_door_narrowed_below_the_patrol_disc_is_loaded_but_not_patrollable(raw):
    # A cabinet in the south half of the 1 m door leaves 0.5 m: the body (0.40 m) passes,
    # the agent's planner (gaps of 0.64 m) does not; the generators redraw such a home.
    cabinet = {
        "name": "narrow",
        "kind": "cabinet",
        "center_m": [6.0, 2.25],
        "size_m": [0.3, 0.5, 1.0],
    }
    sc = parse_scenario(_mutate(raw, lambda d: d["furniture"].append(cabinet)), "test.toml")
    problem = patrol_reach_problem(sc)
    assert problem is not None and "'kitchen' is not reachable through doors" in problem
    assert "0.32 m" in problem
    assert patrol_reach_problem(parse_scenario(raw, "default.toml")) is None


def test_unreachable_hazard_is_refused(raw):
    # A plate boxed in by two cabinets in the living room's south-east corner.
    box = [
        {"name": "b1", "kind": "cabinet", "center_m": [4.7, 0.7], "size_m": [0.2, 1.3, 1.0]},
        {"name": "b2", "kind": "cabinet", "center_m": [5.4, 1.3], "size_m": [1.2, 0.2, 1.0]},
    ]
    plate = {"name": "boxed-plate", "kind": "plate", "center_m": [5.5, 0.5]}
    hazard = {"id": "h-boxed", "type": "plate", "position_m": [5.5, 0.5], "source": "boxed-plate"}

    def fn(d):
        d["furniture"] += box
        d["objects"].append(plate)
        d["hazards"].append(hazard)

    d = _mutate(raw, fn)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(d, "test.toml")
    assert err.value.field == f"hazards[{len(d['hazards']) - 1}].position_m"
    assert "cannot be reached" in err.value.reason
