"""The supervisor's liveliness tracker over Zenoh on loopback: it sees a remote agent's token
come and go, and ``wait_gone`` (what the stop waits on before the registry stops, so that a
remote agent's last alerts are acknowledged) returns the tokens still up at its deadline
and nothing once they are gone."""

from __future__ import annotations

import threading

from deploy.supervisor import Liveliness
from shared import keys
from tests.support.procs import free_port
from tests.support.router import zenoh_client, zenoh_router


def test_wait_gone_waits_for_a_remote_agents_token():
    port = free_port()
    with zenoh_router(port) as router, zenoh_client(port) as agent:
        live = Liveliness(router)
        key = keys.alive("nao3")
        token = agent.liveliness().declare_token(key)
        assert live.wait(key, 10.0)
        assert live.wait_gone([key], 0.3) == [key]  # still up: returned at the deadline
        gone = threading.Event()

        def leave() -> None:
            token.undeclare()
            gone.set()

        threading.Thread(target=leave).start()
        assert live.wait_gone([key, keys.alive("nao4")], 10.0) == []
        assert gone.is_set() and not live.is_alive(key)
        for sub in live._subs:
            sub.undeclare()
