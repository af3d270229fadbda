"""The sim in lockstep under the run's access control (deploy.security): the supervisor's
router denies by default, so this checks that the sim's keys and the ACL fit together.

Zenoh 1.10 publishers drop samples when they know of no matching subscriber, and they learn
of subscribers from ``declare_subscriber`` messages the router sends them (egress). The ACL
must therefore allow ``declare_subscriber`` in egress on each role's publish keys, and a
subscriber's key expression must lie within the publisher's allowed keys (the sim subscribes
to each robot's exact ``cmd`` key for that reason)."""

from __future__ import annotations

import json

import pytest
import zenoh

from deploy import router as router_mod
from deploy import security
from shared.scenario import REPO_ROOT, load_scenario
from tests.support.fake_agent import FakeAgent, free_port, start_sim, stop

pytestmark = pytest.mark.integration


BIG_HOME = REPO_ROOT / "scenarios" / "big_home.toml"


@pytest.mark.parametrize("n_robots", [2, 8])
def test_lockstep_under_the_run_acl(tmp_path, n_robots):
    """The ACL's roles are made per robot id: 8 robots (from the 8-start scenario) work too."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    ids = [r.id for r in load_scenario(BIG_HOME).robots[:n_robots]]
    sec = security.make_run_security(tmp_path / "secrets", tmp_path, ids, ep)
    out = tmp_path / "out"
    with router_mod.open_router([ep], str(sec.router_config)):
        sessions = [
            zenoh.open(zenoh.Config.from_file(str(sec.client_configs[f"agent-{r}"]))) for r in ids
        ]
        agents = [FakeAgent(s, r) for s, r in zip(sessions, ids, strict=True)]
        cfg = tmp_path / "sim.toml"
        # The sim's default timeout: an ACL that drops the commands makes every tick time out,
        # while the fake agents answer from a thread of this (long-lived, busy) test process,
        # which stalled once for ~0.5 s in a full suite run.
        cfg.write_text("[sim]\ncommand_timeout_s = 2.0\n")
        proc = start_sim(
            port,
            "--duration",
            "1",
            "--config",
            str(cfg),
            "--resolution",
            "160x120",
            "--scenario",
            str(BIG_HOME),
            "--robots",
            str(n_robots),
            "--zenoh-config",
            str(sec.client_configs["sim"]),
            "--out-dir",
            str(out),
        )
        try:
            proc.wait(60)  # at worst 20 timeouts of 2 s
            final = agents[0].final.wait(5)
        finally:
            stop(proc)
            for a in agents:
                a.close()
            for s in sessions:
                s.close()
    assert all(len(a.clocks) == 21 for a in agents), (
        "the agents do not receive the sim's clock under the ACL"
    )
    assert all((4, "camera") in a.sensors for a in agents), "an agent got no camera"
    assert final and proc.returncode == 0
    stats = json.loads((out / "sim_stats.json").read_text())
    assert stats["lockstep_timeouts"] == 0, (
        "the sim does not receive the agents' commands under the ACL"
    )
    assert stats["robots"] == ids and all((out / f"truth_{r}.tum").is_file() for r in ids)
