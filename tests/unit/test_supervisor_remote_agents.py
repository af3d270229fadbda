"""The supervisor's ``--remote-agents``: an agent that runs on another machine gets its plan
and credentials like any other, is not started here, and its command line names them."""

from __future__ import annotations

import json

import pytest

from deploy.supervisor import Supervisor, SupervisorConfig
from shared.codec import DecodeError
from shared.scenario import ScenarioError


def test_a_remote_agent_is_prepared_but_not_started(tmp_path):
    cfg = SupervisorConfig(
        out=str(tmp_path), robots=2, router_endpoint="tcp/10.0.0.1:7447", remote_agents=("nao2",)
    )
    sup = Supervisor(cfg)
    sup.prepare()
    names = [c.name for c in sup.children]
    assert "agent-nao1" in names and "agent-nao2" not in names
    cmd = sup.remote_commands["nao2"]
    assert "--robot-id nao2" in cmd and "--connect tcp/10.0.0.1:7447" in cmd
    assert (tmp_path / "plan_nao2.toml").is_file()
    creds = tmp_path / "secrets" / "agent-nao2.json5"
    assert str(creds) in cmd and "--zenoh-config agent-nao2.json5" in cmd
    # Its credentials are its own user's, dialling the router's endpoint.
    conf = json.loads(creds.read_text())
    assert conf["connect"]["endpoints"] == ["tcp/10.0.0.1:7447"]
    assert conf["transport"]["auth"]["usrpwd"]["user"] == "agent-nao2"


def test_remote_agents_need_a_reachable_router_and_known_ids(tmp_path):
    with pytest.raises(DecodeError, match="remote_agents"):
        SupervisorConfig(remote_agents=("nao2",))  # the router on loopback only
    cfg = SupervisorConfig(
        out=str(tmp_path), router_endpoint="tcp/10.0.0.1:7447", remote_agents=("nao9",)
    )
    with pytest.raises(ScenarioError, match="nao9"):
        Supervisor(cfg).prepare()
