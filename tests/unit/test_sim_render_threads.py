"""SimConfig.render_threads: llvmpipe's rasterizer threads change the cost of a camera image,
never its pixels (lockstep determinism and every perception result depend on that), and the
sim only sets LP_NUM_THREADS when the environment has not."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from services.sim.config import SimConfig
from shared.codec import DecodeError

REPO = Path(__file__).resolve().parents[2]

# A child process per thread count: llvmpipe reads LP_NUM_THREADS once per process.
_CHILD = """
import hashlib, os, sys
from services.sim.config import SimConfig
from services.sim.engine import Simulation
from shared.messages import MotionCommand
from shared.scenario import DEFAULT_SCENARIO, load_scenario

threads = int(sys.argv[1])
sc = load_scenario(DEFAULT_SCENARIO)
sim = Simulation(sc, ["nao1", "nao2"], SimConfig(render_threads=threads), seed=1)
h = hashlib.sha256()
for k in range(12):
    for rs in sim.sense().robots.values():
        if rs.camera is not None:
            h.update(rs.camera.image.tobytes())
    for rid in sim.ids:
        sim.apply(rid, MotionCommand(rid, k, "Forwards", vx_mps=0.15, wz_radps=0.5))
    sim.advance()
sim.close()
print(os.environ.get("LP_NUM_THREADS"), h.hexdigest())
"""


def _render_digest(threads: int, env_value: str | None = None) -> tuple[str, str]:
    env = dict(os.environ, PYTHONPATH=str(REPO), MUJOCO_GL="egl")
    env.pop("LP_NUM_THREADS", None)
    if env_value is not None:
        env["LP_NUM_THREADS"] = env_value
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(threads)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    lp, digest = out.stdout.split()
    return lp, digest


def test_rasterizer_threads_change_no_pixel():
    lp0, in_thread = _render_digest(0)
    lp2, two_threads = _render_digest(2)
    assert (lp0, lp2) == ("0", "2")
    assert in_thread == two_threads
    assert hashlib.sha256(b"").hexdigest() != in_thread  # frames were rendered and hashed


def test_the_environment_wins_and_minus_one_leaves_mesa_alone():
    assert _render_digest(0, env_value="1")[0] == "1"
    assert _render_digest(-1)[0] == "None"


def test_render_threads_below_minus_one_is_refused():
    with pytest.raises(DecodeError, match="render_threads"):
        SimConfig(render_threads=-2)
