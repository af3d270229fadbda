"""``nao-home run --duration 0`` runs until stopped: SIGINT to the supervisor stops every
service cleanly (sim first, the registry and the recording last) and the run's outputs are
all written, the run counted complete. As a long run would, it cuts its recording into
segments (every 10 sim-s here) that each end whole, and rotates the services' logs (at
2 KB here) at line ends."""

from __future__ import annotations

import os
import signal

import pytest
import rerun.chunk as rrc
import rerun_bindings

from tests.e2e.test_faults_run import run_factory  # noqa: F401

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def test_duration_zero_runs_until_sigint_and_stops_cleanly(run_factory):  # noqa: F811
    run = run_factory(
        "--duration", "0", "--recording-segment-s", "10", "--log-max-mb", "0.002", viewer=True
    )
    run.wait_sim_past(22.0)
    os.killpg(run.proc.pid, signal.SIGINT)
    assert run.finish() == 0, run.output()[-3000:]
    sim = run.json("sim_stats.json")
    assert sim["sim_time_s"] >= 22.0
    metrics = run.json("metrics.json")
    assert metrics["run"]["complete"] is True
    assert not any(metrics["run"]["restarts"].values())
    reg = run.json("registry_stats.json")
    assert reg["rejected"] == 0
    for rid in ("nao1", "nao2"):
        assert run.json(f"agent_{rid}_stats.json")["sensor_wait_timeouts"] >= 0
    assert (run.out / "hazards.json").is_file() and (run.out / "status.json").is_file()

    # two finished segments and the current file, each with its footer, one recording
    rrds = [run.out / f"recording.seg-{i:04d}.rrd" for i in (0, 1)] + [run.out / "recording.rrd"]
    ids = set()
    for f in rrds:
        assert rerun_bindings.check_for_rrd_footer(str(f)), f.name
        ids |= {r.recording_id for r in rrc.RrdReader(f).recordings()}
    assert len(ids) == 1
    # logs rotated past 2 KB, cut at line ends, within the size
    rotated = sorted((run.out / "logs").glob("*.log.1"))
    assert rotated, sorted(p.name for p in (run.out / "logs").iterdir())
    for f in rotated:
        data = f.read_bytes()
        assert data.endswith(b"\n") and len(data) <= 2_000, f.name
