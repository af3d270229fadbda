"""Realism profiles (services/sim/realism.py): the profiles themselves, scenario overrides
refused with the field and the reason, repainted surfaces, the calibration file, and the
supervisor's agent plan (what an agent may know of the profile)."""

from __future__ import annotations

import tomllib
from dataclasses import replace

import numpy as np
import pytest

from deploy.supervisor import agent_plan
from services.sim.realism import (
    PROFILES,
    Realism,
    calibration,
    for_scenario,
    plain_surfaces,
    profile,
    start_is_rough,
    with_params,
)
from shared.codec import DecodeError
from shared.scenario import (
    DEFAULT_SCENARIO,
    RealismParam,
    ScenarioError,
    load_scenario,
    parse_scenario,
)


def test_ideal_is_all_off_and_the_others_are_harder():
    ideal, nao, harsh = (profile(n) for n in ("ideal", "nao", "harsh"))
    assert ideal == Realism()
    assert not ideal.camera.active and not ideal.sonar.active and not ideal.odometry.active
    assert not start_is_rough(ideal)
    assert nao.camera.read_noise_dn < harsh.camera.read_noise_dn
    assert nao.surfaces.plain_frac < harsh.surfaces.plain_frac
    assert nao.start.xy_std_m < harsh.start.xy_std_m
    assert set(PROFILES) == {"ideal", "nao", "harsh"}
    with pytest.raises(DecodeError, match="unknown profile"):
        profile("extreme")


def test_overrides_replace_single_values_and_refuse_bad_ones_with_field_and_reason():
    r = with_params(profile("nao"), [("camera.read_noise_dn", 3), ("sonar.ghost_prob", 0.1)])
    assert r.camera.read_noise_dn == 3.0 and r.sonar.ghost_prob == 0.1
    assert r.camera.jpeg_quality == profile("nao").camera.jpeg_quality  # the rest as it was
    cases = [
        (("lens.k1", 0.1), "realism[0].param", "unknown group"),
        (("camera.k9", 0.1), "realism[0].param", "no such field"),
        (("camera.jpeg_quality", 50.5), "realism[0].value", "whole number"),
        (("sonar.crosstalk_prob", 1.5), "realism[0].value", "within"),
        (("camera.read_noise_dn", True), "realism[0].value", "finite number"),
    ]
    for param, field, reason in cases:
        with pytest.raises(DecodeError) as exc:
            with_params(Realism(), [param])
        assert exc.value.field == field and reason in exc.value.reason


def _scenario_dict() -> dict:
    return tomllib.loads(load_scenario(DEFAULT_SCENARIO).to_toml())


def test_scenario_table_chooses_and_overrides_the_profile():
    d = _scenario_dict()
    d["realism_profile"] = "nao"
    d["realism"] = [{"param": "odometry.stumbles_per_min", "value": 2}]
    sc = parse_scenario(d)
    assert for_scenario(sc, None).name == "nao"
    assert for_scenario(sc, None).odometry.stumbles_per_min == 2.0
    assert for_scenario(sc, "harsh").name == "harsh"  # the run's flag wins
    again = parse_scenario(tomllib.loads(sc.to_toml()))  # written and read back
    assert again.realism == sc.realism and again.realism_profile == "nao"
    assert for_scenario(load_scenario(DEFAULT_SCENARIO), None).name == "ideal"


def test_bad_scenario_realism_is_refused_with_the_field():
    d = _scenario_dict()
    d["realism"] = [{"param": "no_dot", "value": 1.0}]
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(d)
    assert exc.value.field == "realism[0].param"
    d["realism"] = [{"param": "camera.nothing", "value": 1.0}]
    with pytest.raises(ScenarioError) as exc:
        for_scenario(parse_scenario(d), None, "home.toml")
    assert exc.value.field == "realism[0].param" and "no such field" in str(exc.value)
    d["realism_profile"] = "brutal"
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(d)
    assert exc.value.field == "realism_profile"


def test_plain_surfaces_repaint_a_share_deterministically():
    sc = load_scenario(DEFAULT_SCENARIO)
    assert plain_surfaces(sc, 0.0, 1) is sc
    allp = plain_surfaces(sc, 1.0, 1)
    assert {r.floor_texture for r in allp.rooms} == {"plain"}
    assert {w.texture for w in allp.walls} == {"plain"}
    some = plain_surfaces(sc, 0.5, 1)
    assert some == plain_surfaces(sc, 0.5, 1)
    n = sum(w.texture == "plain" for w in some.walls) + sum(
        r.floor_texture == "plain" for r in some.rooms
    )
    assert 0 < n < len(sc.walls) + len(sc.rooms)


def test_agent_plan_carries_the_calibration_file_and_rough_start_never_the_values():
    sc = load_scenario(DEFAULT_SCENARIO)
    rid = sc.robots[0].id
    assert agent_plan(sc, rid, profile("ideal"), 1, 0) == sc.plan(rid)
    nao = profile("nao")
    start = agent_plan(sc, rid, nao, 1, 0).robots[0]
    assert start.start_rough and start.start_m == sc.robots[0].start_m
    k1, _ = calibration(nao, 1, 0)
    assert start.camera_k1 == k1 and k1 != nao.camera.distortion_k1  # with its error
    assert abs(k1 - nao.camera.distortion_k1) < 5 * nao.camera.calib_k1_std
    text = agent_plan(sc, rid, nao, 1, 0).to_toml()
    assert "read_noise" not in text and "realism" not in text
    assert calibration(replace(nao, camera=replace(nao.camera, distortion_k1=0.0)), 1, 0) == (
        0.0,
        0.0,
    )


def test_scenario_refuses_bad_calibration():
    d = _scenario_dict()
    d["robots"][0]["camera_k1"] = 2.0
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(d)
    assert exc.value.field == "robots[0].camera_k1"
    with pytest.raises(DecodeError):
        RealismParam("camera.read_noise_dn", float("nan"))


def test_room_lights_are_drawn_per_room_within_the_profile():
    from services.sim.realism import LightingRealism, cct_rgb, room_lights

    warm, day = cct_rgb(2700.0), cct_rgb(6500.0)
    assert np.allclose(day, 1.0) and warm[2] < 0.5 * warm[0]
    sc = load_scenario(DEFAULT_SCENARIO)
    lr = LightingRealism(level_min=0.5, level_max=0.8, cct_min_k=2700.0, cct_max_k=4000.0)
    lights = room_lights(lr, sc.rooms, 3)
    assert set(lights) == {r.name for r in sc.rooms}
    again = room_lights(lr, sc.rooms, 3)
    assert all(np.array_equal(lights[k], again[k]) for k in lights)
    for rgb in lights.values():
        assert 0.5 <= rgb[0] <= 0.8 and rgb[2] < rgb[1] < rgb[0]
    assert not LightingRealism().active and lr.active
    with pytest.raises(DecodeError):
        LightingRealism(level_min=0.9, level_max=0.5)
