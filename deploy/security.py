"""Authentication and access control for a run: per-run credentials and the router's ACL.

Every service authenticates to the router with its own user and a password made for this
run (files readable by the owner only). The router's access control denies by default and
allows each user exactly its own keys, built from :mod:`shared.keys`:

- the sim alone publishes sensors, the clock and ground truth; it reads the commands;
- an agent publishes only ``home/robot/<id>/{cmd,pose,map,grid,detections,log,alert}`` and
  its team messages ``home/robot/<id>/team/{claim,coverage}``, reads only its own sensors,
  the clock, the merged hazards, its acknowledgements, the other robots' pose estimates (to
  mask their bodies out of its detections and give way in doors) and team messages
  ``home/robot/*/team/**``, watches the robots' liveliness tokens (a dead teammate's claim
  is released), never ``home/truth/**``;
- the registry alone publishes ``home/hazards/**`` and the acknowledgements;
- the team map reads every robot's grid and pose and alone publishes and answers ``home/map``;
- the viewer and the operator only read; the web page's service (``web``) only subscribes to
  and queries the hazards, the robots' pose estimates and the merged map (and watches the
  services' liveliness); the supervisor (when the router is a process of
  its own) reads the clock and the liveliness tokens.

The supervisor's own session is the router's local one, which the ACL does not filter.
With TLS (:mod:`deploy.tls`) the same logins and ACL run over ``tls/`` links: the router
presents its certificate and every client config, the operator's too, trusts the run's CA.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.tls import TlsFiles
from shared import keys


@dataclass(frozen=True)
class Role:
    """What one user may do, as key expressions."""

    user: str
    publish: list[str] = field(default_factory=list)
    subscribe: list[str] = field(default_factory=list)
    tokens: list[str] = field(default_factory=list)  # liveliness tokens it declares
    watch: list[str] = field(default_factory=list)  # liveliness it subscribes to or queries
    queryables: list[str] = field(default_factory=list)
    queries: list[str] = field(default_factory=list)


VIEWER_READS = [
    keys.pose_all(),
    keys.detections_all(),
    keys.feature_map_all(),
    keys.grid_all(),
    keys.log_all(),
    keys.service_log_all(),
    keys.alert_all(),
    keys.hazards_all(),
    keys.team_map(),
    keys.truth_all(),
    keys.clock(),
    keys.sensors_all(),
    keys.cmd_all(),
]


def roles(robot_ids: list[str]) -> list[Role]:
    sim = Role(
        "sim",
        publish=[keys.clock(), keys.sensors_all(), keys.truth_all(), keys.service_log("sim")],
        subscribe=[keys.cmd_all()],
        tokens=[keys.service_alive("sim")],
        watch=[keys.alive_all()],
    )
    agents = [
        Role(
            f"agent-{rid}",
            publish=[
                keys.cmd(rid),
                keys.pose(rid),
                keys.feature_map(rid),
                keys.grid(rid),
                keys.detections(rid),
                keys.log(rid),
                keys.alert(rid),
                keys.team_claim(rid),
                keys.team_coverage(rid),
                keys.team_estimate(rid),  # cooperative localization (mrclam-replay)
                keys.team_landmarks(rid),
                keys.team_raw(rid),  # raw windows for the teammates' replicas
            ],
            subscribe=[
                keys.sensors_of(rid),
                keys.clock(),
                keys.hazards_all(),
                keys.hazard_ack(rid),
                keys.pose_all(),  # teammates' bodies are masked out of the hazard detections
                keys.team_all(),  # teammates' claims and coverage summaries
            ],
            tokens=[keys.alive(rid)],
            watch=[keys.alive_all()],  # a teammate's claim is released when its token goes
            queries=[keys.hazards_all(), keys.team_raw_all()],  # lost raw windows, again
            queryables=[keys.team_raw(rid)],  # its own raw history
        )
        for rid in robot_ids
    ]
    registry = Role(
        "hazard_registry",
        publish=[keys.hazards_all(), keys.hazard_ack_all(), keys.service_log("hazard_registry")],
        # The clock: alerts dated ahead of it are refused.
        subscribe=[keys.alert_all(), keys.clock()],
        tokens=[keys.service_alive("hazard_registry")],
        queryables=[keys.hazards_all()],
    )
    team_map = Role(
        "team_map",
        publish=[keys.team_map(), keys.service_log("team_map")],
        subscribe=[keys.grid_all(), keys.pose_all()],
        tokens=[keys.service_alive("team_map")],
        queryables=[keys.team_map()],
    )
    viewer = Role(
        "viewer",
        subscribe=VIEWER_READS,
        tokens=[keys.service_alive("viewer")],
        watch=[keys.alive_all(), keys.service_alive_all()],
        queries=[keys.hazards_all(), keys.team_map()],
    )
    # The web page: read-only, and only what the page shows (no truth, sensors or commands).
    web = Role(
        "web",
        subscribe=[keys.hazards_all(), keys.pose_all(), keys.team_map()],
        tokens=[keys.service_alive("web")],
        watch=[keys.service_alive_all()],  # a (re)started registry or map: query them again
        queries=[keys.hazards_all(), keys.team_map()],
    )
    operator = Role(
        "operator",
        subscribe=[f"{keys.ROOT}/**"],
        watch=[f"{keys.ROOT}/**"],
        queries=[f"{keys.ROOT}/**"],
    )
    # The supervisor's own client session when the router runs as a process of its own.
    supervisor = Role(
        "supervisor",
        subscribe=[keys.clock()],
        watch=[keys.alive_all(), keys.service_alive_all()],
    )
    return [sim, *agents, registry, team_map, viewer, web, operator, supervisor]


def _rule(rid: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict:
    return {
        "id": rid,
        "permission": "allow",
        "flows": flows,
        "messages": messages,
        "key_exprs": key_exprs,
    }


def acl(all_roles: list[Role]) -> dict:
    """The router's ``access_control`` table: default deny, one policy per user."""
    rules, subjects, policies = [], [], []
    for r in all_roles:
        mine: list[str] = []

        def add(
            name: str, flows: list[str], messages: list[str], exprs: list[str], r=r, mine=mine
        ) -> None:
            if exprs:
                rid = f"{r.user}:{name}"
                rules.append(_rule(rid, flows, messages, exprs))
                mine.append(rid)

        add("publish", ["ingress"], ["put", "delete"], r.publish)
        add("subscribe", ["ingress"], ["declare_subscriber"], r.subscribe)
        add("receive", ["egress"], ["put", "delete"], r.subscribe)
        add("token", ["ingress"], ["liveliness_token"], r.tokens)
        add("watch", ["ingress"], ["declare_liveliness_subscriber", "liveliness_query"], r.watch)
        add("watch-in", ["egress"], ["liveliness_token", "reply"], r.watch)
        add("queryable", ["ingress"], ["declare_queryable", "reply"], r.queryables)
        add("queryable-in", ["egress"], ["query"], r.queryables)
        add("query", ["ingress"], ["query"], r.queries)
        add("query-in", ["egress"], ["reply"], r.queries)
        # Declared publishers send nothing until they hear of a matching subscriber, so every
        # user must receive subscriber and queryable declarations; they carry no data.
        add(
            "declarations",
            ["egress"],
            ["declare_subscriber", "declare_queryable"],
            [f"{keys.ROOT}/**"],
        )
        subjects.append({"id": r.user, "usernames": [r.user]})
        policies.append({"id": f"{r.user}-policy", "rules": mine, "subjects": [r.user]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _private_write(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


@dataclass(frozen=True)
class RunSecurity:
    """Files of a secured run: the router's config and one client config per user."""

    router_config: Path
    client_configs: dict[str, Path]  # user -> json5 file (credentials inside, mode 0600)
    operator_config: Path
    ca_cert: Path | None = None  # the CA every client trusts, when the run uses TLS


def make_run_security(
    secrets_dir: Path,
    run_dir: Path,
    robot_ids: list[str],
    endpoint: str,
    tls: TlsFiles | None = None,
) -> RunSecurity:
    """Fresh passwords for every user, the router config with its dictionary and ACL, the
    client configs, and ``zenoh-operator.json5`` (read-only) in the run folder.

    With ``tls`` the endpoint must be a ``tls/`` one: the router config gets its certificate
    and key, every client config the CA to trust."""
    if (tls is not None) != endpoint.startswith("tls/"):
        raise ValueError(f"{endpoint!r}: a tls/ endpoint goes with TLS files, and only with them")
    secrets_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(secrets_dir, 0o700)
    all_roles = roles(robot_ids)
    passwords = {r.user: secrets.token_urlsafe(24) for r in all_roles}
    dictionary = secrets_dir / "credentials.txt"
    _private_write(dictionary, "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    router_pw = secrets.token_urlsafe(24)
    router: dict[str, Any] = {
        "mode": "router",
        "transport": {
            "auth": {
                "usrpwd": {
                    "user": "router",
                    "password": router_pw,
                    "dictionary_file": str(dictionary),
                }
            }
        },
        "access_control": acl(all_roles),
    }
    if tls is not None:
        router["transport"]["link"] = {"tls": tls.router_link()}
    router_path = secrets_dir / "router.json5"
    _private_write(router_path, json.dumps(router, indent=2))
    clients = {}
    for user, pw in passwords.items():
        cfg: dict[str, Any] = {
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": user, "password": pw}}},
        }
        if tls is not None:
            cfg["transport"]["link"] = {"tls": tls.client_link()}
        path = (run_dir if user == "operator" else secrets_dir) / (
            "zenoh-operator.json5" if user == "operator" else f"{user}.json5"
        )
        _private_write(path, json.dumps(cfg, indent=2))
        clients[user] = path
    return RunSecurity(
        router_path, clients, clients["operator"], tls.ca_cert if tls is not None else None
    )
