"""The supervisor's ``--lose-agents``: a crashed agent past its restart limit is left dead and
the run goes on while a teammate lives; the loss is written for the metrics."""

from __future__ import annotations

import json

from deploy.supervisor import Child, Supervisor, SupervisorConfig


def _sup(tmp_path, lose: bool) -> Supervisor:
    sup = Supervisor(SupervisorConfig(out=str(tmp_path), lose_agents=lose, max_restarts=0))
    (tmp_path / "logs").mkdir(exist_ok=True)
    sup.children = [
        Child(name, [], f"home/robot/{name}/alive", tmp_path / f"{name}.log")
        for name in ("agent-nao1", "agent-nao2", "team_map")
    ]
    sup.sim_t_s = 42.5
    return sup


def test_an_agent_is_lost_while_a_teammate_lives(tmp_path):
    sup = _sup(tmp_path, lose=True)
    a1, a2, tm = sup.children
    assert sup._lose(a1, -9)
    assert a1.finished
    assert json.loads((tmp_path / "lost_robots.json").read_text()) == {"nao1": 42.5}
    assert not sup._lose(a2, -9)  # the last agent: the run is given up as before
    assert not sup._lose(tm, 1)  # only agents are ever lost


def test_without_the_flag_nothing_is_lost(tmp_path):
    sup = _sup(tmp_path, lose=False)
    assert not sup._lose(sup.children[0], -9)
    assert not (tmp_path / "lost_robots.json").exists()
