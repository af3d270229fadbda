"""benchmarks/fleet_scenario.py: the scaling curve's home holds 32 valid robot starts, apart."""

from __future__ import annotations

import math

from benchmarks.fleet_scenario import with_starts
from shared.scenario import REPO_ROOT, load_scenario


def test_the_committed_fleet_home_has_32_starts_apart():
    sc = load_scenario(REPO_ROOT / "scenarios" / "fleet_32.toml")  # validates reach, clearance
    starts = [r.start_m for r in sc.robots]
    assert len(starts) == 32
    assert min(math.dist(a, b) for i, a in enumerate(starts) for b in starts[i + 1 :]) >= 0.85


def test_too_many_starts_are_refused():
    base = load_scenario(REPO_ROOT / "scenarios" / "default_home.toml")
    try:
        with_starts(base, 200)
    except ValueError as exc:
        assert "starts fit" in str(exc)
    else:
        raise AssertionError("200 starts fitted a two-room home")
