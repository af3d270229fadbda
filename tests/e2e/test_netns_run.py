"""Multi-host: router, sim, agents and registry in four network namespaces (``ip netns``),
joined by veth pairs to a bridge in the router's namespace (addresses 10.200.<n>.0/24 that
exist only inside those namespaces). Every endpoint is explicit and the run is secured
(deploy.security, per-user credentials). The same run is then made on one host over loopback:
same seed, so the ground-truth trajectories must be the same, and hazards are found in both.
Skipped (with the reason) unless root and ``ip netns`` works. Namespaces are removed in a
finally.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deploy.security import make_run_security
from shared.scenario import DEFAULT_SCENARIO, load_scenario
from tests.support import require
from tests.support.procs import REPO, child_env, free_port, processes_mentioning

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

ROBOTS = ["nao1", "nao2"]
DURATION_S = 12
SEED = 7
NET = f"10.200.{os.getpid() % 200 + 20}"  # one /24 per test process
HOSTS = {"router": 1, "sim": 2, "agents": 3, "registry": 4}


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=20)


class Namespaces:
    """``nh<pid>-<role>`` namespaces, a bridge in the router's, one veth pair per other."""

    def __init__(self):
        tag = f"nh{os.getpid() % 100000}"
        self.ns = {role: f"{tag}-{role}" for role in HOSTS}
        self.br = f"{tag}br"
        self.created: list[str] = []

    def addr(self, role: str) -> str:
        return f"{NET}.{HOSTS[role]}"

    def up(self) -> None:
        for ns in self.ns.values():
            _ip("netns", "add", ns)
            self.created.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        r = self.ns["router"]
        _ip("-n", r, "link", "add", self.br, "type", "bridge")
        _ip("-n", r, "addr", "add", f"{self.addr('router')}/24", "dev", self.br)
        _ip("-n", r, "link", "set", self.br, "up")
        for i, role in enumerate(h for h in HOSTS if h != "router"):
            ns, a, b = self.ns[role], f"v{os.getpid() % 100000}a{i}", f"v{os.getpid() % 100000}b{i}"
            _ip("link", "add", a, "type", "veth", "peer", "name", b)
            _ip("link", "set", a, "netns", r)
            _ip("link", "set", b, "netns", ns)
            _ip("-n", r, "link", "set", a, "master", self.br)
            _ip("-n", r, "link", "set", a, "up")
            _ip("-n", ns, "addr", "add", f"{self.addr(role)}/24", "dev", b)
            _ip("-n", ns, "link", "set", b, "up")

    def down(self) -> None:
        for ns in self.created:  # deleting a namespace deletes its veth ends too
            with contextlib.suppress(subprocess.CalledProcessError):
                _ip("netns", "del", ns)


@pytest.fixture(scope="module")
def netns():
    require(os.geteuid() == 0, "network namespaces need root")
    nets = Namespaces()
    try:
        nets.up()
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        nets.down()
        msg = getattr(exc, "stderr", "") or exc
        require(False, f"ip netns is not usable here: {msg}")
    try:
        yield nets
    finally:
        nets.down()
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert not any(ns in left for ns in nets.ns.values()), left


def _run(out: Path, endpoint: str, listen: str, prefix) -> dict:
    """Router, registry, agents, then sim; wait for the sim; stop the rest with SIGTERM."""
    out.mkdir(parents=True)
    (out / "logs").mkdir()
    sc = load_scenario(DEFAULT_SCENARIO)
    (out / "scenario.toml").write_text(sc.to_toml())
    sec = make_run_security(out / "secrets", out, ROBOTS, endpoint)
    procs: dict[str, subprocess.Popen] = {}

    def start(name: str, role: str, user: str | None, *args: str) -> None:
        z = (
            []
            if user is None
            else ["--connect", endpoint, "--zenoh-config", str(sec.client_configs[user])]
        )
        log = open(out / "logs" / f"{name}.log", "w")  # noqa: SIM115 - the child owns it
        procs[name] = subprocess.Popen(
            [*prefix(role), sys.executable, "-m", *args, *z],
            cwd=REPO,
            env=child_env(),
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )

    try:
        start(
            "router",
            "router",
            None,
            "deploy.router",
            "--listen",
            listen,
            "--config",
            str(sec.router_config),
        )
        start(
            "registry",
            "registry",
            "hazard_registry",
            "services.hazard_registry",
            "--out-dir",
            str(out),
        )
        for rid in ROBOTS:
            (out / f"plan_{rid}.toml").write_text(sc.plan(rid).to_toml())
            start(
                f"agent_{rid}",
                "agents",
                f"agent-{rid}",
                "services.robot_agent",
                "--robot-id",
                rid,
                "--plan",
                str(out / f"plan_{rid}.toml"),
                "--out-dir",
                str(out),
            )
        start(
            "sim",
            "sim",
            "sim",
            "services.sim",
            "--scenario",
            str(out / "scenario.toml"),
            "--robots",
            str(len(ROBOTS)),
            "--seed",
            str(SEED),
            "--duration",
            str(DURATION_S),
            "--out-dir",
            str(out),
            "--resolution",
            "320x240",
        )
        assert procs["sim"].wait(900) == 0, (out / "logs" / "sim.log").read_text()[-3000:]
        for rid in ROBOTS:  # agents end on the sim's final tick by themselves
            with contextlib.suppress(subprocess.TimeoutExpired):
                procs[f"agent_{rid}"].wait(60)
    finally:
        for name in ["sim", *[f"agent_{r}" for r in ROBOTS], "registry", "router"]:
            p = procs.get(name)
            if p is not None and p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(5)
    return {name: p.returncode for name, p in procs.items()}


@pytest.fixture(scope="module")
def runs(netns, tmp_path_factory):
    base = tmp_path_factory.mktemp("netns")
    ep = f"tcp/{netns.addr('router')}:7447"
    multi = _run(base / "multi", ep, ep, lambda role: ["ip", "netns", "exec", netns.ns[role]])
    local_ep = f"tcp/127.0.0.1:{free_port()}"
    single = _run(base / "single", local_ep, local_ep, lambda role: [])
    return base, multi, single


def _truth(path: Path) -> np.ndarray:
    return np.loadtxt(path)


def test_multi_host_run_completes_with_the_same_results_as_one_host(runs):
    base, multi, single = runs
    assert all(code == 0 for code in multi.values()), multi
    assert all(code == 0 for code in single.values()), single
    m_sim = json.loads((base / "multi" / "sim_stats.json").read_text())
    s_sim = json.loads((base / "single" / "sim_stats.json").read_text())
    assert m_sim["lockstep_timeouts"] == 0 and s_sim["lockstep_timeouts"] == 0
    assert m_sim["sim_time_s"] == pytest.approx(DURATION_S)
    for rid in ROBOTS:
        a = _truth(base / "multi" / f"truth_{rid}.tum")
        b = _truth(base / "single" / f"truth_{rid}.tum")
        assert a.shape == b.shape and len(a) >= DURATION_S * 10
        assert np.abs(a - b).max() < 1e-6, f"{rid}: truth differs by {np.abs(a - b).max()}"
        path_m = np.linalg.norm(np.diff(a[:, 1:3], axis=0), axis=1).sum()
        turned_rad = np.abs(np.diff(np.unwrap(2 * np.arctan2(a[:, 6], a[:, 7])))).sum()
        # 12 s is short: a robot may spend it turning towards its first frontier.
        assert path_m > 0.3 or turned_rad > 1.0, (
            f"{rid} did not move ({path_m:.2f} m, {turned_rad:.2f} rad)"
        )
    m_h = json.loads((base / "multi" / "hazards.json").read_text())
    s_h = json.loads((base / "single" / "hazards.json").read_text())
    assert m_h, "no hazard found across namespaces"
    assert sorted(h["hazard_type"] for h in m_h) == sorted(h["hazard_type"] for h in s_h)
    for rid in ROBOTS:
        stats = json.loads((base / "multi" / f"agent_{rid}_stats.json").read_text())
        assert stats["alerts_unacked"] == 0, stats


def test_services_really_ran_inside_the_namespaces(runs, netns):
    base, _, _ = runs
    # The router's listen address exists only inside the router's namespace.
    host = subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True).stdout
    assert netns.addr("router") not in host
    log = (base / "multi" / "logs" / "router.log").read_text()
    assert f"listening on tcp/{netns.addr('router')}:7447" in log
    assert processes_mentioning(str(base)) == []
