"""Rerun's own native viewer, run headless, connects to ``viewer --live`` and follows the run
while it is being recorded: its state shows the nao-home recording with the ``tick`` and
``sim_time`` timelines reaching the last published tick. Needs a Vulkan driver (Mesa's
software one on a machine without GPU); skipped with the reason where there is none."""

from __future__ import annotations

import glob
import os
import signal
import subprocess
import sys
import time

import pytest

from services.viewer import live
from shared.net import free_port
from tests.integration.test_viewer_service import (  # noqa: F401 - fixtures used by name
    TICKS,
    Viewer,
    _publish_run,
    client,
    router,
)
from tests.support import require

pytestmark = [pytest.mark.integration, pytest.mark.slow]
ICDS = "/usr/share/vulkan/icd.d/*.json"


def _state(control: str, gui: subprocess.Popen, deadline: float):
    from rerun.experimental import ViewerClient

    while True:
        assert gui.poll() is None, f"headless viewer exited with {gui.returncode}"
        try:
            return ViewerClient.connect(control)
        except Exception:  # noqa: BLE001 - "not listening yet" has no single type
            assert time.monotonic() < deadline, "headless viewer never answered"
            time.sleep(0.2)


def test_headless_rerun_viewer_follows_the_live_stream(router, client, tmp_path):  # noqa: F811
    require(glob.glob(ICDS), "no Vulkan driver (apt-get install mesa-vulkan-drivers)")
    port, control_port = free_port(), free_port()
    v = Viewer(client, router, tmp_path / "live.rrd", ("--live", "--live-port", str(port)))
    gui = None
    try:
        assert v.ready.wait(30), "viewer never announced its liveliness"
        url = live.url_file(tmp_path / "live.rrd").read_text().strip()
        env = {**os.environ, "RERUN_ANALYTICS": "0"}
        gui = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "rerun",
                "--headless",
                "--bind",
                "127.0.0.1",
                "--port",
                str(control_port),
                "--hide-welcome-screen",
                "--window-size",
                "800x600",
                "--connect",
                url,
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )
        deadline = time.monotonic() + 120
        viewer = _state(f"rerun+http://127.0.0.1:{control_port}/proxy", gui, deadline)
        _publish_run(client)
        assert v.done.wait(30), "viewer never saw the final tick"
        # still running: what the GUI has came over the live stream, not from the file
        while True:
            recs = viewer.get_state().recordings
            ends = {t.name: t.end for r in recs for t in r.timelines}
            if ends.get("tick") == TICKS:  # the final tick (the run's ticks are 0..TICKS)
                break
            assert time.monotonic() < deadline, f"the live view stopped at {ends}"
            time.sleep(0.2)
        assert "sim_time" in ends and any("nao-home" in r.store_id for r in recs)
        assert v.proc.poll() is None
    finally:
        if gui is not None and gui.poll() is None:
            os.killpg(gui.pid, signal.SIGTERM)
            try:
                gui.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(gui.pid, signal.SIGKILL)
                gui.wait(10)
        v.cleanup()
