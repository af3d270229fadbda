"""Invalid configs and scenarios are refused before anything starts: exit code 2 and a
message that names the offending field (no traceback)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from shared.scenario import DEFAULT_SCENARIO
from tests.support.procs import REPO, child_env

pytestmark = pytest.mark.integration

CASES = [
    ("services.sim", "[sim]\ndt_s = -0.05\n", "dt_s"),
    ("services.sim", "[sim]\ncamera_every_ticks = 'often'\n", "camera_every_ticks"),
    ("services.hazard_registry", "[registry]\nmax_batch = 0\n", "max_batch"),
    ("services.viewer", "[viewer]\njpeg_quality = 101\n", "jpeg_quality"),
    ("services.robot_agent", "[agent]\npose_every_ticks = 0\n", "pose_every_ticks"),
    ("services.robot_agent", "[agent.estimator]\nadapt_step = 0.5\n", "adapt_step"),
    ("services.hazard_registry", "[registry]\nsqlite_synchronous = 'OFF'\n", "sqlite_synchronous"),
    ("services.web", "[web]\nhost = '0.0.0.0'\n", "host"),  # not loopback, no allow_remote
    ("services.web", "[web]\npose_push_hz = -1.0\n", "pose_push_hz"),
]


def _run(args: list[str], tmp_path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", *args],
        cwd=REPO,
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.parametrize("module,toml,field", CASES)
def test_invalid_config_is_refused_naming_the_field(tmp_path, module, toml, field):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(toml)
    extra = []
    if module == "services.robot_agent":
        plan = tmp_path / "plan.toml"
        from shared.scenario import load_scenario

        plan.write_text(load_scenario(DEFAULT_SCENARIO).plan("nao1").to_toml())
        extra = ["--robot-id", "nao1", "--plan", str(plan)]
    r = _run([module, "--config", str(cfg), "--connect", "tcp/127.0.0.1:9", *extra], tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert field in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]


def _bad_scenario(tmp_path, old: str, new: str):
    text = DEFAULT_SCENARIO.read_text()
    assert old in text, old
    path = tmp_path / "bad_scenario.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_invalid_scenario_is_refused_by_the_sim_and_the_supervisor(tmp_path):
    bad = tmp_path / "bad_scenario.toml"
    bad.write_text("name = 'x'\n[[robots]]\nid = 'bad/id'\n")
    for args in (
        ["services.sim", "--scenario", str(bad), "--connect", "tcp/127.0.0.1:9"],
        [
            "deploy.supervisor",
            "--scenario",
            str(bad),
            "--out",
            str(tmp_path / "run"),
            "--no-progress",
        ],
    ):
        r = _run(args, tmp_path)
        assert r.returncode == 2, (args[0], r.returncode, r.stderr[-2000:])
        assert "Traceback" not in r.stderr and "scenario" in r.stderr, r.stderr[-2000:]


def test_supervisor_refuses_more_robots_than_the_scenario_has(tmp_path):
    r = _run(
        ["deploy.supervisor", "--robots", "9", "--out", str(tmp_path / "run"), "--no-progress"],
        tmp_path,
    )
    assert r.returncode == 2 and "robots" in r.stderr, r.stderr[-2000:]


def test_bad_realism_row_is_refused_by_the_sim_and_the_supervisor(tmp_path):
    bad = tmp_path / "bad_realism.toml"
    text = DEFAULT_SCENARIO.read_text()
    bad.write_text(text + '\n[[realism]]\nparam = "sonar.echo_colour"\nvalue = 1.0\n')
    for args in (
        ["services.sim", "--scenario", str(bad), "--connect", "tcp/127.0.0.1:9"],
        [
            "deploy.supervisor",
            "--scenario",
            str(bad),
            "--out",
            str(tmp_path / "r"),
            "--no-progress",
        ],
    ):
        r = _run(args, tmp_path)
        assert r.returncode == 2, (args[0], r.returncode, r.stderr[-2000:])
        assert "realism[0].param" in r.stderr and "no such field" in r.stderr, r.stderr[-2000:]
        assert "Traceback" not in r.stderr
