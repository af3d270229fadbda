"""A free TCP port on a loopback address, for a server started right after (the viewer's live
stream, the headless screenshot viewer, the routers of tests and benchmarks)."""

from __future__ import annotations

import socket

LOOPBACK = "127.0.0.1"


def free_port(host: str = LOOPBACK) -> int:
    """A port the OS has just handed out on ``host`` (free now; a race is possible, not likely)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]
