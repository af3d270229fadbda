"""The viewer's thread priorities: ``lower_priority`` nices every thread, or all but the
ones named like Zenoh's when asked to keep them (Linux; run in a child process, whose
niceness cannot be raised back)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

CHILD = r"""
import json, os, threading
from services.viewer.__main__ import ZENOH_THREADS, lower_priority

go = threading.Event()
threads = [threading.Thread(target=go.wait, name=n) for n in ("rx-0", "viewer-pump")]
for t in threads:
    t.start()
for t in threads:  # Python's thread names reach the kernel's comm only through prctl
    with open(f"/proc/self/task/{t.native_id}/comm", "w") as f:
        f.write(t.name)
keep = ZENOH_THREADS if os.environ["KEEP"] == "1" else ()
lowered = lower_priority(5, keep)
out = {t.name: os.getpriority(os.PRIO_PROCESS, t.native_id) for t in threads}
out["lowered"] = len(lowered)
go.set()
print(json.dumps(out))
"""


def _run(keep: bool) -> dict:
    res = subprocess.run(
        [sys.executable, "-c", CHILD],
        cwd=REPO,
        env={"PYTHONPATH": str(REPO), "KEEP": "1" if keep else "0", "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_every_thread_is_niced_unless_zenoh_threads_are_kept():
    base = _run(keep=True)["viewer-pump"] - 5
    everything = _run(keep=False)
    assert everything["rx-0"] == everything["viewer-pump"] == base + 5
    kept = _run(keep=True)
    assert kept["rx-0"] == base and kept["viewer-pump"] == base + 5
    assert everything["lowered"] == kept["lowered"] + 1
