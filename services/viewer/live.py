"""``--live``: the recording is also served over gRPC on 127.0.0.1, for a Rerun viewer to open.

The viewer service hosts Rerun's gRPC proxy in its own process (``rr.GrpcServerSink`` bound to
loopback; ``rr.serve_grpc`` and ``rr.spawn`` would bind 0.0.0.0) next to the file sink, so the
file is written exactly as without ``--live``. The proxy keeps the stream in memory (up to a
limit) so a viewer that connects late still gets the whole run. A person opens it with
``rerun --connect <url>`` (native) or ``rerun --web-viewer --bind 127.0.0.1 <url>`` (browser;
through an SSH tunnel on a remote machine). Nothing here needs a display.

The URL is written beside the recording (``live_url.txt``) for the supervisor to print.
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

from shared.net import free_port

LOOPBACK = "127.0.0.1"
LOOPBACK_HEX = "0100007F"  # 127.0.0.1 as /proc/net/tcp writes it
URL_FILE = "live_url.txt"


class LiveError(RuntimeError):
    """The live server did not come up (port taken, or not bound to loopback only)."""


def listening_addresses(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp{,6}) with a socket LISTENing on ``port``:
    ``0100007F`` is 127.0.0.1, ``00000000`` is every interface. Linux only; [] elsewhere."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            addr, _, hex_port = f[1].partition(":")
            if f[3] == "0A" and int(hex_port, 16) == port:  # 0A: TCP_LISTEN
                found.append(addr)
    return found


def _wait_listening(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((LOOPBACK, port), timeout=0.5):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise LiveError(f"nothing listens on {LOOPBACK}:{port}") from None
            time.sleep(0.05)  # the server thread binds right after set_sinks


def live_sink(port: int, memory_limit: str):
    """A ``rr.GrpcServerSink`` on 127.0.0.1:``port`` (0: a free one). The port must be free:
    Rerun reports a failed bind only in its log, so it is checked here first."""
    port = port or free_port()
    with socket.socket() as s:
        try:
            s.bind((LOOPBACK, port))
        except OSError as exc:
            raise LiveError(f"port {port} is taken: {exc}") from None
    import rerun as rr  # here: the supervisor reads the URL file without loading Rerun

    return rr.GrpcServerSink(bind_ip=LOOPBACK, port=port, server_memory_limit=memory_limit)


def port_of(url: str) -> int:
    """``rerun+http://127.0.0.1:PORT/proxy`` -> PORT."""
    return int(url.rsplit(":", 1)[1].split("/", 1)[0])


def check_serving(url: str, timeout_s: float = 5.0) -> None:
    """After ``set_sinks``: the server listens, and on loopback only."""
    port = port_of(url)
    _wait_listening(port, timeout_s)
    wide = [a for a in listening_addresses(port) if a != LOOPBACK_HEX]
    if wide:
        raise LiveError(f"port {port} is bound beyond loopback: {wide}")


def url_file(out_path: str | Path) -> Path:
    return Path(out_path).with_name(URL_FILE)


def write_url(out_path: str | Path, url: str) -> Path:
    path = url_file(out_path)
    path.write_text(url + "\n")
    return path


def how_to_open(url: str) -> str:
    """What to tell a person: the URL and the two ways to look at it."""
    return (
        f"live recording at {url} (127.0.0.1 only) -- open it with `rerun --connect {url}`"
        f" or in a browser: `rerun --web-viewer --bind 127.0.0.1 {url}`"
    )


def read_hint(out_path: str | Path) -> str | None:
    """The line to print for a running viewer's live stream, or None if it serves none."""
    try:
        url = url_file(out_path).read_text().strip()
    except OSError:
        return None
    return how_to_open(url) if url else None
