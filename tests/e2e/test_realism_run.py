"""End to end: ``nao-home run --realism nao`` runs the real services (one robot, 20 sim s, no
viewer or web page) and the profile reaches both sides: the sim degraded frames and drew a
start error, the agent got a calibration file and a rough start (which it matched against the
plan, and under which its sonar waited for a consensus), and never the profile; its filter
stayed honest about the start."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tomllib

import pytest

from tests.support.procs import REPO, child_env, free_port

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def test_nao_profile_runs_end_to_end(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "deploy.cli", "run", "--realism", "nao", "--robots", "1"]
    cmd += ["--duration", "20", "--out", str(out), "--no-viewer", "--no-web", "--no-progress"]
    cmd += ["--router-endpoint", f"tcp/127.0.0.1:{free_port()}"]
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, start_new_session=True,
    )  # fmt: skip
    try:
        output, _ = proc.communicate(timeout=600)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, output[-3000:]
    stats = json.loads((out / "sim_stats.json").read_text())
    assert stats["realism"]["profile"] == "nao"
    assert stats["realism"]["degrade_ms"]["n"] > 0  # frames went through the camera chain
    assert stats["final_tick_published"]
    plan = tomllib.loads((out / "plan_nao1.toml").read_text())
    start = plan["robots"][0]
    assert start["start_rough"] is True and start["camera_k1"] != 0.0
    assert "realism" not in plan and "realism_profile" not in plan
    truth = (out / "truth_nao1.tum").read_text().split("\n")[0].split()
    assert (float(truth[1]), float(truth[2])) != tuple(start["start_m"])  # put down off it
    state = json.loads((out / "agent_nao1_state.json").read_text())
    assert state["estimator"]["frames"]["frames"] > 0
    # The rough start was matched against the plan (its accuracy: benchmarks/realism.py),
    # and its wide prior sent the sonar readings to the consensus pool. Whether the match
    # is accepted depends on what the robot saw (on this start it is refused as ambiguous
    # since the pool: the robot walks elsewhere): either way the filter must stay honest,
    # its pose NEES not above its 95 % interval.
    fix = json.loads((out / "agent_nao1_stats.json").read_text())["start_fix"]
    assert fix["attempts"] >= 1
    assert fix["fixed"] or fix["reason"], fix
    assert state["estimator"]["sonar"]["pooled"] > 0
    m = json.loads((out / "metrics.json").read_text())["robots"]["nao1"]
    assert m["nees_pose"] <= m["nees_pose_bounds_95"][1], m
    assert m["ate_rmse_m"] < 0.5, m  # within the rough start's prior (0.3 m std)
