"""A fleet over several hosts (issue #22): the supervisor with every agent remote in a core
network namespace (router, sim, registry, team map), four agents on four other namespaces,
each started with the command line the supervisor prints for it, Zenoh's shared memory off
on the agents' side so that every byte crosses a link. Asserts that the run completes in
lockstep, that each agent's link carried its camera (a raw frame every 0.1 sim s) and its
own traffic back, and that no alert was left unacknowledged. Skipped (with the reason)
unless root with ``ip`` and ``nft``."""

from __future__ import annotations

import json

import pytest

from benchmarks.fleet_net import run_fleet
from tests.support import require
from tests.support.netbed import NetBed

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

ROBOTS, HOSTS, DURATION_S = 4, 4, 5.0


def test_four_agents_on_four_hosts_run_with_their_traffic_on_the_links(tmp_path):
    why = NetBed.usable()
    require(why is None, why or "")
    rec = run_fleet(tmp_path, ROBOTS, HOSTS, DURATION_S)
    assert rec["supervisor_exit"] == 0 and set(rec["agent_exits"].values()) == {0}, rec
    assert rec["lockstep_timeouts"] == 0 and rec["sim_s"] == pytest.approx(DURATION_S)
    cam = rec["camera_B_per_robot_per_sim_s"]
    for host, h in rec["per_host"].items():
        assert len(h["robots"]) == 1, (host, h)
        # The frames crossed the link (shared memory would have skipped it), and not many
        # times over: 0.9-1.5 camera streams down, its own poses, maps and acks up.
        assert 0.9 * cam < h["per_robot_received_B_per_sim_s"] < 1.5 * cam, (host, h)
        assert 1e3 < h["per_robot_sent_B_per_sim_s"] < 0.5 * cam, (host, h)
    for i in range(ROBOTS):
        stats = json.loads((tmp_path / "run" / f"agent_nao{i + 1}_stats.json").read_text())
        assert stats["alerts_unacked"] == 0 and stats["camera_frames"] >= DURATION_S * 9
