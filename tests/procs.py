"""Test helpers for real processes: a free loopback port, an in-process Zenoh router, and
services started in their own process group and stopped with a signal."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("MUJOCO_GL", "egl")
    env["PYTHONUNBUFFERED"] = "1"
    env["RERUN_ANALYTICS"] = "0"
    # The report's Rerun screenshot costs 15-40 s a run; its own test covers it.
    env.setdefault("NAO_HOME_SCREENSHOT", "0")
    return env


def spawn(args: list[str], log_path: Path) -> subprocess.Popen:
    """``python -m <args>`` in its own process group, output to ``log_path``."""
    log = open(log_path, "w")  # noqa: SIM115 - the child owns it
    return subprocess.Popen(
        [sys.executable, "-m", *args],
        cwd=REPO,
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


@contextlib.contextmanager
def zenoh_router(port: int):
    """An in-process router on 127.0.0.1:<port>, multicast scouting off."""
    from deploy.router import open_router

    router = open_router([f"tcp/127.0.0.1:{port}"])
    try:
        yield router
    finally:
        router.close()


@contextlib.contextmanager
def zenoh_client(port: int):
    from shared.config import ZenohConfig
    from shared.session import open_session

    session = open_session(ZenohConfig(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        yield session
    finally:
        session.close()


@contextlib.contextmanager
def secured_router(tmp_path: Path, robots: list[str], endpoint: str, tls=None):
    """A router with a run's credentials and access control on ``endpoint`` (tcp/ or, with
    ``tls`` certificates, tls/); yields (security, session(user), endpoint), where
    ``session(user)`` opens (once) a client logged in as that service's user."""
    import zenoh

    from deploy.router import open_router
    from deploy.security import make_run_security

    sec = make_run_security(tmp_path / "secrets", tmp_path, robots, endpoint, tls)
    router = open_router([endpoint], str(sec.router_config))
    sessions: dict[str, zenoh.Session] = {}

    def session(user: str) -> zenoh.Session:
        if user not in sessions:
            sessions[user] = zenoh.open(zenoh.Config.from_file(str(sec.client_configs[user])))
        return sessions[user]

    try:
        yield sec, session, endpoint
    finally:
        for s in sessions.values():
            s.close()
        router.close()
