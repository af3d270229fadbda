"""Zenoh on loopback for tests: an in-process router on a port (multicast scouting off, as
``deploy.router`` opens it), plain clients of it, and a router with a run's credentials and
access control."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import zenoh

from deploy.router import open_router as _open_router


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def open_router(port: int) -> zenoh.Session:
    """A router listening on 127.0.0.1:<port> only; the caller closes it."""
    return _open_router([endpoint(port)])


def client_config(port: int) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("client"))
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint(port)]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return cfg


def open_client(port: int) -> zenoh.Session:
    """A client of the router on <port> (fails at once if it is not up); the caller closes it."""
    return zenoh.open(client_config(port))


@contextlib.contextmanager
def zenoh_router(port: int):
    """An in-process router on 127.0.0.1:<port>, multicast scouting off."""
    router = open_router(port)
    try:
        yield router
    finally:
        router.close()


@contextlib.contextmanager
def zenoh_client(port: int):
    """A client session as the services open it (retrying while the router comes up)."""
    from shared.config import ZenohConfig
    from shared.session import open_session

    session = open_session(ZenohConfig(connect=[endpoint(port)]))
    try:
        yield session
    finally:
        session.close()


@contextlib.contextmanager
def secured_router(tmp_path: Path, robots: list[str], endpoint: str, tls=None):
    """A router with a run's credentials and access control on ``endpoint`` (tcp/ or, with
    ``tls`` certificates, tls/); yields (security, session(user), endpoint), where
    ``session(user)`` opens (once) a client logged in as that service's user."""
    from deploy.security import make_run_security

    sec = make_run_security(tmp_path / "secrets", tmp_path, robots, endpoint, tls)
    router = _open_router([endpoint], str(sec.router_config))
    sessions: dict[str, zenoh.Session] = {}

    def session(user: str) -> zenoh.Session:
        if user not in sessions:
            sessions[user] = zenoh.open(zenoh.Config.from_file(str(sec.client_configs[user])))
        return sessions[user]

    try:
        yield sec, session, endpoint
    finally:
        for s in sessions.values():
            s.close()
        router.close()
