"""The README's scaling table (Speed, issue #22) is the record it cites,
docs/sim_speed_scaling.json, number for number: a figure edited by hand, or a record
replaced without the table, fails here."""

from __future__ import annotations

import json
import re

import pytest

from tests.support.procs import REPO


def test_readme_scaling_table_is_the_record_it_cites():
    readme = (REPO / "README.md").read_text()
    doc = json.loads((REPO / "docs" / "sim_speed_scaling.json").read_text())
    recs = {r["robots"]: r for r in doc["records"] if r.get("mode") == "lockstep"}
    rows = re.findall(r"^\| (\d+) \| ([\d.]+) \| (\d+) \| (\d+) \(", readme, re.M)
    assert len(rows) >= 6, "the README's scaling table was not found"
    for robots, rtf, agent_ms, sim_ms in rows:
        rec = recs[int(robots)]
        assert float(rtf) == pytest.approx(rec["rtf"], abs=0.006), robots
        agent = [v for k, v in rec["cpu_ms_per_sim_s"].items() if k.startswith("robot_agent")]
        assert int(agent_ms) == pytest.approx(sum(agent) / len(agent), abs=1.0), robots
        assert int(sim_ms) == pytest.approx(rec["cpu_ms_per_sim_s"]["sim"], abs=1.0), robots
