"""Repair an .rrd whose writer was killed (no footer, maybe a torn last message), and compact
a complete one.

``rerun rrd optimize --continue-on-error`` reads what can be read and writes a complete file;
the rerun CLI ships inside rerun-sdk, so it is run as ``python -m rerun`` of this interpreter.
``optimize_rrd`` merges the many small chunks a live recording writes (each with its own
headers) into few large ones: smaller, and faster to open (docs/experiments-viewer.md).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
from pathlib import Path


class RepairError(RuntimeError):
    """The recording could not be repaired (nothing readable, or the CLI failed);
    ``killed``: the CLI was ended by a signal (a stop), not by what it read."""

    def __init__(self, message: str, killed: bool = False):
        super().__init__(message)
        self.killed = killed


_running: set[subprocess.Popen] = set()  # compactions under way (kill_running ends them)
_running_lock = threading.Lock()


def _optimize(src: Path, dst: Path, timeout_s: float, continue_on_error: bool):
    cmd = [sys.executable, "-m", "rerun", "rrd", "optimize", str(src), "-o", str(dst)]
    if continue_on_error:
        cmd.insert(5, "--continue-on-error")
    # No usage data leaves a supervisor's machine.
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        stdin=subprocess.DEVNULL,
    )
    with _running_lock:
        _running.add(proc)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    finally:
        with _running_lock:
            _running.discard(proc)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def kill_running() -> int:
    """Kill every compaction this process has under way (its output file is dropped, the
    input left as it was). Returns how many were killed."""
    with _running_lock:
        procs = list(_running)
    for p in procs:
        with contextlib.suppress(ProcessLookupError):
            p.kill()
    return len(procs)


def _rewrite(src: Path, what: str, suffix: str, timeout_s: float, continue_on_error: bool) -> Path:
    """Run ``rerun rrd optimize`` from ``src`` into a sibling file; returns that file."""
    if not src.is_file() or src.stat().st_size == 0:
        raise RepairError(f"{src}: no recording to {what} (missing or empty)")
    tmp = src.with_name(src.name + suffix)
    try:
        res = _optimize(src, tmp, timeout_s, continue_on_error=continue_on_error)
    except subprocess.TimeoutExpired:
        tmp.unlink(missing_ok=True)
        raise RepairError(f"{src}: rerun rrd optimize took longer than {timeout_s} s") from None
    if res.returncode != 0 or not tmp.is_file() or tmp.stat().st_size == 0:
        tmp.unlink(missing_ok=True)
        raise RepairError(
            f"{src}: rerun rrd optimize failed ({res.returncode}): {res.stderr.strip()[-500:]}",
            killed=res.returncode < 0,
        )
    return tmp


def optimize_rrd(path: str | Path, timeout_s: float = 120.0) -> Path:
    """Compact a complete recording in place (written beside it, then renamed over it: a
    failure or a kill leaves the original untouched). Returns ``path``."""
    src = Path(path)
    os.replace(_rewrite(src, "optimize", ".optimizing", timeout_s, continue_on_error=False), src)
    return src


def repair_rrd(path: str | Path, timeout_s: float = 120.0) -> Path:
    """Rewrite ``path`` in place from its readable part; the damaged original is kept
    beside it as ``<name>.damaged``. Returns ``path``."""
    src = Path(path)
    tmp = _rewrite(src, "repair", ".repairing", timeout_s, continue_on_error=True)
    os.replace(src, src.with_name(src.name + ".damaged"))
    os.replace(tmp, src)
    return src
