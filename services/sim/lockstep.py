"""The lockstep bookkeeping (pure threading, no Zenoh): which agents are alive, the latest
command of each robot, and bounded waits for both.

Zenoh callbacks call :meth:`CommandInbox.put` and :meth:`CommandInbox.set_alive`; the sim's
loop waits on the same condition variable, so it wakes the moment the last command lands.
"""

from __future__ import annotations

import threading
import time

from shared.messages import MotionCommand


class CommandInbox:
    def __init__(self, robot_ids: list[str]):
        self.ids = list(robot_ids)
        self._cv = threading.Condition()
        self._latest: dict[str, MotionCommand] = {}
        self._alive: set[str] = set()
        self.ignored = 0  # commands for robots this sim does not run

    # --- producers (Zenoh callbacks) ------------------------------------------------------------
    def put(self, cmd: MotionCommand) -> bool:
        if cmd.robot_id not in self.ids:
            self.ignored += 1
            return False
        with self._cv:
            self._latest[cmd.robot_id] = cmd
            self._cv.notify_all()
        return True

    def set_alive(self, robot_id: str, alive: bool) -> None:
        with self._cv:
            if alive:
                self._alive.add(robot_id)
            else:
                self._alive.discard(robot_id)
            self._cv.notify_all()

    def wake(self) -> None:
        """Wake a waiting loop (on stop)."""
        with self._cv:
            self._cv.notify_all()

    # --- consumer (the sim loop) ----------------------------------------------------------------
    def alive(self) -> set[str]:
        with self._cv:
            return set(self._alive) & set(self.ids)

    def latest(self) -> dict[str, MotionCommand]:
        with self._cv:
            return dict(self._latest)

    def wait_alive(self, timeout_s: float, stop: threading.Event) -> bool:
        """Wait until every robot's agent is alive; False on timeout or stop."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while not set(self.ids) <= self._alive:
                left = deadline - time.monotonic()
                if left <= 0 or stop.is_set():
                    return False
                self._cv.wait(min(left, 0.2))
            return True

    def missing(self, tick: int) -> list[str]:
        """Live robots whose command for ``tick`` has not arrived (call with the lock held)."""
        return [
            r
            for r in self.ids
            if r in self._alive and (r not in self._latest or self._latest[r].tick < tick)
        ]

    def wait_commands(self, tick: int, timeout_s: float, stop: threading.Event) -> list[str]:
        """Wait for every live agent's command for ``tick``; returns who is still missing
        (empty: complete). An agent that dies while we wait is no longer waited for."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                missing = self.missing(tick)
                left = deadline - time.monotonic()
                if not missing or left <= 0 or stop.is_set():
                    return missing
                self._cv.wait(min(left, 0.2))
