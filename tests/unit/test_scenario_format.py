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
