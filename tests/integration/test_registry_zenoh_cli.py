"""A foreign Zenoh client (the PyPI package zenoh-cli, as a subprocess) reads the registry's
hazards, both as a subscriber of home/hazards/** and through a query, and gets valid JSON."""

from __future__ import annotations

import contextlib
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from shared import keys
from shared.messages import Alert, Hazard
from tests.support import require
from tests.support.registry_harness import RegistryProcess, free_port, open_client, open_router

pytestmark = pytest.mark.integration

CLI = shutil.which("zenoh", path=str(Path(sys.executable).parent)) or shutil.which("zenoh")


def cli_args(port: int) -> list[str]:
    return [
        CLI,
        "--mode",
        "client",
        "--connect",
        f"tcp/127.0.0.1:{port}",
        "--cfg",
        "scouting/multicast/enabled:false",
    ]


def test_zenoh_cli_subscribes_and_queries_hazards(tmp_path):
    require(CLI is not None, "zenoh-cli (the `zenoh` command) is not installed")
    port = free_port()
    router = open_router(port)
    s = open_client(port)
    reg = RegistryProcess(port, tmp_path / "reg")
    sub = None
    try:
        reg.start(s)
        sub = subprocess.Popen(
            cli_args(port) + ["subscribe", "-k", keys.hazards_all(), "--decoder", "json"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
            text=True,
        )
        lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: [lines.put(x) for x in sub.stdout], daemon=True).start()
        # The CLI's subscription is ready at an unknown moment: re-publish the track (growing
        # seq, each one a hazard change) until the CLI prints a hazard.
        line, deadline, seq = None, time.monotonic() + 15.0, 0
        while line is None and time.monotonic() < deadline:
            a = Alert("r1", "r1-1", seq, 1, 0.1, "fire", 1.0, 2.0, [0.01, 0, 0, 0.01], 0.9, seq + 1)
            s.put(keys.alert("r1"), a.encode())
            seq += 1
            with contextlib.suppress(queue.Empty):
                line = lines.get(timeout=0.3)
        assert line is not None, sub.stderr.read() if sub.poll() is not None else "no output"
        h = Hazard.from_json_dict(json.loads(line))
        assert h.hazard_id == "fire-1" and h.hazard_type == "fire"

        out = subprocess.run(
            cli_args(port) + ["get", "-s", "home/hazards/**?type=fire", "--decoder", "json"],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert out.returncode == 0, out.stderr
        got = [Hazard.from_json_dict(json.loads(x)) for x in out.stdout.splitlines() if x]
        assert [g.hazard_id for g in got] == ["fire-1"]
        assert got[0].observations >= h.observations
    finally:
        if sub is not None:
            os.killpg(sub.pid, signal.SIGTERM)
            sub.wait(10)
        reg.stop()
        s.close()
        router.close()
