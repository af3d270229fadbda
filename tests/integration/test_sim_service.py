"""The sim service over Zenoh: a real subprocess against an in-process router (free port,
scouting off) and scripted fake agents answering the lockstep clock."""

from __future__ import annotations

import json
import threading
import time

import pytest

from shared import keys
from shared.messages import CameraFrame, ClockTick, TruthObjects, TruthPose
from tests.support.fake_agent import FakeAgent, open_client, start_sim, stop

pytestmark = pytest.mark.integration


class Recorder:
    """Records truth poses, truth objects and clock ticks seen by a passive client."""

    def __init__(self, session):
        self.lock = threading.Lock()
        self.truth: list[TruthPose] = []
        self.objects: list[TruthObjects] = []
        self.clock: list[ClockTick] = []
        self.subs = [
            session.declare_subscriber(keys.truth_pose_all(), self._truth),
            session.declare_subscriber(keys.truth_objects(), self._objects),
            session.declare_subscriber(keys.clock(), self._clock),
        ]

    def _truth(self, s):
        with self.lock:
            self.truth.append(TruthPose.decode(s.payload.to_bytes()))

    def _objects(self, s):
        with self.lock:
            self.objects.append(TruthObjects.decode(s.payload.to_bytes()))

    def _clock(self, s):
        with self.lock:
            self.clock.append(ClockTick.decode(s.payload.to_bytes()))


def _start_configured(port, tmp_path, config: str, out, duration: str):
    """The sim at 160x120 with a [sim] config file written from ``config``."""
    cfg = tmp_path / "sim.toml"
    cfg.write_text(f"[sim]\n{config}\n")
    return start_sim(
        port,
        "--duration",
        duration,
        "--config",
        str(cfg),
        "--resolution",
        "160x120",
        "--out-dir",
        str(out),
    )


def _run(port, tmp_path, name, *extra, malformed_at=None, duration="3"):
    out = tmp_path / name
    with open_client(port) as c:
        agents = [FakeAgent(c, "nao1", malformed_at=malformed_at), FakeAgent(c, "nao2")]
        rec = Recorder(c)
        proc = start_sim(
            port, "--duration", duration, "--seed", "11", "--out-dir", str(out), *extra
        )
        try:
            assert agents[0].final.wait(90), "no final tick"
            proc.wait(30)
        finally:
            stop(proc)
            for a in agents:
                a.close()
    return proc, out, agents, rec


def test_lockstep_run_sensors_truth_malformed_and_final_tick(router_port, tmp_path):
    port = router_port
    proc, out, agents, rec = _run(port, tmp_path, "a", malformed_at=5)
    assert proc.returncode == 0, proc.stderr.read()
    n = 60  # 3 s at 20 Hz: ticks 0..60
    a1 = agents[0]
    assert [c.tick for c in a1.clocks] == list(range(n + 1))
    assert a1.clocks[-1].final and not any(c.final for c in a1.clocks[:-1])
    assert a1.clocks[0].robots == ["nao1", "nao2"]
    for k in range(n + 1):
        assert (k, "imu") in a1.sensors and (k, "odometry") in a1.sensors
        assert ((k, "sonar") in a1.sensors) == (k % 2 == 0)
        assert ((k, "camera") in a1.sensors) == (k % 2 == 0)
        assert set(a1.clocks[k].sensors) == {kind for (t, kind) in a1.sensors if t == k}
    cam = a1.sensors[(10, "camera")]
    assert (
        isinstance(cam, CameraFrame) and cam.image.shape == (240, 320, 3) and cam.robot_id == "nao1"
    )
    assert all(rid == "nao2" for (_, _), m in agents[1].sensors.items() for rid in [m.robot_id])
    assert len(a1.sensors[(7, "imu")].sample_t_s) == 5
    with rec.lock:
        assert {t.robot_id for t in rec.truth} == {"nao1", "nao2"}
        assert len(rec.truth) == 2 * (n + 1)
        assert [o.tick for o in rec.objects] == [0, 20, 40, 60]
        assert {o.name for o in rec.objects[0].objects} >= {"fire-1", "red-cushion", "coffee-table"}
    stats = json.loads((out / "sim_stats.json").read_text())
    assert stats["ticks"] == n + 1 and stats["sim_time_s"] == pytest.approx(3.0)
    assert stats["bad_commands"] == 1 and stats["lockstep_timeouts"] == 0
    assert stats["final_tick_published"] and set(stats["collisions"]) == {"nao1", "nao2"}
    assert stats["real_time_factor"] > 0 and len(stats["per_tick_step_ms"]) == n
    assert stats["tick_start_error_ms"] is None and stats["publish_ms"]["n"] == n + 1
    tum = (out / "truth_nao1.tum").read_text().splitlines()
    assert len(tum) == n + 1 and len(tum[0].split()) == 8
    # the agent's commands moved the robot (forward at 0.15 m/s from (1, 1))
    x_end = float(tum[-1].split()[1])
    assert 1.2 < x_end < 1.5


def test_same_seed_same_truth(router_port, tmp_path):
    port = router_port
    runs = [_run(port, tmp_path, name, "--resolution", "160x120") for name in ("r1", "r2")]
    for proc, *_ in runs:
        assert proc.returncode == 0
    for rid in ("nao1", "nao2"):
        a, b = ((out / f"truth_{rid}.tum").read_text() for _, out, _, _ in runs)
        assert a == b and len(a.splitlines()) == 61


def test_frozen_agent_costs_timeouts_not_a_frozen_sim(router_port, tmp_path):
    port = router_port
    out = tmp_path / "frozen"
    with open_client(port) as c:
        a1, a2 = FakeAgent(c, "nao1"), FakeAgent(c, "nao2")
        a2.answering.clear()  # alive token, but never answers (like a SIGSTOPped process)
        proc = _start_configured(port, tmp_path, "command_timeout_s = 0.1", out, "1")
        try:
            assert a1.final.wait(60)
            proc.wait(30)
        finally:
            stop(proc)
            a1.close()
            a2.close()
    assert proc.returncode == 0
    stats = json.loads((out / "sim_stats.json").read_text())
    assert stats["lockstep_timeouts"] == 20 and stats["ticks"] == 21


def test_every_agent_gone_at_once_is_waited_for_once_then_the_run_goes_on(router_port, tmp_path):
    """Both liveliness tokens vanish together (what a router restart looks like from here):
    the lockstep waits reconnect_wait_s for them, once, and then runs on without them."""
    port = router_port
    out = tmp_path / "gone"
    with open_client(port) as c:
        a1, a2 = FakeAgent(c, "nao1"), FakeAgent(c, "nao2")
        proc = _start_configured(port, tmp_path, "reconnect_wait_s = 1.0", out, "2")
        try:
            with a1.cv:
                assert a1.cv.wait_for(lambda: len(a1.clocks) >= 10, 60)
            a1.vanish()
            a2.vanish()
            assert a1.final.wait(60)  # the run still reaches its end
            proc.wait(30)
        finally:
            stop(proc)
            a1.close()
            a2.close()
    assert proc.returncode == 0
    stats = json.loads((out / "sim_stats.json").read_text())
    assert stats["ticks"] == 41 and stats["reconnect_waits"] == 1
    assert stats["wall_time_s"] >= 1.0  # the one wait


def test_sigterm_stops_cleanly_and_writes_outputs(router_port, tmp_path):
    port = router_port
    out = tmp_path / "term"
    with open_client(port) as c:
        a1, a2 = FakeAgent(c, "nao1"), FakeAgent(c, "nao2")
        proc = start_sim(port, "--duration", "0", "--resolution", "160x120", "--out-dir", str(out))
        try:
            deadline = time.monotonic() + 60
            while len(a1.clocks) < 10 and time.monotonic() < deadline:
                a1.cv.acquire()
                a1.cv.wait(0.5)
                a1.cv.release()
            assert len(a1.clocks) >= 10
            stop(proc)
            assert a1.final.wait(10)  # a final tick is published on SIGTERM too
        finally:
            stop(proc)
            a1.close()
            a2.close()
    assert proc.returncode == 0
    stats = json.loads((out / "sim_stats.json").read_text())
    assert stats["ticks"] >= 10 and (out / "truth_nao2.tum").is_file()


def test_too_many_robots_is_refused(router_port):
    port = router_port
    proc = start_sim(port, "--robots", "3")
    try:
        assert proc.wait(60) == 2
        assert "has 2 robot start" in proc.stderr.read()
    finally:
        stop(proc)


def test_realtime_paces_to_the_wall_clock(router_port, tmp_path):
    port = router_port
    proc, out, agents, _ = _run(
        port, tmp_path, "rt", "--realtime", "--resolution", "160x120", duration="1.5"
    )
    assert proc.returncode == 0
    stats = json.loads((out / "sim_stats.json").read_text())
    assert stats["mode"] == "realtime" and agents[0].clocks[0].mode == "realtime"
    # Never faster than the wall clock; slower only when the (shared) machine cannot keep up:
    # a realtime sim over a tick late restarts its schedule instead of bursting to catch up.
    assert stats["wall_time_s"] >= 1.4 and 0.5 <= stats["real_time_factor"] <= 1.08
    j = stats["tick_start_error_ms"]  # tick start vs its wall-clock slot
    assert j["n"] == stats["ticks"] and j["p50"] <= j["p99"] <= j["max"]
    errs = stats["per_tick_start_error_ms"]  # over a tick (50 ms) behind = an overrun
    assert (
        sum(e > 50.001 for e in errs)
        <= stats["realtime_overruns"]
        <= sum(e >= 49.999 for e in errs)
    )
    assert j["p50"] < 50.0  # pacing works at all (a loose bound: the test machine is shared)
    tum = (out / "truth_nao1.tum").read_text().splitlines()
    assert float(tum[-1].split()[1]) > 1.05  # the latest commands were applied
