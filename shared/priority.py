"""Scheduling priority of a whole service process, Linux only (a no-op elsewhere).

With scheduler autogroups on (the default on most distributions, and on this machine) the
kernel shares the CPU between sessions first, and a thread's niceness only weighs against
the threads of its own session. The supervisor starts every service as the leader of a
session of its own, so what orders the services against each other is the niceness of each
session's group (``/proc/self/autogroup``), not of their threads.
"""

from __future__ import annotations

import os
from pathlib import Path

AUTOGROUP = Path("/proc/self/autogroup")


def lower_session_group(nice: int, autogroup: Path = AUTOGROUP) -> bool:
    """Give this session's scheduler group the niceness ``nice`` (0-19); True if it was set.
    Only done when this process leads its session (as under the supervisor): a service
    started from a shell would lower the shell's whole session. Raising a priority (a
    negative value) needs privileges and is not attempted."""
    if nice <= 0 or not hasattr(os, "getsid") or os.getsid(0) != os.getpid():
        return False
    if not autogroup.is_file():
        return False
    try:
        autogroup.write_text(f"{min(19, nice)}\n")
    except OSError:  # autogroups off, or not allowed: the process runs as it is
        return False
    return True
