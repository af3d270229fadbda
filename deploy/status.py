"""``nao-home status``: which services and robots of a running system are alive (liveliness)."""

from __future__ import annotations

import argparse
import sys

from shared import keys
from shared.config import DEFAULT_ROUTER_ENDPOINT, ZenohConfig
from shared.session import open_session


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="nao-home status", description=__doc__)
    p.add_argument("--connect", default=DEFAULT_ROUTER_ENDPOINT, help="router endpoint")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for answers")
    a = p.parse_args(argv)
    try:
        session = open_session(ZenohConfig(connect=[a.connect]), timeout_s=a.timeout)
    except ConnectionError as exc:
        print(f"nao-home status: {exc}", file=sys.stderr)
        return 1
    try:
        alive = []
        for key in (keys.service_alive_all(), keys.alive_all()):
            for reply in session.liveliness().get(key, timeout=a.timeout):
                if reply.ok is not None:
                    alive.append(str(reply.ok.key_expr))
    finally:
        session.close()
    if not alive:
        print("nothing alive")
        return 1
    for k in sorted(alive):
        print(f"alive  {k}")
    return 0
