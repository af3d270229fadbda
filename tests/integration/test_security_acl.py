"""The run's security (deploy.security) proven at the receiver: a router opened with the
run's config, every user connected with its own credentials file, and each denial checked
where it matters, on a subscriber that would otherwise get the sample.

A Zenoh sender is never told that a put was denied, so every "nothing arrived" is closed by
a sentinel: a sample that the same sender may send on the same link and that is sent after
the forbidden one. The router handles a link's messages in order, so once the sentinel has
arrived, a forwarded forbidden sample would have arrived before it.
"""

from __future__ import annotations

import json
import stat
import threading
import time

import pytest
import zenoh

from shared import keys
from tests.support.procs import free_port
from tests.support.router import secured_router

pytestmark = pytest.mark.integration

ROBOTS = ["nao1", "nao2"]


class Inbox:
    """Samples received by one subscriber, with a bounded wait for a given key."""

    def __init__(self, session: zenoh.Session, key_expr: str):
        self.cv = threading.Condition()
        self.got: list[tuple[str, bytes]] = []
        self.sub = session.declare_subscriber(key_expr, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self.cv:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes()))
            self.cv.notify_all()

    def keys(self) -> list[str]:
        with self.cv:
            return [k for k, _ in self.got]

    def wait_for(self, key: str, payload: bytes | None = None, timeout_s: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.cv:
            while not any(k == key and (payload is None or p == payload) for k, p in self.got):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cv.wait(left)
            return True


@pytest.fixture
def run(tmp_path):
    with secured_router(tmp_path, ROBOTS, f"tcp/127.0.0.1:{free_port()}") as r:
        yield r


def _settle(session: zenoh.Session, key_expr: str, inbox: Inbox, timeout_s: float = 10.0):
    """Put on an allowed key until the subscriber has it: declarations have propagated."""
    deadline = time.monotonic() + timeout_s
    n = 0
    while time.monotonic() < deadline:
        n += 1
        body = f"settle-{n}".encode()
        session.put(key_expr, body)
        if inbox.wait_for(key_expr, body, timeout_s=0.2):
            return
    pytest.fail(f"nothing arrived on the allowed key {key_expr}")


def test_files_are_private_and_operator_config_is_in_the_run_folder(run, tmp_path):
    sec, _, ep = run
    assert stat.S_IMODE((tmp_path / "secrets").stat().st_mode) == 0o700
    for path in [
        sec.router_config,
        *sec.client_configs.values(),
        tmp_path / "secrets" / "credentials.txt",
    ]:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    assert sec.operator_config == tmp_path / "zenoh-operator.json5"
    cfg = json.loads(sec.operator_config.read_text())
    assert cfg["connect"]["endpoints"] == [ep]
    assert cfg["transport"]["auth"]["usrpwd"]["user"] == "operator"
    router = json.loads(sec.router_config.read_text())
    assert router["access_control"]["default_permission"] == "deny"


def test_forged_hazard_from_an_agent_never_reaches_a_subscriber(run):
    _, session, _ = run
    viewer = Inbox(session("viewer"), keys.hazards_all())
    viewer_pose = Inbox(session("viewer"), keys.pose_all())
    operator = Inbox(session("operator"), keys.hazards_all())
    agent = session("agent-nao1")
    registry = session("hazard_registry")
    _settle(registry, keys.hazard("h_real"), viewer)  # the registry's hazards do arrive
    assert operator.wait_for(keys.hazard("h_real"))
    _settle(agent, keys.pose("nao1"), viewer_pose)
    for i in range(20):
        agent.put(keys.hazard("h_forged"), f"forged-{i}".encode())
        agent.delete(keys.hazard("h_real"))
    agent.put(keys.pose("nao1"), b"sentinel")
    assert viewer_pose.wait_for(keys.pose("nao1"), b"sentinel")
    registry.put(keys.hazard("h_real"), b"sentinel")  # the viewer's hazard link is in order too
    assert viewer.wait_for(keys.hazard("h_real"), b"sentinel")
    assert operator.wait_for(keys.hazard("h_real"), b"sentinel")
    assert keys.hazard("h_forged") not in viewer.keys() + operator.keys()
    assert all(p.startswith(b"settle") or p == b"sentinel" for _, p in viewer.got), viewer.got


def test_agent_subscribed_to_truth_receives_nothing_while_the_viewer_does(run):
    _, session, _ = run
    spy_truth = Inbox(session("agent-nao1"), keys.truth_all())
    spy_clock = Inbox(session("agent-nao1"), keys.clock())
    viewer = Inbox(session("viewer"), keys.truth_all())
    sim = session("sim")
    _settle(sim, keys.truth_pose("nao1"), viewer)
    _settle(sim, keys.clock(), spy_clock)  # the agent's session is up and receives
    for i in range(50):
        sim.put(keys.truth_pose("nao1"), f"truth-{i}".encode())
        sim.put(keys.truth_objects(), f"objects-{i}".encode())
    sim.put(keys.clock(), b"sentinel")
    assert spy_clock.wait_for(keys.clock(), b"sentinel")
    assert viewer.wait_for(keys.truth_pose("nao1"), b"truth-49")
    assert viewer.wait_for(keys.truth_objects(), b"objects-49")
    assert spy_truth.got == []


def test_agent_reads_its_own_robots_sensors_and_not_another_robots(run):
    _, session, _ = run
    spy = Inbox(session("agent-nao1"), keys.sensors_of("nao2"))
    own = Inbox(session("agent-nao1"), keys.sensors_of("nao1"))
    nao2 = Inbox(session("agent-nao2"), keys.sensors_of("nao2"))
    sim = session("sim")
    _settle(sim, keys.sensor("nao1", "camera"), own)  # nao1's own sensors do arrive
    _settle(sim, keys.sensor("nao2", "camera"), nao2)  # and nao2's reach nao2
    for i in range(20):
        for kind in ("imu", "sonar", "odometry", "camera"):
            sim.put(keys.sensor("nao2", kind), f"nao2-{kind}-{i}".encode())
    sim.put(keys.sensor("nao1", "camera"), b"sentinel")
    assert own.wait_for(keys.sensor("nao1", "camera"), b"sentinel")
    assert nao2.wait_for(keys.sensor("nao2", "camera"), b"nao2-camera-19")
    assert spy.got == []


def test_agent_cannot_command_or_alert_for_another_robot(run):
    _, session, _ = run
    sim_cmd2 = Inbox(session("sim"), keys.cmd("nao2"))
    sim_cmd1 = Inbox(session("sim"), keys.cmd("nao1"))
    registry = Inbox(session("hazard_registry"), keys.alert_all())
    nao1 = session("agent-nao1")
    _settle(nao1, keys.cmd("nao1"), sim_cmd1)
    _settle(nao1, keys.alert("nao1"), registry)
    _settle(session("agent-nao2"), keys.cmd("nao2"), sim_cmd2)  # nao2's own commands do arrive
    n2 = len(sim_cmd2.got)
    for i in range(20):
        nao1.put(keys.cmd("nao2"), f"hijack-{i}".encode())
        nao1.put(keys.alert("nao2"), f"fake-alert-{i}".encode())
        nao1.put(keys.log("nao2"), b"fake log")
    nao1.put(keys.cmd("nao1"), b"sentinel")
    nao1.put(keys.alert("nao1"), b"sentinel")
    assert sim_cmd1.wait_for(keys.cmd("nao1"), b"sentinel")
    assert registry.wait_for(keys.alert("nao1"), b"sentinel")
    assert len(sim_cmd2.got) == n2, sim_cmd2.got[n2:]
    assert keys.alert("nao2") not in registry.keys()  # noqa: SIM118 - an Inbox, no dict


def test_operator_reads_everything_and_publishes_nothing(run):
    _, session, _ = run
    op = session("operator")
    seen = Inbox(op, f"{keys.ROOT}/**")
    sim_cmd = Inbox(session("sim"), keys.cmd("nao1"))
    viewer = Inbox(session("viewer"), keys.hazards_all())
    agent_clock = Inbox(session("agent-nao1"), keys.clock())
    registry = session("hazard_registry")
    answers = []

    def on_query(q: zenoh.Query) -> None:
        answers.append(str(q.key_expr))
        q.reply(keys.hazard("h1"), b"{}")

    qbl = registry.declare_queryable(keys.hazards_all(), on_query)
    _settle(session("agent-nao1"), keys.cmd("nao1"), sim_cmd)
    _settle(registry, keys.hazard("h1"), viewer)
    _settle(session("sim"), keys.clock(), agent_clock)
    assert seen.wait_for(keys.clock()) and seen.wait_for(keys.cmd("nao1"))  # it reads all
    for i in range(20):
        op.put(keys.cmd("nao1"), f"op-cmd-{i}".encode())
        op.put(keys.hazard("h1"), f"op-hazard-{i}".encode())
        op.put(keys.clock(), f"op-clock-{i}".encode())
    # The operator's query is handled after its puts; its reply proves they were routed.
    replies = [r for r in op.get(keys.hazards_all(), timeout=10.0) if r.ok is not None]
    assert [str(r.ok.key_expr) for r in replies] == [keys.hazard("h1")]
    registry.put(keys.hazard("h1"), b"sentinel")
    session("sim").put(keys.clock(), b"sentinel")
    session("agent-nao1").put(keys.cmd("nao1"), b"sentinel")
    assert viewer.wait_for(keys.hazard("h1"), b"sentinel")
    assert agent_clock.wait_for(keys.clock(), b"sentinel")
    assert sim_cmd.wait_for(keys.cmd("nao1"), b"sentinel")
    for inbox in (viewer, agent_clock, sim_cmd):
        assert not [p for _, p in inbox.got if p.startswith(b"op-")], inbox.got
    qbl.undeclare()


def test_team_map_reads_grids_and_poses_and_alone_publishes_the_map(run):
    _, session, _ = run
    tm = session("team_map")
    grids = Inbox(tm, keys.grid_all())
    poses = Inbox(tm, keys.pose_all())
    viewer = Inbox(session("viewer"), keys.team_map())
    operator = Inbox(session("operator"), keys.team_map())
    registry_view = Inbox(session("viewer"), keys.hazards_all())
    agent_pose = Inbox(session("viewer"), keys.pose_all())
    agent = session("agent-nao1")
    _settle(agent, keys.grid("nao1"), grids)  # it reads the robots' grids and poses
    _settle(agent, keys.pose("nao1"), poses)
    _settle(tm, keys.team_map(), viewer)  # and its map reaches the viewer and the operator
    assert operator.wait_for(keys.team_map())
    _settle(agent, keys.pose("nao1"), agent_pose)
    _settle(session("hazard_registry"), keys.hazard("h_ok"), registry_view)

    def on_query(q: zenoh.Query) -> None:
        q.reply(keys.team_map(), b"latest")

    qbl = tm.declare_queryable(keys.team_map(), on_query)
    for i in range(20):
        agent.put(keys.team_map(), f"agent-map-{i}".encode())  # an agent may not forge it
        tm.put(keys.hazard("h_tm"), f"tm-hazard-{i}".encode())  # nor the map service hazards
        tm.put(keys.pose("nao1"), f"tm-pose-{i}".encode())
    replies = [r for r in session("operator").get(keys.team_map(), timeout=10.0) if r.ok]
    assert [r.ok.payload.to_bytes() for r in replies] == [b"latest"]
    agent.put(keys.pose("nao1"), b"sentinel")
    tm.put(keys.team_map(), b"sentinel")
    session("hazard_registry").put(keys.hazard("h_ok"), b"sentinel")
    assert viewer.wait_for(keys.team_map(), b"sentinel")
    assert agent_pose.wait_for(keys.pose("nao1"), b"sentinel")
    assert registry_view.wait_for(keys.hazard("h_ok"), b"sentinel")
    assert not [p for _, p in viewer.got if p.startswith(b"agent-map")], viewer.got
    assert keys.hazard("h_tm") not in registry_view.keys()  # noqa: SIM118 - an Inbox, no dict
    assert not [p for _, p in agent_pose.got if p.startswith(b"tm-pose")]
    qbl.undeclare()


def _client(ep: str, user: str | None, password: str | None) -> zenoh.Config:
    cfg = {
        "mode": "client",
        "connect": {"endpoints": [ep]},
        "scouting": {"multicast": {"enabled": False}},
    }
    if user is not None:
        cfg["transport"] = {"auth": {"usrpwd": {"user": user, "password": password}}}
    zc = zenoh.Config.from_json5(json.dumps(cfg))
    zc.insert_json5("connect/timeout_ms", "2000")
    return zc


@pytest.mark.parametrize(
    "user,password", [(None, None), ("viewer", "wrong-password"), ("intruder", "x" * 32)]
)
def test_client_without_valid_credentials_is_refused(run, user, password):
    sec, session, ep = run
    inbox = Inbox(session("viewer"), keys.hazards_all())
    with pytest.raises(zenoh.ZError):
        s = zenoh.open(_client(ep, user, password))
        s.put(keys.hazard("h_intruder"), b"x")  # only reached if open wrongly succeeded
        s.close()
    _settle(session("hazard_registry"), keys.hazard("h_ok"), inbox)
    assert keys.hazard("h_intruder") not in inbox.keys()  # noqa: SIM118 - an Inbox, no dict
    # The same user with the right password (from its own file) is let in.
    good = json.loads(sec.client_configs["viewer"].read_text())
    assert good["transport"]["auth"]["usrpwd"]["password"] != "wrong-password"


def test_agents_read_teammates_team_keys_and_publish_only_their_own(run):
    _, session, _ = run
    nao2_team = Inbox(session("agent-nao2"), keys.team_all())
    nao1 = session("agent-nao1")
    _settle(nao1, keys.team_claim("nao1"), nao2_team)  # nao1's claims reach nao2
    _settle(nao1, keys.team_coverage("nao1"), nao2_team)
    for i in range(20):
        nao1.put(keys.team_claim("nao2"), f"forged-claim-{i}".encode())
        nao1.put(keys.team_coverage("nao2"), f"forged-coverage-{i}".encode())
    nao1.put(keys.team_claim("nao1"), b"sentinel")
    assert nao2_team.wait_for(keys.team_claim("nao1"), b"sentinel")
    assert keys.team_claim("nao2") not in nao2_team.keys()  # noqa: SIM118 - an Inbox, no dict
    assert keys.team_coverage("nao2") not in nao2_team.keys()  # noqa: SIM118 - an Inbox, no dict
    # The agent watches liveliness: nao2 sees nao1's token (a dead teammate's claim is
    # released when it goes).
    seen = threading.Event()
    token = nao1.liveliness().declare_token(keys.alive("nao1"))
    sub = (
        session("agent-nao2")
        .liveliness()
        .declare_subscriber(keys.alive_all(), lambda s: seen.set(), history=True)
    )
    try:
        assert seen.wait(10)
    finally:
        del sub
        token.undeclare()
