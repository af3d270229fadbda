"""benchmarks/sim_inproc.py: the sim and agent services' own code in one process on an
in-memory bus answer every tick, charge CPU to each component and give the same digest of
truth and commands in two runs."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from benchmarks import sim_inproc


def test_inproc_loop_is_deterministic_and_measures_each_component(tmp_path):
    a = sim_inproc.run(1, (160, 120), 1.0, sim_inproc.BIG_HOME, seed=3, out_dir=tmp_path / "a")
    b = sim_inproc.run(1, (160, 120), 1.0, sim_inproc.BIG_HOME, seed=3)
    assert a["digest"] == b["digest"]
    assert a["camera_frames"] == {"nao1": 11}  # ticks 0, 2, ..., 20 (the final tick too)
    assert set(a["cpu_ms_per_sim_s"]) == {"sim", "agent:nao1"}
    assert all(v > 0 for v in a["cpu_ms_per_sim_s"].values())
    assert (tmp_path / "a" / "nao1" / "nao1_est.tum").read_text().count("\n") >= 5
