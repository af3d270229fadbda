"""Fault injection on a real supervised run (short: 30 sim seconds each).

The faults: SIGKILL an agent (restarted, resumes from its checkpoint), SIGKILL the hazard
registry (restarted from SQLite; no hazard and no alert lost), SIGSTOP an agent (the sim's
lockstep times out and goes on, the supervisor reports it frozen; SIGCONT later), and
SIGKILL the router when it runs as its own process (restarted; every service reconnects).
Each run must still complete. The fault is injected once status.json shows the sim past a
given sim time; every wait is on a condition with a deadline.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from shared import keys
from tests.support.procs import REPO, child_env, free_port, processes_mentioning

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

DURATION_S = 30
WALL_LIMIT_S = 900  # the machine is shared: sim time may run far slower than wall time


class SupervisedRun:
    """``python -m deploy.supervisor`` in its own process group, and its status.json."""

    def __init__(self, out: Path, *extra: str, viewer: bool = False):
        self.out = out
        self.port = free_port()
        cmd = [
            sys.executable,
            "-m",
            "deploy.supervisor",
            "--duration",
            str(DURATION_S),
            "--robots",
            "2",
            "--out",
            str(out),
            "--router-endpoint",
            f"tcp/127.0.0.1:{self.port}",
            "--no-progress",
            *([] if viewer else ["--no-viewer"]),
            *extra,
        ]
        self.log = open(out.parent / f"{out.name}.out", "w")  # noqa: SIM115 - closed in finish
        self.proc = subprocess.Popen(
            cmd,
            cwd=REPO,
            env=child_env(),
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def status(self) -> dict:
        try:
            return json.loads((self.out / "status.json").read_text())
        except (OSError, ValueError):
            return {}

    def wait_status(self, pred, what: str, timeout_s: float = WALL_LIMIT_S) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self.status()
            if st and pred(st):
                return st
            if self.proc.poll() is not None:
                pytest.fail(
                    f"supervisor exited ({self.proc.returncode}) before: {what}\n"
                    + self.output()[-3000:]
                )
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(0.2)
        pytest.fail(f"timed out waiting for: {what}; status {self.status()}")

    def wait_sim_past(self, t_s: float) -> dict:
        return self.wait_status(
            lambda st: (
                st.get("sim_t_s", 0) >= t_s
                and all(s["state"] == "ok" for s in st["services"].values())
            ),
            f"sim past {t_s} s with every service ok",
        )

    def pid(self, name: str) -> int:
        return self.status()["services"][name]["pid"]

    def signal(self, name: str, sig: int) -> int:
        pid = self.pid(name)
        os.killpg(pid, sig)
        return pid

    def finish(self) -> int:
        try:
            self.proc.wait(WALL_LIMIT_S)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(60)
        self.log.close()
        return self.proc.returncode

    def output(self) -> str:
        self.log.flush()
        return (self.out.parent / f"{self.out.name}.out").read_text()

    def read(self, name: str) -> str:
        return (self.out / name).read_text()

    def json(self, name: str):
        return json.loads(self.read(name))


@pytest.fixture
def run_factory(tmp_path):
    runs: list[SupervisedRun] = []

    def make(*extra: str, viewer: bool = False) -> SupervisedRun:
        r = SupervisedRun(tmp_path / f"run{len(runs)}", *extra, viewer=viewer)
        runs.append(r)
        return r

    yield make
    for r in runs:
        if r.proc.poll() is None:
            os.killpg(r.proc.pid, signal.SIGTERM)
            r.proc.wait(60)
        assert processes_mentioning(str(r.out)) == [], "a process of the run was left running"


def _complete(run: SupervisedRun) -> dict:
    rc = run.finish()
    assert rc == 0, run.output()[-4000:]
    m = run.json("metrics.json")
    assert m["run"]["complete"], m["run"]
    sim = run.json("sim_stats.json")
    assert sim["sim_time_s"] == pytest.approx(DURATION_S)
    return m


def test_sigkill_agent_is_restarted_and_resumes_from_its_checkpoint(run_factory):
    run = run_factory()
    run.wait_sim_past(8.0)
    assert (run.out / "agent_nao1_state.json").is_file()  # checkpoints are being written
    killed = run.signal("agent-nao1", signal.SIGKILL)
    st = run.wait_status(
        lambda st: (
            st["services"]["agent-nao1"]["restarts"] == 1
            and st["services"]["agent-nao1"]["state"] == "ok"
        ),
        "agent-nao1 restarted",
    )
    assert st["services"]["agent-nao1"]["pid"] != killed
    m = _complete(run)
    assert m["run"]["restarts"]["agent-nao1"] == 1
    assert m["run"]["restarts"]["agent-nao2"] == 0
    log = run.read("logs/agent_nao1.log")
    assert "resumed from checkpoint at t=" in log, log[-2000:]
    sup = run.read("logs/supervisor.log")
    assert "agent-nao1 exited with -9; restart 1" in sup and "agent-nao1 ready again" in sup
    # The data log goes on after the crash to the end of the run.
    last_t = float(run.read("datalog_nao1.csv").strip().splitlines()[-1].split(",")[0])
    assert last_t >= DURATION_S - 2.0
    # Resumed from the checkpoint, not from the start pose: the estimate stays on track.
    assert m["robots"]["nao1"]["ate_rmse_m"] < 0.5, m["robots"]["nao1"]


def _hazards_via_operator(run: SupervisedRun) -> dict[str, dict]:
    """The registry's current hazards, asked as the read-only operator of the run."""
    with zenoh.open(zenoh.Config.from_file(str(run.out / "zenoh-operator.json5"))) as s:
        replies = list(s.get(keys.hazards_all(), timeout=10.0))
    return {
        keys.hazard_id_of(str(r.ok.key_expr)): json.loads(r.ok.payload.to_bytes())
        for r in replies
        if r.ok is not None
    }


def test_sigkill_registry_loses_no_hazard_and_no_alert(run_factory):
    run = run_factory()
    run.wait_sim_past(4.0)
    deadline = time.monotonic() + WALL_LIMIT_S
    before: dict[str, dict] = {}
    while not before and time.monotonic() < deadline:  # wait for the first hazards
        run.wait_sim_past(run.status()["sim_t_s"] + 1.0)
        before = _hazards_via_operator(run)
    assert before, "no hazard registered before the kill"
    run.signal("hazard_registry", signal.SIGKILL)
    run.wait_status(
        lambda st: (
            st["services"]["hazard_registry"]["restarts"] == 1
            and st["services"]["hazard_registry"]["state"] == "ok"
        ),
        "registry restarted",
    )
    after_restart = _hazards_via_operator(run)
    assert set(before) <= set(after_restart), "hazards lost by the restart"
    m = _complete(run)
    final = {h["hazard_id"]: h for h in run.json("hazards.json")}
    assert set(before) <= set(final)
    for hid, h in before.items():
        assert final[hid]["observations"] >= h["observations"], hid
    for rid in ("nao1", "nao2"):
        assert run.json(f"agent_{rid}_stats.json")["alerts_unacked"] == 0, rid
    assert m["run"]["restarts"]["hazard_registry"] == 1
    assert "restored from" in run.read("logs/hazard_registry.log")


def test_sigstop_agent_times_out_lockstep_is_reported_frozen_and_run_completes(run_factory):
    run = run_factory()
    run.wait_sim_past(6.0)
    run.signal("agent-nao2", signal.SIGSTOP)
    try:
        run.wait_status(
            lambda st: st["services"]["agent-nao2"]["state"] == "frozen",
            "agent-nao2 reported frozen",
            timeout_s=120,
        )
    finally:
        run.signal("agent-nao2", signal.SIGCONT)
    m = _complete(run)
    sim = run.json("sim_stats.json")
    assert sim["lockstep_timeouts"] >= 1
    assert "lockstep timeout" in run.read("logs/sim.log")
    assert "agent-nao2 frozen" in run.read("logs/supervisor.log")
    assert m["run"]["restarts"]["agent-nao2"] == 0  # frozen is reported, not killed
    # The other robot went on (it walks ~0.1 m/s and starts with a scan of its room).
    assert m["robots"]["nao1"]["distance_m"] > 0.5


def test_sigkill_router_process_is_restarted_and_everything_reconnects(run_factory):
    run = run_factory("--router-process")
    run.wait_sim_past(6.0)
    run.signal("router", signal.SIGKILL)
    run.wait_status(
        lambda st: (
            st["services"]["router"]["restarts"] == 1
            and all(s["state"] == "ok" for s in st["services"].values())
        ),
        "router restarted and every service alive again",
    )
    m = _complete(run)
    assert m["run"]["restarts"]["router"] == 1
    assert all(n == 0 for k, n in m["run"]["restarts"].items() if k != "router")
    # While the router is down every liveliness token is gone: the sim waits for the agents
    # to be back instead of running the lockstep on with nobody to answer, so they answer
    # nearly every tick of the run (those in flight at the kill aside).
    sim = run.json("sim_stats.json")
    assert sim["reconnect_waits"] == 1, sim["reconnect_waits"]
    assert "every agent is back" in run.read("logs/sim.log")
    for rid in ("nao1", "nao2"):
        stats = run.json(f"agent_{rid}_stats.json")
        assert stats["ticks"] >= 0.9 * DURATION_S / 0.05, stats
