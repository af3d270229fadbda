"""TLS runs (deploy.tls, deploy/tls_make_ca.sh): the router listens on tls/ only and presents a
certificate from a local CA; a client that trusts that CA and logs in gets through, anything
else is refused: a client trusting another CA or only the public roots, a client dialling a
name the certificate does not carry, plain tcp on the TLS port, and a TLS client without
valid credentials (the login and the ACL of deploy.security stay on over TLS).

Refusals are checked where they bite: opening the session fails, and the run's own clients
still exchange samples afterwards (a refused client leaves the router serving).
"""

from __future__ import annotations

import json
import stat
import subprocess
import sys
import time

import pytest
import zenoh

from deploy.router import open_router
from deploy.security import make_run_security
from deploy.status import query_alive
from deploy.tls import SCRIPT, TlsError, TlsFiles, make_ca
from shared import keys
from shared.config import ZenohConfig
from shared.session import open_session
from tests.integration.test_security_acl import Inbox, _settle
from tests.support.procs import REPO, child_env, free_port
from tests.support.router import secured_router

pytestmark = pytest.mark.integration

ROBOTS = ["nao1"]
# A refused client gives up after this (zenoh retries a failed handshake until then).
REFUSE_TIMEOUT_MS = 1000


@pytest.fixture(scope="module")
def tls_files(tmp_path_factory) -> TlsFiles:
    return make_ca(tmp_path_factory.mktemp("tls") / "ca")


@pytest.fixture
def run(tmp_path, tls_files):
    with secured_router(tmp_path, ROBOTS, f"tls/127.0.0.1:{free_port()}", tls_files) as r:
        yield r


def _config(path, changes: dict) -> zenoh.Config:
    """A client config file with some keys replaced (a path of keys -> value; None removes)."""
    cfg = json.loads(path.read_text())
    for dotted, value in changes.items():
        *parents, last = dotted.split(".")
        node = cfg
        for k in parents:
            node = node.setdefault(k, {})
        if value is None:
            node.pop(last, None)
        else:
            node[last] = value
    zc = zenoh.Config.from_json5(json.dumps(cfg))
    zc.insert_json5("connect/timeout_ms", str(REFUSE_TIMEOUT_MS))
    return zc


def _refused(zc: zenoh.Config) -> bool:
    try:
        s = zenoh.open(zc)
    except zenoh.ZError:
        return True
    s.close()
    return False


def _still_serving(session) -> None:
    """The run's own clients still exchange samples over TLS."""
    inbox = Inbox(session("agent-nao1"), keys.clock())
    _settle(session("sim"), keys.clock(), inbox)


def test_script_makes_private_keys_and_a_certificate_for_the_given_names(tmp_path, tls_files):
    for key in (tls_files.router_key, tls_files.ca_cert.with_name("ca.key")):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
    assert tls_files.names() == {"127.0.0.1", "localhost"}
    verify = ["openssl", "verify", "-CAfile", str(tls_files.ca_cert), str(tls_files.router_cert)]
    assert subprocess.run(verify, capture_output=True, check=False).returncode == 0
    # Multi-host: the same CA signs a certificate for other names; the CA is kept.
    ca_before = tls_files.ca_cert.read_bytes()
    other = tmp_path / "other"
    other.mkdir()
    for name in ("ca.pem", "ca.key"):
        (other / name).write_bytes((tls_files.ca_cert.parent / name).read_bytes())
    again = make_ca(other, ["10.0.0.1", "router.lan"])
    assert again.names() == {"10.0.0.1", "router.lan"}
    assert again.ca_cert.read_bytes() == ca_before
    again.check_serves("tls/10.0.0.1:7447")
    with pytest.raises(TlsError, match="not 127.0.0.1"):
        again.check_serves("tls/127.0.0.1:7447")
    bad = subprocess.run(
        ["bash", str(SCRIPT), str(tmp_path / "bad"), "not a host"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "neither an IP address nor a host name" in bad.stderr
    assert not (tmp_path / "bad").exists()
    with pytest.raises(TlsError, match="missing"):
        TlsFiles.in_dir(tmp_path / "bad")


def test_configs_carry_the_certificate_and_the_ca(run, tls_files):
    sec, _, ep = run
    router = json.loads(sec.router_config.read_text())
    assert router["transport"]["link"]["tls"]["listen_certificate"] == str(tls_files.router_cert)
    assert router["transport"]["link"]["tls"]["listen_private_key"] == str(tls_files.router_key)
    assert router["transport"]["auth"]["usrpwd"]["dictionary_file"]
    assert router["access_control"]["default_permission"] == "deny"
    assert sec.ca_cert == tls_files.ca_cert
    for user, path in sec.client_configs.items():
        cfg = json.loads(path.read_text())
        assert cfg["connect"]["endpoints"] == [ep], user
        assert cfg["transport"]["link"]["tls"]["root_ca_certificate"] == str(tls_files.ca_cert)
        assert cfg["transport"]["auth"]["usrpwd"]["user"] == user
    with pytest.raises(ValueError, match="tls/"):
        make_run_security(
            sec.router_config.parent,
            sec.operator_config.parent,
            ROBOTS,
            ep.replace("tls/", "tcp/"),
            tls_files,
        )


def test_authenticated_clients_exchange_samples_and_the_acl_still_holds(run):
    _, session, _ = run
    viewer = Inbox(session("viewer"), keys.hazards_all())
    viewer_pose = Inbox(session("viewer"), keys.pose_all())
    _settle(session("hazard_registry"), keys.hazard("h1"), viewer)
    agent = session("agent-nao1")
    _settle(agent, keys.pose("nao1"), viewer_pose)
    agent.put(keys.hazard("h_forged"), b"forged")
    agent.put(keys.pose("nao1"), b"sentinel")  # same link, after the forged one
    assert viewer_pose.wait_for(keys.pose("nao1"), b"sentinel")
    assert keys.hazard("h_forged") not in viewer.keys()  # noqa: SIM118 - an Inbox, no dict


def test_operator_config_and_nao_home_status_follow_the_run(run):
    sec, session, ep = run
    sim = session("sim")
    token = sim.liveliness().declare_token(keys.service_alive("sim"))
    try:
        # The operator's file alone (as zenoh-cli would use it) reaches the router over TLS.
        op = zenoh.open(zenoh.Config.from_file(str(sec.operator_config)))
        try:
            inbox = Inbox(op, keys.clock())
            _settle(sim, keys.clock(), inbox)
        finally:
            op.close()
        alive = query_alive(ZenohConfig(connect=[ep], config_file=str(sec.operator_config)), 5.0)
        assert keys.service_alive("sim") in alive
    finally:
        token.undeclare()


def test_client_trusting_another_ca_is_refused(run, tmp_path):
    sec, session, _ = run
    assert not _refused(_config(sec.client_configs["viewer"], {}))  # control: its own CA
    stranger = make_ca(tmp_path / "stranger")  # same names, different CA
    zc = _config(
        sec.client_configs["viewer"],
        {"transport.link.tls.root_ca_certificate": str(stranger.ca_cert)},
    )
    assert _refused(zc)
    _still_serving(session)


def test_client_with_only_the_public_roots_is_refused(run):
    sec, session, _ = run
    zc = _config(sec.client_configs["viewer"], {"transport.link.tls.root_ca_certificate": None})
    assert _refused(zc)
    _still_serving(session)


def test_plain_tcp_to_the_tls_port_is_refused(run):
    sec, session, ep = run
    zc = _config(
        sec.client_configs["viewer"],
        {"connect.endpoints": [ep.replace("tls/", "tcp/")], "transport.link": None},
    )
    assert _refused(zc)
    _still_serving(session)


def test_client_dialling_a_name_the_certificate_lacks_is_refused(tmp_path, tls_files):
    # A router whose certificate (same CA) names another host only: the client checks the name.
    other = tmp_path / "other"
    other.mkdir()
    for name in ("ca.pem", "ca.key"):
        (other / name).write_bytes((tls_files.ca_cert.parent / name).read_bytes())
    elsewhere = make_ca(other, ["router.lan"])
    ep = f"tls/127.0.0.1:{free_port()}"
    sec = make_run_security(tmp_path / "secrets", tmp_path, ROBOTS, ep, elsewhere)
    router = open_router([ep], str(sec.router_config))
    try:
        assert _refused(_config(sec.client_configs["viewer"], {}))
    finally:
        router.close()


@pytest.mark.parametrize(
    "user,password", [(None, None), ("viewer", "wrong-password"), ("intruder", "x" * 32)]
)
def test_tls_client_without_valid_credentials_is_refused(run, user, password):
    sec, session, _ = run
    auth = None if user is None else {"usrpwd": {"user": user, "password": password}}
    zc = _config(sec.client_configs["viewer"], {"transport.auth": auth})
    assert _refused(zc)
    _still_serving(session)
    # The same file with its own password gets in: the refusal is the login's.
    ok = zenoh.open(zenoh.Config.from_file(str(sec.client_configs["viewer"])))
    ok.close()


def test_services_session_helper_connects_over_tls(run):
    sec, _, ep = run
    s = open_session(ZenohConfig(connect=[ep], config_file=str(sec.client_configs["viewer"])), 5.0)
    s.close()


@pytest.mark.e2e
@pytest.mark.slow
def test_supervisor_tls_run_completes(tmp_path):
    out = tmp_path / "run"
    port = free_port()
    cmd = [
        sys.executable,
        "-m",
        "deploy.supervisor",
        "--tls",
        "--duration",
        "10",
        "--out",
        str(out),
        "--router-endpoint",
        f"tcp/127.0.0.1:{port}",
        "--no-progress",
    ]
    t0 = time.monotonic()
    proc = subprocess.run(
        cmd,
        cwd=REPO,
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=600,
        start_new_session=True,
    )
    wall_s = time.monotonic() - t0
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    status = json.loads((out / "status.json").read_text())
    assert status["router_endpoint"] == f"tls/127.0.0.1:{port}" and status["tls"]
    sim = json.loads((out / "sim_stats.json").read_text())
    assert sim["final_tick_published"] and sim["ticks"] == 201
    assert sim["lockstep_timeouts"] == 0  # every agent answered every tick over TLS
    op = json.loads((out / "zenoh-operator.json5").read_text())
    assert op["connect"]["endpoints"] == [f"tls/127.0.0.1:{port}"]
    ca = out / "secrets" / "tls" / "ca.pem"
    assert op["transport"]["link"]["tls"]["root_ca_certificate"] == str(ca)
    assert not (out / "secrets" / "tls" / "ca.key").exists()  # a per-run CA signs nothing else
    assert stat.S_IMODE((out / "secrets" / "tls" / "router.key").stat().st_mode) == 0o600
    print(f"TLS run of 10 sim s: {wall_s:.1f} s wall")
