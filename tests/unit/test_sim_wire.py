"""The sim's fast paths: its messages encode (msgspec) to the JSON the json module wrote, the
vectorised control and batched IMU keep the run deterministic, tick jitter statistics, and the
eight-start scenario builds and senses every robot."""

from __future__ import annotations

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from services.sim.config import SimConfig
from services.sim.engine import Simulation
from services.sim.output import jitter_ms
from shared.messages import ClockTick, MotionCommand, TruthObject, TruthObjects
from shared.scenario import REPO_ROOT, load_scenario

BIG_HOME = REPO_ROOT / "scenarios" / "big_home.toml"


def _drive(sim: Simulation, ticks: int) -> list:
    out = []
    for k in range(ticks):
        out.append(sim.sense())
        for i, rid in enumerate(sim.ids):
            sim.apply(
                rid,
                MotionCommand(
                    rid,
                    k,
                    "Forwards",
                    vx_mps=0.15 - 0.01 * i,
                    wz_radps=0.5 if (k // 10 + i) % 2 else -0.3,
                    head_pitch_rad=0.2,
                ),
            )
        sim.advance()
    return out


def _same_as_json_module(m) -> None:
    """msgspec's bytes parse to what ``json.dumps`` wrote before (keys in the same order,
    floats of the same value) and decode back to an equal message, every float exact."""
    raw = m.encode()
    ref = json.dumps(m.to_json_dict(), separators=(",", ":"), allow_nan=False)
    assert list(json.loads(raw).items()) == list(json.loads(ref).items())
    back = type(m).decode(raw)
    assert back == m and back.encode() == raw


def test_sim_messages_encode_like_the_json_module_and_round_trip():
    sim = Simulation(load_scenario(BIG_HOME), ["nao1", "nao2"], SimConfig(), seed=4, render=False)
    for ts in _drive(sim, 6):
        for rs in ts.robots.values():
            msgs = [rs.imu, rs.odometry, rs.truth] + ([rs.sonar] if rs.sonar else [])
            for m in msgs:
                _same_as_json_module(m)
    _same_as_json_module(
        ClockTick(3, 0.15, 0.05, "lockstep", ["nao1"], ["imu", "odometry"], final=True)
    )
    _same_as_json_module(TruthObjects(2, 0.1, [TruthObject("sofa", "sofa", 1.0, 2.0, 0.5)]))


def test_eight_robots_sense_move_and_repeat_bit_for_bit():
    sc = load_scenario(BIG_HOME)
    assert len(sc.robots) == 8 and len({r.id for r in sc.robots}) == 8
    ids = [r.id for r in sc.robots]

    def run():
        sim = Simulation(sc, ids, SimConfig(), seed=9, render=False)
        seq = _drive(sim, 30)
        return sim, [
            [
                (rs.truth.x_m, rs.truth.y_m, rs.truth.theta_rad, rs.imu.gyro_radps, rs.odometry.x_m)
                for rs in ts.robots.values()
            ]
            for ts in seq
        ]

    sim, a = run()
    _, b = run()
    assert a == b
    assert set(sim.ids) == set(ids) and all(len(r) == 8 for r in a)
    for rid, r in zip(ids, sc.robots, strict=True):  # every robot walked from its start
        x, y, _ = sim.truth_pose(rid)
        assert np.hypot(x - r.start_m[0], y - r.start_m[1]) > 0.05, rid
    assert sum(sim.collisions().values()) == 0  # the starts are clear of each other


def test_vectorised_gait_shows_in_the_imu_only_when_walking():
    sim = Simulation(load_scenario(BIG_HOME), ["nao1", "nao2"], SimConfig(), seed=1, render=False)
    for k in range(20):
        sim.sense()
        sim.apply("nao1", MotionCommand("nao1", k, "Forwards", vx_mps=0.2))
        sim.apply("nao2", MotionCommand("nao2", k, "Stand"))
        sim.advance()
    gyro = {rid: np.array(rs.imu.gyro_radps) for rid, rs in sim.sense().robots.items()}
    assert sim.state["nao2"].cur_v.tolist() == [0.0, 0.0, 0.0]
    assert sim.state["nao1"].cur_v[0] == pytest.approx(0.2)
    # The walker sways (roll rate); the standing robot only has noise and bias.
    assert (
        np.abs(gyro["nao1"][:, 0]).max()
        > 3 * np.abs(gyro["nao2"][:, 0] - gyro["nao2"][:, 0].mean()).max()
    )


def test_render_quality_keeps_round_things_round_enough():
    sim = Simulation(load_scenario(BIG_HOME), ["nao1"], SimConfig(), seed=1, render=False)
    q = sim.model.vis.quality
    assert q.numslices >= 12 and q.numstacks >= 6 and q.offsamples == 0


def test_jitter_statistics():
    errs = [0.1] * 97 + [2.0, 8.0, 30.0]
    j = jitter_ms(errs)
    assert j["n"] == 100 and j["p50"] == pytest.approx(0.1) and j["max"] == 30.0
    assert 2.0 < j["p99"] < 30.0 and j["late"] == 2
    assert jitter_ms([])["n"] == 0


def test_view_culling_leaves_images_unchanged():
    sc = load_scenario(BIG_HOME)
    sim = Simulation(sc, [r.id for r in sc.robots], SimConfig(width_px=160, height_px=120), seed=1)
    rng = np.random.default_rng(5)
    culled = []
    try:
        for r in sc.robots:
            sim.place(
                r.id,
                *r.start_m,
                rng.uniform(-np.pi, np.pi),
                rng.uniform(-1.0, 1.0),
                rng.uniform(-0.3, 0.5),
            )
            sim.begin_sense()
            culled.append(len(sim.outside_view(sim.world.robots[r.id].camera)))
            img = sim.render(r.id)
            sim.outside_view = lambda cam: np.zeros(0, dtype=int)  # draw everything
            full = sim.render(r.id)
            del sim.outside_view
            assert np.array_equal(img, full), f"culling changed {r.id}'s image"
    finally:
        sim.close()
    assert np.mean(culled) > 10  # it does leave geoms out
    assert sim.model.geom_group.max() < 5  # every geom got its group back
