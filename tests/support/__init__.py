"""Test helpers, kept out of the production packages: real processes (``procs``), in-process
routers and clients (``router``), the sim's fake agent (``fake_agent``), the registry as a
subprocess (``registry_harness``) and a painter of synthetic camera images (``synthetic``).
Benchmarks may import them too.

``require`` is the one way a test skips for a missing world (a renderer, a driver, a tool, a
data set): under CI (``CI=true``, where the world is provisioned) it fails instead, so a
broken CI machine cannot pass by skipping."""

from __future__ import annotations

import os

import pytest


def in_ci() -> bool:
    return os.environ.get("CI") == "true"


def require(condition: object, reason: str) -> None:
    """Skip the test unless ``condition`` holds; under ``CI=true`` fail it instead."""
    if condition:
        return
    if in_ci():
        pytest.fail(f"CI=true and {reason}", pytrace=False)
    pytest.skip(reason)
