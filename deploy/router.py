"""The Zenoh router the services connect to, opened from Python (there is no zenohd here).

It listens on loopback only unless another endpoint is configured, with multicast scouting
off: nothing on the network can reach a run unless the user says so.

The supervisor opens it in its own process by default. ``python -m deploy.router --listen
EP [--config FILE]`` runs it as a process of its own (``nao-home run --router-process``), so
that a router crash can be survived: the supervisor restarts it and every client reconnects.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

import zenoh

from shared import keys
from shared.config import DEFAULT_ROUTER_ENDPOINT

ROUTER_SERVICE = "router"


def router_config(listen: list[str], config_file: str | None = None) -> zenoh.Config:
    zc = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    zc.insert_json5("mode", '"router"')
    zc.insert_json5("listen/endpoints", json.dumps(listen))
    zc.insert_json5("connect/endpoints", "[]")
    zc.insert_json5("scouting/multicast/enabled", "false")
    zc.insert_json5("scouting/gossip/enabled", "false")
    return zc


def open_router(listen: list[str], config_file: str | None = None) -> zenoh.Session:
    return zenoh.open(router_config(listen, config_file))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m deploy.router", description=__doc__.splitlines()[0])
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable; default {DEFAULT_ROUTER_ENDPOINT})",
    )
    p.add_argument("--config", metavar="FILE", help="router json5 (credentials, access control)")
    a = p.parse_args(argv)
    if a.config and not Path(a.config).is_file():
        print(f"router: --config: {a.config} not found", file=sys.stderr)
        return 2
    listen = a.listen or [DEFAULT_ROUTER_ENDPOINT]
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        router = open_router(listen, a.config)
    except zenoh.ZError as exc:
        print(f"router: cannot listen on {listen}: {exc}", file=sys.stderr)
        return 1
    try:
        # The router's own session is not filtered by the ACL: its token tells the
        # supervisor (and `nao-home status`) that the router is up.
        token = router.liveliness().declare_token(keys.service_alive(ROUTER_SERVICE))
        print(f"router: listening on {', '.join(listen)}", flush=True)
        while not stop.wait(0.5):
            pass
        token.undeclare()
    finally:
        router.close()
    print("router: stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
