"""The realism profile inside the Simulation: ideal changes nothing (bit for bit), nao puts
the robot down off its start, degrades the frames, lights rooms and reports head angles
with their errors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from services.sim.config import SimConfig
from services.sim.engine import Simulation
from services.sim.realism import LightingRealism, profile
from shared.messages import MotionCommand
from shared.scenario import DEFAULT_SCENARIO, load_scenario


def _frames(realism, ticks: int = 6):
    sc = load_scenario(DEFAULT_SCENARIO)
    rid = sc.robots[0].id
    sim = Simulation(sc, [rid], SimConfig(render_helpers=0), 4, realism=realism)
    out = []
    try:
        for k in range(ticks):
            rs = sim.sense().robots[rid]
            out.append(rs)
            sim.apply(rid, MotionCommand(rid, k, "Forwards", 0.15, 0.0, 0.4, 0.1, 0.3))
            sim.advance()
        return out, sim.realism_stats(), sim.truth_pose(rid), sc.robots[0]
    finally:
        sim.close()


def test_ideal_is_bit_for_bit_the_sim_without_a_profile_and_nao_is_not():
    base, _, _, start = _frames(None)
    ideal, _, _, _ = _frames(profile("ideal"))
    for a, b in zip(base, ideal, strict=True):
        assert a.truth == b.truth and a.odometry == b.odometry and a.sonar == b.sonar
        if a.camera is not None:
            assert np.array_equal(a.camera.image, b.camera.image)
            assert a.camera.head_pitch_rad == b.camera.head_pitch_rad
    nao_realism = replace(
        profile("nao"),
        lighting=LightingRealism(level_min=0.5, level_max=0.6, cct_min_k=2700, cct_max_k=3000),
    )
    nao, stats, _, _ = _frames(nao_realism)
    assert (nao[0].truth.x_m, nao[0].truth.y_m) != start.start_m  # put down off its start
    cams = [(a.camera, b.camera) for a, b in zip(base, nao, strict=True) if a.camera is not None]
    assert cams and all(b is not None for _, b in cams)
    for a, b in cams:
        assert not np.array_equal(a.image, b.image)
        assert a.head_pitch_rad != b.head_pitch_rad  # encoder and mount error
    assert stats["profile"] == "nao" and stats["degrade_ms"]["n"] == len(cams)
