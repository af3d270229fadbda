"""Test helpers for real processes: the environment of a child, services started with
``python -m`` in their own process group and stopped with a signal, a free loopback port, and
a look at what is still running."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

from shared.net import free_port

__all__ = ["REPO", "child_env", "free_port", "processes_mentioning", "spawn", "stop"]

REPO = Path(__file__).resolve().parents[2]


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("MUJOCO_GL", "egl")
    env["PYTHONUNBUFFERED"] = "1"
    env["RERUN_ANALYTICS"] = "0"
    # The report's Rerun screenshot costs 15-40 s a run; its own test covers it.
    env.setdefault("NAO_HOME_SCREENSHOT", "0")
    return env


def spawn(
    args: list[str], log_path: Path, prefix: list[str] | None = None, cwd: Path = REPO
) -> subprocess.Popen:
    """``python -m <args>`` in its own process group, output to ``log_path``; ``prefix``
    runs it through another command (``ip netns exec NS``: on another host)."""
    log = open(log_path, "w")  # noqa: SIM115 - the child owns it
    return subprocess.Popen(
        [*(prefix or []), sys.executable, "-m", *args],
        cwd=cwd,
        env=child_env(),
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 20.0) -> int:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    return proc.returncode


def processes_mentioning(text: str) -> list[int]:
    """PIDs whose command line contains ``text`` (to prove nothing was left running)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd:
            pids.append(int(d.name))
    return pids
