"""``nao-home mrclam-replay`` on real MR.CLAM data: a replay process, a secured router on
loopback and one real agent process per robot (``services.robot_agent --log-sensors``).

Needs the data set: $NAO_HOME_MRCLAM_DIR or ../shared/datasets/mrclam6 from the repo root.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from tests.support import require
from tests.support.procs import processes_mentioning, spawn, stop


def _dataset() -> Path:
    env = os.environ.get("NAO_HOME_MRCLAM_DIR")
    p = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared/datasets/mrclam6"
    require(p.is_dir(), f"MR.CLAM data set not found at {p} (set NAO_HOME_MRCLAM_DIR)")
    return p


def _replay(tmp_path: Path, *args: str, timeout_s: float = 240.0) -> dict:
    run = tmp_path / "run"
    proc = spawn(
        ["deploy.mrclam_replay", str(_dataset()), "--out", str(run), *args], tmp_path / "replay.log"
    )
    try:
        rc = proc.wait(timeout_s)  # the replay ends by itself after the log's last window
    finally:
        stop(proc)
    assert rc == 0, (tmp_path / "replay.log").read_text()[-3000:]
    assert not processes_mentioning(str(run))  # every agent it started has exited
    return json.loads((run / "metrics.json").read_text())


def test_two_replica_agents_over_zenoh_with_losses_on_a_slice(tmp_path):
    """The default method (replicas of the team filter): each agent gets the other's raw
    windows, lost ones again from its history queryable."""
    m = _replay(tmp_path, "--robots", "1-2", "--slice", "0", "45", "--drop", "0.3")
    run = tmp_path / "run"
    assert set(m["robots"]) == {"robot1", "robot2"}
    for rid, r in m["robots"].items():
        assert np.isfinite(r["ate_rmse_m"]) and r["ate_rmse_m"] < 1.0, (rid, r["ate_rmse_m"])
        assert 0 < r["team_bytes_per_s"] < 2000
        assert r["team_received"]["raw"] > 100  # the teammate's windows came over Zenoh
        assert r["team_received"]["replies"] > 0  # and lost ones from its queryable
        c = r["estimator_counts"]
        assert c["landmark"] > 20 and c["robot"] > 0  # sightings of each other were fused
        assert c["windows"] >= 2 * 175  # every window of both robots (45 s / 0.25 s)
        assert c["became_absent"] == 0
        assert (run / f"{rid}_est.tum").stat().st_size > 0
    # Both replicas fused the same data: the same map.
    a, b = (m["robots"][r]["estimator_counts"] for r in ("robot1", "robot2"))
    assert a["landmark"] == b["landmark"] and a["robot"] == b["robot"]
    assert (run / "recording.rrd").stat().st_size > 1000
    # The router's ACL lets each agent publish its own team keys only.
    router = json.loads((run / "secrets" / "router.json5").read_text())
    rules = {r["id"]: r for r in router["access_control"]["rules"]}
    mine = rules["agent-robot1:publish"]["key_exprs"]
    assert "home/robot/robot1/team/raw" in mine
    assert not any("robot2" in k for k in mine)


def test_two_ci_agents_over_zenoh_fuse_each_other_on_a_slice(tmp_path):
    m = _replay(tmp_path, "--robots", "1-2", "--slice", "0", "30", "--method", "ci")
    fused = 0
    for rid, r in m["robots"].items():
        assert np.isfinite(r["ate_rmse_m"]) and r["ate_rmse_m"] < 1.0, (rid, r["ate_rmse_m"])
        assert 0 < r["team_bytes_per_s"] < 2000
        assert r["team_received"]["estimate"] > 0  # the teammate's estimates came over Zenoh
        fused += r["estimator_counts"]["teammate_fused"] + r["estimator_counts"]["map_adopted"]
    assert fused > 0  # the robots used each other


def test_a_killed_agent_resumes_from_its_checkpoint(tmp_path):
    m = _replay(
        tmp_path,
        "--robots",
        "1-2",
        "--slice",
        "0",
        "40",
        "--kill",
        "2",
        "--kill-at",
        "15",
        "--kill-for",
        "10",
    )
    ev = {e["event"]: e for e in m["events"]}
    assert ev["killed"]["robot"] == "robot2" and ev["restarted"]["robot"] == "robot2"
    assert ev["restarted"]["resumed_tick"] >= 0  # from a checkpoint, not from scratch
    assert ev["restarted"]["windows_resent"] > 0
    r = m["robots"]["robot2"]
    assert r["resumed_from_s"] is not None
    assert np.isfinite(r["ate_rmse_m"]) and r["ate_rmse_m"] < 1.5
    t = np.loadtxt(tmp_path / "run" / "robot2_est.tum", ndmin=2)[:, 0]
    assert t[-1] - t[0] > 35.0  # the estimate reaches the end of the slice


@pytest.mark.slow  # the whole 15-minute log through five agent processes (~70-110 s)
@pytest.mark.parametrize("drop", ["0", "0.3"])
def test_whole_log_five_agents_consistent(tmp_path, drop):
    m = _replay(tmp_path, "--robots", "1-5", "--drop", drop, timeout_s=900.0)
    # Floors of the numbers in the closing note (Dataset 6, replicas: mean 0.142 m without
    # and 0.143 m with 30 % loss, the centralized filter's 0.143; NEES 1.7-2.9 inside).
    assert m["mean_ate_rmse_m"] < 0.155
    for rid, r in m["robots"].items():
        assert r["nees_inside_or_below"], (rid, r["nees_pos"], r["nees_pos_bounds_95"])
        assert r["team_bytes_per_s"] < 2000
