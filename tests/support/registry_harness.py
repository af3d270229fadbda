"""Run the registry on loopback for tests and benchmarks: an in-process Zenoh router on a free
port (multicast scouting off), clients of it, and the registry as a real subprocess in its own
process group, stopped with SIGTERM. Waits on liveliness, never on sleeps.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import zenoh

from services.hazard_registry.service import SERVICE
from shared import keys
from tests.support.procs import free_port
from tests.support.router import open_client, open_router

__all__ = ["RegistryProcess", "free_port", "open_client", "open_router"]

REPO_ROOT = Path(__file__).resolve().parents[2]


class RegistryProcess:
    """``python -m services.hazard_registry`` as a subprocess of its own process group."""

    def __init__(self, port: int, out_dir: Path, extra: list[str] | None = None):
        self.port, self.out_dir = port, Path(out_dir)
        self.args = [
            sys.executable,
            "-m",
            "services.hazard_registry",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--out-dir",
            str(out_dir),
            *(extra or []),
        ]
        self.proc: subprocess.Popen | None = None
        self.log_path = self.out_dir / "registry.log"

    def start(self, session: zenoh.Session, timeout_s: float = 20.0) -> None:
        """Start it and wait until its liveliness token appears (it is ready then)."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        ready = threading.Event()

        def on_token(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                ready.set()

        sub = session.liveliness().declare_subscriber(
            keys.service_alive(SERVICE), on_token, history=True
        )
        env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
        with open(self.log_path, "ab") as log_file:
            self.proc = subprocess.Popen(
                self.args,
                cwd=REPO_ROOT,
                env=env,
                stdout=log_file,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        try:
            deadline_ok = ready.wait(timeout_s)
        finally:
            sub.undeclare()
        if not deadline_ok:
            self.kill()
            raise RuntimeError(f"registry not alive within {timeout_s}s:\n{self.log()}")

    def log(self) -> str:
        return self.log_path.read_text() if self.log_path.exists() else ""

    def _signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, sig)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM the process group and wait; SIGKILL if it does not exit in time."""
        if self.proc is None:
            return 0
        self._signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise

    def kill(self, session: zenoh.Session | None = None, timeout_s: float = 10.0) -> None:
        """SIGKILL (a crash): no chance to write anything at exit. With ``session``, also wait
        until the router has dropped its liveliness token (so a restart is not mistaken for
        the old process)."""
        if self.proc is None:
            return
        gone = threading.Event()
        sub = None
        if session is not None:
            sub = session.liveliness().declare_subscriber(
                keys.service_alive(SERVICE),
                lambda s: gone.set() if s.kind == zenoh.SampleKind.DELETE else None,
            )
        self._signal(signal.SIGKILL)
        self.proc.wait(timeout_s)
        if sub is not None:
            try:
                if not gone.wait(timeout_s):
                    raise RuntimeError("registry's liveliness token outlived its process")
            finally:
                sub.undeclare()
