"""A scripted stand-in for the robot agents, for the sim's integration tests and benchmark:
an in-process Zenoh router on a free loopback port, the sim as a subprocess in its own
process group, and a fake agent that answers every ClockTick with a deterministic
MotionCommand once it has all the tick's sensors (as the lockstep protocol asks)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from shared import keys
from shared.messages import (
    CameraFrame,
    ClockTick,
    ImuBatch,
    MotionCommand,
    OdometryIncrement,
    SonarReading,
)
from tests.support.procs import free_port, stop
from tests.support.router import open_client, open_router

__all__ = ["FakeAgent", "free_port", "open_client", "open_router", "start_sim", "stop"]

REPO = Path(__file__).resolve().parents[2]  # the checkout holding services/ and shared/


def start_sim(port: int, *args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO), MUJOCO_GL="egl")
    return subprocess.Popen(
        [sys.executable, "-m", "services.sim", "--connect", f"tcp/127.0.0.1:{port}", *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
        text=True,
    )


DECODERS = {
    "imu": ImuBatch,
    "sonar": SonarReading,
    "odometry": OdometryIncrement,
    "camera": CameraFrame,
}


class FakeAgent:
    """Answers each ClockTick for ``robot_id`` with a scripted command after its sensors arrive."""

    def __init__(self, session: zenoh.Session, robot_id: str, malformed_at: int | None = None):
        self.s, self.rid, self.malformed_at = session, robot_id, malformed_at
        self.cv = threading.Condition()
        self.sensors: dict[tuple[int, str], object] = {}
        self.clocks: list[ClockTick] = []
        self.final = threading.Event()
        self.pub = session.declare_publisher(keys.cmd(robot_id))
        self.subs = [
            session.declare_subscriber(keys.sensors_of(robot_id), self._on_sensor),
            session.declare_subscriber(keys.clock(), self._on_clock),
        ]
        self._queue: list[ClockTick] = []
        self.answering = threading.Event()  # clear it to play a frozen agent (alive, silent)
        self.answering.set()
        self._thread = threading.Thread(target=self._answer, daemon=True)
        self._thread.start()
        self.token = session.liveliness().declare_token(keys.alive(robot_id))

    def _on_sensor(self, sample: zenoh.Sample) -> None:
        kind = str(sample.key_expr).rsplit("/", 1)[-1]
        msg = DECODERS[kind].decode(sample.payload.to_bytes())
        with self.cv:
            self.sensors[(msg.tick, kind)] = msg
            self.cv.notify_all()

    def _on_clock(self, sample: zenoh.Sample) -> None:
        tick = ClockTick.decode(sample.payload.to_bytes())
        with self.cv:
            self.clocks.append(tick)
            self._queue.append(tick)
            self.cv.notify_all()
        if tick.final:
            self.final.set()

    def command(self, tick: int) -> MotionCommand:
        """Drive forward, turn now and then, look down a little: a fixed script of the tick."""
        wz = 0.6 if (tick // 40) % 2 else 0.0
        return MotionCommand(
            self.rid, tick, "Forwards", vx_mps=0.15, wz_radps=wz, head_pitch_rad=0.2
        )

    def _answer(self) -> None:
        while True:
            with self.cv:
                while not self._queue:
                    self.cv.wait()
                tick = self._queue.pop(0)
                if tick.final:
                    return
                deadline = time.monotonic() + 5.0
                while not all((tick.tick, k) in self.sensors for k in tick.sensors):
                    if not self.cv.wait(max(0.0, deadline - time.monotonic())):
                        break
            if not self.answering.is_set():
                continue
            if self.malformed_at == tick.tick:
                self.pub.put(b'{"schema": "nao-home/cmd", "v": 1, "robot_id": 5}')
            self.pub.put(self.command(tick.tick).encode())

    def vanish(self) -> None:
        """Stop answering and drop the liveliness token, as a dead or cut-off agent does."""
        self.answering.clear()
        if self.token is not None:
            self.token.undeclare()
            self.token = None

    def close(self) -> None:
        if self.token is not None:
            self.token.undeclare()
        for s in self.subs:
            s.undeclare()
        self.pub.undeclare()
