"""The robot agent as a real process over Zenoh: it answers every clock tick with a command
once the tick's sensors are in, counts malformed input and goes on, stops on SIGTERM."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from shared import keys
from shared.messages import (
    Alert,
    CameraFrame,
    ClockTick,
    ImuBatch,
    LogLine,
    MotionCommand,
    OdometryIncrement,
    SonarReading,
)
from shared.robot_model import NAO
from shared.scenario import DEFAULT_SCENARIO, load_scenario
from tests.support.procs import free_port, spawn, stop
from tests.support.router import zenoh_client, zenoh_router
from tests.support.synthetic import Thing, default_intrinsics, paint

pytestmark = pytest.mark.integration
DT = 0.05


class Collector:
    def __init__(self):
        self.cond = threading.Condition()
        self.cmds: dict[int, MotionCommand] = {}
        self.alerts: list[Alert] = []
        self.logs: list[str] = []

    def on_cmd(self, sample):
        c = MotionCommand.decode(sample.payload.to_bytes())
        with self.cond:
            self.cmds[c.tick] = c
            self.cond.notify_all()

    def on_alert(self, sample):
        with self.cond:
            self.alerts.append(Alert.decode(sample.payload.to_bytes()))
            self.cond.notify_all()

    def on_log(self, sample):
        with self.cond:
            self.logs.append(LogLine.decode(sample.payload.to_bytes()).text)

    def wait_cmd(self, tick: int, timeout_s: float = 30.0) -> MotionCommand | None:
        # Generous: the first frame warms up every detector, and CI machines may be loaded.
        with self.cond:
            self.cond.wait_for(lambda: tick in self.cmds, timeout_s)
            return self.cmds.get(tick)


@pytest.fixture
def agent(tmp_path):
    port = free_port()
    sc = load_scenario(DEFAULT_SCENARIO)
    plan = tmp_path / "plan.toml"
    plan.write_text(sc.plan("nao1").to_toml())
    with zenoh_router(port), zenoh_client(port) as z:
        col = Collector()
        subs = [
            z.declare_subscriber(keys.cmd("nao1"), col.on_cmd),
            z.declare_subscriber(keys.alert("nao1"), col.on_alert),
            z.declare_subscriber(keys.log("nao1"), col.on_log),
        ]
        alive = threading.Event()
        live_sub = z.liveliness().declare_subscriber(
            keys.alive("nao1"), lambda s: alive.set(), history=True
        )
        proc = spawn(
            [
                "services.robot_agent",
                "--robot-id",
                "nao1",
                "--plan",
                str(plan),
                "--out-dir",
                str(tmp_path),
                "--connect",
                f"tcp/127.0.0.1:{port}",
            ],
            tmp_path / "agent.log",
        )
        try:
            assert alive.wait(30), (tmp_path / "agent.log").read_text()
            yield z, col, proc, tmp_path
        finally:
            rc = stop(proc)
            del subs, live_sub
        assert rc == 0, (tmp_path / "agent.log").read_text()


def test_agent_answers_ticks_detects_a_bottle_and_survives_bad_input(agent):
    z, col, proc, tmp = agent
    start = (1.0, 1.0, 0.0)
    intr = default_intrinsics()
    rng = np.random.default_rng(1)
    for k in range(60):
        t = k * DT
        z.put(
            keys.sensor("nao1", "odometry"),
            OdometryIncrement("nao1", k, t, 0.0, 0.0, 0.0, 0, 0, 0).encode(),
        )
        z.put(
            keys.sensor("nao1", "imu"),
            ImuBatch("nao1", k, t, [t], [(0, 0, 0)], [(0, 0, 9.81)], 0, 0, 0).encode(),
        )
        sensors = ["odometry", "imu"]
        if k % 2 == 0:
            z.put(keys.sensor("nao1", "sonar"), SonarReading("nao1", k, t, 2.0, 2.0).encode())
            img = paint([Thing("bottle", (2.3, 0.9))], start, 0.0, 0.38, intr, rng)
            frame = CameraFrame(
                "nao1", k, t, 0.0, 0.38, NAO.fovy_deg(320, 240), (0.05, 0, 0.52), img
            )
            z.put(keys.sensor("nao1", "camera"), frame.encode())
            sensors += ["sonar", "camera"]
        if k == 10:
            z.put(keys.sensor("nao1", "imu"), b'{"schema":"nao-home/imu","v":1,"robot_id":"nao1"}')
            z.put(keys.sensor("nao1", "camera"), b"garbage")
        z.put(keys.clock(), ClockTick(k, t, DT, robots=["nao1"], sensors=sensors).encode())
        cmd = col.wait_cmd(k)
        assert cmd is not None, f"no command for tick {k}"
        assert cmd.robot_id == "nao1" and cmd.action in (
            "Forwards",
            "Stop",
            "Scan",
            "TurnLeft",
            "TurnRight",
        )
    assert proc.poll() is None, "agent died"
    with col.cond:
        col.cond.wait_for(lambda: any(a.hazard_type == "bottle" for a in col.alerts), 10)
        bottle = [a for a in col.alerts if a.hazard_type == "bottle"]
    assert bottle and abs(bottle[-1].x_m - 2.3) < 0.25 and abs(bottle[-1].y_m - 0.9) < 0.25
    assert "WARNING: Bottle detected on the floor - hazard!" in col.logs
    z.put(keys.clock(), ClockTick(60, 3.0, DT, robots=["nao1"], final=True).encode())
    proc.wait(20)
    stats = (tmp / "agent_nao1_stats.json").read_text()
    assert (
        '"home/robot/nao1/sensor/imu": 1' in stats and '"home/robot/nao1/sensor/camera": 1' in stats
    )
    rows = (tmp / "datalog_nao1.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,x_m,y_m,heading_deg") and len(rows) > 2
