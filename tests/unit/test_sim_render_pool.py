"""Render helpers (services.sim.render_pool): the frames they render are the sim's own pixels,
robot by robot, and a helper that dies costs no frame (the sim renders its robots itself)."""

from __future__ import annotations

import hashlib
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from services.sim.config import SimConfig
from services.sim.engine import Simulation
from shared.messages import MotionCommand
from shared.scenario import DEFAULT_SCENARIO, load_scenario


def _frames(robots: int, helpers: int, ticks: int = 10, kill_at: int | None = None):
    """Per-robot frame hashes over a short walk; optionally kill the helpers at a tick."""
    sc = load_scenario(DEFAULT_SCENARIO)
    ids = [r.id for r in sc.robots[:robots]]
    cfg = SimConfig(width_px=160, height_px=120, render_helpers=helpers)
    sim = Simulation(sc, ids, cfg, seed=2)
    out: dict[str, list[str]] = {rid: [] for rid in ids}
    try:
        for k in range(ticks):
            if k == kill_at:
                for h in sim.render_pool._helpers:
                    h.proc.kill()
                    h.proc.join(5)
            for rid, rs in sim.sense().robots.items():
                if rs.camera is not None:
                    out[rid].append(hashlib.sha256(rs.camera.image.tobytes()).hexdigest())
            for i, rid in enumerate(ids):
                sim.apply(rid, MotionCommand(rid, k, "Forwards", vx_mps=0.15, wz_radps=0.3 * i))
            sim.advance()
        return out, sim.render_pool
    finally:
        sim.close()


def test_helpers_render_the_sims_pixels():
    own, _ = _frames(2, helpers=0)
    helped, pool = _frames(2, helpers=1)
    assert pool is not None and pool.dropped == 0
    assert helped == own
    assert all(len(v) == 5 for v in own.values())
    assert own["nao1"] != own["nao2"]  # two views, not one image twice


def test_a_dead_helper_costs_no_frame():
    own, _ = _frames(2, helpers=0)
    sc = load_scenario(DEFAULT_SCENARIO)
    sim = Simulation(sc, ["nao1", "nao2"], SimConfig(width_px=160, height_px=120), seed=2)
    try:
        pool = sim.render_pool
        assert pool is not None and pool.local == ["nao1"] and pool.owns("nao2")
    finally:
        sim.close()
    killed, pool = _frames(2, helpers=1, kill_at=4)
    assert pool.dropped == 1 and not pool.owns("nao2")
    assert killed == own  # frames of tick 4 on come from the sim's own renderer


def test_no_helper_for_a_single_robot_or_without_rendering():
    sc = load_scenario(DEFAULT_SCENARIO)
    for ids, render in ((["nao1"], True), (["nao1", "nao2"], False)):
        sim = Simulation(sc, ids, SimConfig(render_helpers=2), seed=0, render=render)
        try:
            assert sim.render_pool is None
        finally:
            sim.close()
