"""A PNG of a recording as Rerun's own native viewer draws it, taken headless.

``rerun --headless`` renders offscreen (egui_kittest + wgpu; on a machine without a GPU that
needs Mesa's software Vulkan, Debian's ``mesa-vulkan-drivers``) and keeps its gRPC control
server running; ``rerun.experimental.ViewerClient`` opens the file in it, moves the time
cursor to the end of the run and asks for a screenshot. ``rerun FILE --screenshot-to`` is
not used: in 0.41 it shoots before the file has loaded.

The viewer's server is bound to 127.0.0.1 on a free port (its default is 0.0.0.0:9876) and
runs in its own process group, which is killed whatever happens. Optional by design: every
failure is a :class:`ScreenshotError`, never a crash of the caller.

``python -m services.viewer.screenshot RECORDING.rrd OUT.png [--size 1600x900]``
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from shared.net import free_port

DEFAULT_SIZE = (1600, 900)


class ScreenshotError(RuntimeError):
    """No screenshot: no renderer, the viewer did not start, or it did not answer in time."""


def _connect(url: str, proc: subprocess.Popen, deadline: float):
    from rerun.experimental import ViewerClient

    while True:
        if proc.poll() is not None:
            raise ScreenshotError(f"headless viewer exited with {proc.returncode}")
        try:
            client = ViewerClient.connect(url)
            client.get_state()
            return client
        except Exception as exc:  # noqa: BLE001 - "not listening yet" has no single type
            if time.monotonic() > deadline:
                raise ScreenshotError(f"headless viewer did not answer: {exc}") from None
            time.sleep(0.2)


def _wait_loaded(client, deadline: float):
    """The opened recording's state once its index has arrived (it has timelines)."""
    while True:
        st = client.get_state()
        recs = [r for r in st.recordings if r.timelines]
        if not st.loading and recs:
            return recs[0]
        if time.monotonic() > deadline:
            raise ScreenshotError("the recording did not load in time")
        time.sleep(0.2)


def take_screenshot(
    rrd: str | Path,
    png: str | Path,
    size: tuple[int, int] = DEFAULT_SIZE,
    timeout_s: float = 90.0,
    settle_s: float = 3.0,
    log_file: str | Path | None = None,
) -> Path:
    """Render ``rrd`` at the end of its ``sim_time`` timeline into ``png``; returns ``png``.

    ``settle_s``: the viewer fetches chunks on demand after the index; a first screenshot
    makes it fetch what the views need, the second (after this pause) shows it."""
    rrd, png = Path(rrd).resolve(), Path(png).resolve()
    if not rrd.is_file():
        raise ScreenshotError(f"{rrd}: no recording")
    port = free_port()
    cmd = [
        sys.executable,
        "-m",
        "rerun",
        "--headless",
        "--bind",
        "127.0.0.1",
        "--port",
        str(port),
        "--hide-welcome-screen",
        "--window-size",
        f"{size[0]}x{size[1]}",
    ]
    env = {**os.environ, "RERUN_ANALYTICS": "0"}  # no usage data leaves the machine
    out = open(log_file, "w") if log_file else subprocess.DEVNULL  # noqa: SIM115
    deadline = time.monotonic() + timeout_s
    try:
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
    except OSError as exc:
        raise ScreenshotError(f"cannot start the viewer: {exc}") from None
    try:
        client = _connect(f"rerun+http://127.0.0.1:{port}/proxy", proc, deadline)
        try:
            client.open(str(rrd))
            rec = _wait_loaded(client, deadline)
            ends = {t.name: t.end for t in rec.timelines if t.end is not None}
            if "sim_time" in ends:
                client.set_time("sim_time", duration=ends["sim_time"] / 1e9, play_state="paused")
            png.parent.mkdir(parents=True, exist_ok=True)
            tmp = png.with_name(png.name + ".part.png")
            client.save_screenshot(str(tmp))
            time.sleep(settle_s)
            client.save_screenshot(str(tmp))
            if not tmp.is_file() or tmp.stat().st_size == 0:
                raise ScreenshotError("the viewer wrote no screenshot")
            os.replace(tmp, png)
        except ScreenshotError:
            raise
        except Exception as exc:  # noqa: BLE001 - experimental API: any failure is "no picture"
            raise ScreenshotError(f"viewer control failed: {exc}") from None
        return png
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(5)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
        if not isinstance(out, int):  # a file, not subprocess.DEVNULL
            out.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m services.viewer.screenshot", description=__doc__.split("\n")[0]
    )
    p.add_argument("rrd")
    p.add_argument("png")
    p.add_argument("--size", default=f"{DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]}", help="WxH points")
    a = p.parse_args(argv)
    try:
        w, h = (int(v) for v in a.size.lower().split("x"))
        take_screenshot(a.rrd, a.png, (w, h))
    except (ValueError, ScreenshotError) as exc:
        print(f"screenshot: {exc}", file=sys.stderr)
        return 1
    print(a.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
