"""The suite's environment and shared fixtures.

Set before any test module imports MuJoCo or Rerun, and inherited by every child process:
headless EGL rendering, no Rerun analytics, and this checkout on the children's PYTHONPATH
(so ``python -m services.x`` runs this tree whatever the caller's directory)."""

from __future__ import annotations

import os

import pytest

from tests.support.procs import REPO, free_port
from tests.support.router import endpoint, open_client, zenoh_router

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["RERUN_ANALYTICS"] = "0"
_path = os.environ.get("PYTHONPATH", "")
if str(REPO) not in _path.split(os.pathsep):
    os.environ["PYTHONPATH"] = str(REPO) + (os.pathsep + _path if _path else "")


@pytest.fixture
def router_port():
    """The port of an in-process router on 127.0.0.1 (multicast scouting off), for one test."""
    port = free_port()
    with zenoh_router(port):
        yield port


@pytest.fixture
def router_endpoint(router_port) -> str:
    """The same router as ``tcp/127.0.0.1:<port>``."""
    return endpoint(router_port)


@pytest.fixture
def router_client(router_port):
    """A client session of that router."""
    with open_client(router_port) as session:
        yield session
