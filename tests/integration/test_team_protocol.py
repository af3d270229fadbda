"""The team protocol over Zenoh with real agent processes behind the run's access control:
a claim published by one agent reaches the other, and the other releases it at once when
the first agent's process is killed (SIGKILL: no goodbye, only its liveliness token goes).

The test plays the sim (sensors and clock for both robots, each tick answered before the
next) and reads the agents' console lines as the operator; it waits on events, never
sleeps."""

from __future__ import annotations

import signal
import threading

import pytest

from shared import keys
from shared.messages import (
    ClockTick,
    ImuBatch,
    LogLine,
    MotionCommand,
    OdometryIncrement,
    SonarReading,
    TeamClaim,
    TeamCoverage,
)
from shared.scenario import DEFAULT_SCENARIO, load_scenario
from tests.support.procs import free_port, spawn, stop
from tests.support.router import secured_router

pytestmark = pytest.mark.integration
DT = 0.05
ROBOTS = ["nao1", "nao2"]


class Watch:
    """Commands, claims, coverage summaries and console lines, with waits on conditions."""

    def __init__(self):
        self.cond = threading.Condition()
        self.cmds: dict[str, set[int]] = {r: set() for r in ROBOTS}
        self.claims: dict[str, list[TeamClaim]] = {r: [] for r in ROBOTS}
        self.coverage: dict[str, list[TeamCoverage]] = {r: [] for r in ROBOTS}
        self.logs: dict[str, list[str]] = {r: [] for r in ROBOTS}

    def _add(self, fn):
        def cb(sample):
            with self.cond:
                fn(sample.payload.to_bytes())
                self.cond.notify_all()

        return cb

    def on_cmd(self, b):
        c = MotionCommand.decode(b)
        self.cmds[c.robot_id].add(c.tick)

    def on_claim(self, b):
        c = TeamClaim.decode(b)
        self.claims[c.robot_id].append(c)

    def on_coverage(self, b):
        c = TeamCoverage.decode(b)
        self.coverage[c.robot_id].append(c)

    def on_log(self, b):
        m = LogLine.decode(b)
        self.logs[m.source].append(m.text)

    def wait(self, pred, timeout_s: float) -> bool:
        with self.cond:
            return self.cond.wait_for(pred, timeout_s)

    def logged(self, rid: str, text: str) -> bool:
        return any(text in line for line in self.logs[rid])


@pytest.fixture
def team(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = load_scenario(DEFAULT_SCENARIO)
    with secured_router(tmp_path, ROBOTS, ep) as (sec, session, _):
        sim, op = session("sim"), session("operator")
        w = Watch()
        subs = [sim.declare_subscriber(keys.cmd(r), w._add(w.on_cmd)) for r in ROBOTS]
        subs += [
            op.declare_subscriber(keys.team_claim_all(), w._add(w.on_claim)),
            op.declare_subscriber(keys.team_coverage_all(), w._add(w.on_coverage)),
            op.declare_subscriber(keys.log_all(), w._add(w.on_log)),
        ]
        alive: dict[str, threading.Event] = {r: threading.Event() for r in ROBOTS}

        def on_alive(s):
            rid = keys.robot_of(str(s.key_expr))
            if rid in alive and str(s.kind).endswith("PUT"):
                alive[rid].set()

        live = op.liveliness().declare_subscriber(keys.alive_all(), on_alive, history=True)
        procs = {}
        for rid in ROBOTS:
            plan = tmp_path / f"plan_{rid}.toml"
            plan.write_text(sc.plan(rid).to_toml())
            procs[rid] = spawn(
                [
                    "services.robot_agent",
                    "--robot-id",
                    rid,
                    "--plan",
                    str(plan),
                    "--connect",
                    ep,
                    "--zenoh-config",
                    str(sec.client_configs[f"agent-{rid}"]),
                ],
                tmp_path / f"agent_{rid}.log",
            )
        try:
            for rid in ROBOTS:
                assert alive[rid].wait(60), (tmp_path / f"agent_{rid}.log").read_text()
            yield sim, w, procs, tmp_path
        finally:
            for p in procs.values():
                stop(p)
            del subs, live


def _tick(sim, w: Watch, k: int, robots: list[str], timeout_s: float = 30.0) -> None:
    t = k * DT
    for rid in robots:
        sim.put(
            keys.sensor(rid, "odometry"),
            OdometryIncrement(rid, k, t, 0.0, 0.0, 0.0, 0, 0, 0).encode(),
        )
        sim.put(
            keys.sensor(rid, "imu"),
            ImuBatch(rid, k, t, [t], [(0, 0, 0)], [(0, 0, 9.81)], 0, 0, 0).encode(),
        )
        sim.put(keys.sensor(rid, "sonar"), SonarReading(rid, k, t, 2.0, 2.0).encode())
    sim.put(
        keys.clock(),
        ClockTick(k, t, DT, robots=robots, sensors=["odometry", "imu", "sonar"]).encode(),
    )
    assert w.wait(lambda: all(k in w.cmds[r] for r in robots), timeout_s), f"tick {k}"


def test_claim_reaches_the_teammate_and_is_released_when_its_agent_is_killed(team):
    sim, w, procs, tmp = team
    k = 0
    # Tick until each agent has published a claim and heard the other's.
    while not (
        w.logged("nao2", "Teammate nao1 claims") and w.logged("nao1", "Teammate nao2 claims")
    ):
        _tick(sim, w, k, ROBOTS)
        k += 1
        assert k < 400, (w.logs, (tmp / "agent_nao2.log").read_text())
    assert w.claims["nao1"] and w.claims["nao1"][-1].mode in ("explore", "patrol")
    assert w.claims["nao1"][-1].path  # the route's start, for yielding
    assert w.coverage["nao1"] and w.coverage["nao2"]  # summaries flow too (first tick)
    # SIGKILL nao1: nothing is said, its liveliness token vanishes with its session.
    procs["nao1"].send_signal(signal.SIGKILL)
    procs["nao1"].wait(10)
    # nao2 releases nao1's claim on the liveliness event alone (no tick needed for it; the
    # line is printed when the event is handled, ticks keep nao2's loop turning).
    while not w.logged("nao2", "Teammate nao1 lost (liveliness) - its claim is released"):
        _tick(sim, w, k, ["nao2"])
        k += 1
        assert k < 400, (w.logs["nao2"], (tmp / "agent_nao2.log").read_text())
    # Released within a few ticks of the kill (well inside the 3 s claim expiry = 60 ticks).
    assert k - len(w.cmds["nao1"]) < 60
