"""The README's Speed figures have a floor: the speed benchmark (benchmarks/sim_speed.py, the
whole system through the supervisor) runs 2 robots at 160x120 for 10 sim seconds, and the
real-time factor must not fall far below the README's (4.51x at ``ref ms`` 22-24), scaled
by this machine's own reference time; the agents' CPU per sim second must not grow far
above the README's (about 140 ms)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.support.procs import REPO, child_env

README_RTF_2_ROBOTS_160 = 4.51  # README, Speed: 2 robots at 160x120
README_REF_MS = 23.0  # the ref ms of the machine that gave it (22-24)
README_AGENT_CPU_MS = 140.0  # README: agents 133-147 CPU ms per sim second
# "Well below": machines of this kind differ 2-3x, so a third of the scaled figure is
# the floor and three times the CPU the ceiling.
FLOOR_FRACTION = 1 / 3
CPU_CEILING_FACTOR = 3.0


@pytest.mark.e2e
@pytest.mark.slow
def test_two_robots_keep_the_readme_speed(tmp_path):
    if os.getloadavg()[0] > 1.5 * (os.cpu_count() or 2):
        pytest.skip("the machine is busy with other work: a speed figure would mean nothing")
    out = tmp_path / "speed.json"
    cmd = [sys.executable, "benchmarks/sim_speed.py", "--robots", "2"]
    cmd += ["--resolution", "160x120", "--duration", "10", "--json", str(out)]
    proc = subprocess.run(
        cmd, cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    assert doc["failed"] == [], doc["failed"]
    (rec,) = [r for r in doc["records"] if r["mode"] == "lockstep"]
    ref_ms = rec["machine_ref_ms_before"]
    floor = README_RTF_2_ROBOTS_160 * (README_REF_MS / ref_ms) * FLOOR_FRACTION
    assert rec["rtf"] >= floor, (rec["rtf"], floor, ref_ms)
    agents = [v for k, v in rec["cpu_ms_per_sim_s"].items() if k.startswith("robot_agent")]
    assert len(agents) == 2
    assert max(agents) <= README_AGENT_CPU_MS * CPU_CEILING_FACTOR * ref_ms / README_REF_MS
    assert rec["lockstep_timeouts"] == 0
