"""Benchmark: a fleet over several hosts (issue #22), with the bytes each robot costs a link.

Five network namespaces (tests/support/netbed.py): ``core`` holds the router (the bridge),
the sim, the registry and the team map (the supervisor with every agent remote), and the
agents are spread round-robin over ``--hosts`` agent hosts, each started with the command
line the supervisor prints for a remote agent (its plan and its own credentials from the
run folder). The router-side counters of each host's veth link, read before the first agent
starts and after the run, give the bytes each host sent and received; per robot they are
divided by the robots on that host and by the sim seconds (and by the sim loop's wall
seconds, which is what a Wi-Fi link sees; start-up traffic is in the bytes, not the time). Most of it is the camera: a raw RGB frame every 0.1 sim s
(57.6 kB at 160x120), reported beside it. Zenoh's shared memory is off in the agents'
configs: the namespaces share this machine's /dev/shm, which separate machines do not, and
with it on a camera frame would not cross the link at all.

Network faults on every agent link (issue #21): ``--loss PCT`` (nftables drops that share of
each agent host's packets, each way) and ``--delay-ms MS --jitter-ms MS`` (the agents
connect through tests/support/delay_relay.py on the core host; this kernel has no netem).
Each record also scores the run: hazards found against the scenario's truth (precision,
recall, duplicates: benchmarks/hazards.py) and each agent's unacknowledged alerts;
``--baseline`` repeats each size without the faults, same seed, for the comparison.

    sudo PYTHONPATH=. python benchmarks/fleet_net.py --robots 4 8 --hosts 4 --duration 10 \\
        --json out/fleet_net.json
    sudo PYTHONPATH=. python benchmarks/fleet_net.py --robots 2 --hosts 2 --duration 600 \\
        --loss 20 --delay-ms 100 --jitter-ms 20 --realtime --baseline --json out/faults.json

(In lockstep every tick waits a round trip for each robot's command: at 100 ms each way and
20 % loss a tick takes about half a second, so long faulty runs use ``--realtime``.)

Needs root, ``ip`` and ``nft`` (deploy/install.sh installs both).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.hazards import score  # noqa: E402
from benchmarks.sim_speed import FLEET_HOME, machine_reference_ms  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402
from tests.support.netbed import NetBed  # noqa: E402
from tests.support.procs import child_env, spawn, stop  # noqa: E402

REMOTE = "runs elsewhere; on its machine: "
ROUTER_PORT = 7447


def agent_argv(line: str, run: Path) -> tuple[str, list[str]]:
    """The robot id and the ``python -m`` arguments of a supervisor's remote-agent line,
    with every file it names by basename replaced by that file's path (its "# needs" list;
    the out dir "." becomes the run folder, which the namespaces share)."""
    rid = line.split("nao-home: agent ", 1)[1].split(" ", 1)[0]
    cmd, _, needs = line.split(REMOTE, 1)[1].partition("   # needs ")
    paths = {Path(p.strip()).name: p.strip() for p in needs.split(",") if p.strip()}
    argv = shlex.split(cmd)
    argv = [paths.get(a, a) for a in argv]
    argv[argv.index("--out-dir") + 1] = str(run)
    assert argv[:2] == ["python", "-m"], argv
    return rid, argv[2:]


def without_shared_memory(config: Path, endpoint: str) -> None:
    """Turn Zenoh's shared memory off in a client config (JSON, as deploy.security writes
    it) and make it connect to ``endpoint``. The namespaces share this machine's /dev/shm,
    separate machines do not: with it on, every message over 3 kB (each camera frame)
    would pass through memory, not the link."""
    cfg = json.loads(config.read_text())
    cfg.setdefault("transport", {})["shared_memory"] = {"enabled": False}
    cfg["connect"] = {"endpoints": [endpoint]}
    config.write_text(json.dumps(cfg, indent=2))


def link_bytes(bed: NetBed) -> dict[str, tuple[int, int]]:
    """Per agent host: (bytes it sent, bytes it received), from the router side of its link."""
    out = {}
    for host, (router_end, _) in bed.links.items():
        stats = []
        for name in ("rx_bytes", "tx_bytes"):  # the router's rx is what the host sent
            r = subprocess.run(
                [
                    *bed.prefix(bed.hosts[0]),
                    "cat",
                    f"/sys/class/net/{router_end}/statistics/{name}",
                ],
                capture_output=True,
                text=True,
                check=True,
            )
            stats.append(int(r.stdout))
        out[host] = (stats[0], stats[1])
    return out


def _finish(p: subprocess.Popen, wait_s: float = 60.0) -> int:
    """Wait up to ``wait_s`` for ``p`` to end by itself, then stop it with SIGTERM."""
    with contextlib.suppress(subprocess.TimeoutExpired):
        p.wait(wait_s)
    return int(stop(p, timeout_s=30.0))


def run_fleet(
    out: Path,
    robots: int,
    hosts: int,
    duration_s: float,
    resolution: str = "160x120",
    loss_pct: float = 0.0,
    delay_ms: float = 0.0,
    jitter_ms: float = 0.0,
    seed: int | None = None,
    realtime: bool = False,
) -> dict:
    """One run on a fresh bed; returns its record (see the module doc). ``loss_pct``: that
    share of every agent host's packets dropped, each way; ``delay_ms`` (+- ``jitter_ms``):
    the agents connect through a relay on the core host that holds every chunk that long."""
    out.mkdir(parents=True, exist_ok=True)
    run = out / "run"
    agent_hosts = [f"h{i + 1}" for i in range(hosts)]
    bed = NetBed(["core", *agent_hosts])
    rids = [f"nao{i + 1}" for i in range(robots)]
    placed = {rid: agent_hosts[i % hosts] for i, rid in enumerate(rids)}
    agents: dict[str, subprocess.Popen] = {}
    sup = relay = None
    before: dict[str, tuple[int, int]] = {}
    try:
        bed.up()
        for host in agent_hosts:
            if loss_pct:
                bed.loss(host, loss_pct)
        endpoint = f"tcp/{bed.addr('core')}:{ROUTER_PORT}"
        agent_endpoint = endpoint
        if delay_ms:
            relay = spawn(
                ["tests.support.delay_relay",
                 "--listen", f"{bed.addr('core')}:{ROUTER_PORT + 1}",
                 "--to", f"{bed.addr('core')}:{ROUTER_PORT}",
                 "--delay-ms", str(delay_ms), "--jitter-ms", str(jitter_ms)],
                out / "relay.log", bed.prefix("core"),
            )  # fmt: skip
            agent_endpoint = f"tcp/{bed.addr('core')}:{ROUTER_PORT + 1}"
        argv = [
            sys.executable, "-m", "deploy.supervisor", "--robots", str(robots),
            "--resolution", resolution, "--duration", str(duration_s), "--out", str(run),
            "--router-endpoint", endpoint, "--remote-agents", ",".join(rids),
            "--no-progress", "--no-viewer",
        ]  # fmt: skip
        if robots > 2:
            argv += ["--scenario", str(FLEET_HOME)]
        if seed is not None:
            argv += ["--seed", str(seed)]
        if realtime:
            argv.append("--realtime")
        sup_log = open(out / "supervisor.log", "w")  # noqa: SIM115 - closed below
        sup = subprocess.Popen(
            [*bed.prefix("core"), *argv],
            cwd=REPO,
            env=child_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            start_new_session=True,
        )
        assert sup.stdout is not None
        t0 = time.monotonic()
        for line in sup.stdout:  # the remote-agent lines come before the router opens
            sup_log.write(line)
            if REMOTE in line:
                rid, a_argv = agent_argv(line.strip(), run)
                conf = Path(a_argv[a_argv.index("--zenoh-config") + 1])
                without_shared_memory(conf, agent_endpoint)
                a_argv[a_argv.index("--connect") + 1] = agent_endpoint
                if not before:
                    before = link_bytes(bed)
                agents[rid] = spawn(
                    a_argv, out / f"agent_{rid}.log", bed.prefix(placed[rid]), cwd=run
                )
        sup_code = sup.wait(60)
        wall_s = time.monotonic() - t0
        sup_log.close()
        agent_codes = {rid: _finish(p) for rid, p in agents.items()}
        after = link_bytes(bed)
    finally:
        for q in (*agents.values(), sup, relay):
            if q is not None:
                stop(q)
        bed.down()
    sim = json.loads((run / "sim_stats.json").read_text())
    sim_s = float(sim["sim_time_s"])
    run_wall_s, wall_s = wall_s, float(sim["wall_time_s"])  # the run's, the sim loop's
    w, h = (int(v) for v in resolution.split("x"))
    frame_b = w * h * 3
    per_host = {}
    for host in agent_hosts:
        mine = [r for r in rids if placed[r] == host]
        up = after[host][0] - before[host][0]
        down = after[host][1] - before[host][1]
        n = max(len(mine), 1)
        per_host[host] = {
            "robots": mine,
            "sent_B": up,
            "received_B": down,
            "per_robot_sent_B_per_sim_s": round(up / n / sim_s, 1),
            "per_robot_received_B_per_sim_s": round(down / n / sim_s, 1),
            "per_robot_received_kB_per_wall_s": round(down / n / wall_s / 1e3, 1),
        }
    hz = score(json.loads((run / "hazards.json").read_text()), load_scenario(run / "scenario.toml"))
    unacked = {}
    for rid in rids:
        st = run / f"agent_{rid}_stats.json"
        unacked[rid] = json.loads(st.read_text()).get("alerts_unacked") if st.exists() else None
    return {
        "loss_pct": loss_pct,
        "delay_ms": delay_ms,
        "jitter_ms": jitter_ms,
        "hazards": {
            k: hz.get(k)
            for k in ("truth", "matched", "false_positives", "registry_duplicates", "precision")
        }
        | {"recall": hz.get("recall")},
        "alerts_unacked": unacked,
        "robots": robots,
        "hosts": hosts,
        "resolution": resolution,
        "sim_s": sim_s,
        "wall_s": round(wall_s, 2),
        "run_wall_s": round(run_wall_s, 2),
        "rtf": round(sim_s / wall_s, 3),
        "supervisor_exit": sup_code,
        "agent_exits": agent_codes,
        "mode": sim.get("mode"),
        "lockstep_timeouts": sim.get("lockstep_timeouts"),
        "realtime_overruns": sim.get("realtime_overruns"),
        "camera_B_per_robot_per_sim_s": frame_b * 10,
        "per_host": per_host,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, nargs="+", default=[4, 8])
    p.add_argument("--hosts", type=int, default=4, help="agent hosts (the core host aside)")
    p.add_argument("--duration", type=float, default=10.0, help="sim seconds per run")
    p.add_argument("--resolution", default="160x120")
    p.add_argument("--loss", type=float, default=0.0, help="%% of agent hosts' packets dropped")
    p.add_argument("--delay-ms", type=float, default=0.0, help="added latency on agent links")
    p.add_argument("--jitter-ms", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=None, help="the run's seed (supervisor default)")
    p.add_argument("--baseline", action="store_true", help="also run each size without the faults")
    p.add_argument(
        "--realtime",
        action="store_true",
        help="the sim paced to the wall clock (a robot's late command is late, as on a real "
        "network; lockstep would wait for it, a round trip per tick)",
    )
    p.add_argument("--work", type=Path, default=Path("out/fleet_net"))
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    why = NetBed.usable()
    if why:
        print(f"fleet_net: {why}", file=sys.stderr)
        return 2
    ref = machine_reference_ms()
    records = []
    for n in args.robots:
        faults = (args.loss, args.delay_ms, args.jitter_ms)
        for tag, f in [("", faults)] + ([("_baseline", (0.0, 0.0, 0.0))] if args.baseline else []):
            rec = run_fleet(
                args.work / f"robots{n}{tag}", n, args.hosts, args.duration, args.resolution,
                *f, seed=args.seed, realtime=args.realtime,
            )  # fmt: skip
            records.append(rec)
    print(f"machine_ref_ms {ref:.1f}, {args.hosts} agent hosts, {args.resolution}")
    print(
        f"{'robots':>6} {'RTF':>6} {'host':>5} {'robots there':<22} "
        f"{'up B/robot/sim s':>17} {'down B/robot/sim s':>19} {'camera share':>12} "
        f"{'down kB/robot/wall s':>21}"
    )
    for rec in records:
        cam = rec["camera_B_per_robot_per_sim_s"]
        for host, hrec in rec["per_host"].items():
            down = hrec["per_robot_received_B_per_sim_s"]
            print(
                f"{rec['robots']:>6} {rec['rtf']:>6.2f} {host:>5} {','.join(hrec['robots']):<22} "
                f"{hrec['per_robot_sent_B_per_sim_s']:>17.0f} {down:>19.0f} "
                f"{cam / down if down else 0.0:>12.2f} "
                f"{hrec['per_robot_received_kB_per_wall_s']:>21.1f}"
            )
        hz = rec["hazards"]
        print(
            f"       loss {rec['loss_pct']:g} %, delay {rec['delay_ms']:g}+-{rec['jitter_ms']:g} ms;"
            f" exits: supervisor {rec['supervisor_exit']}, agents {rec['agent_exits']}, "
            f"lockstep timeouts {rec['lockstep_timeouts']}; unacked alerts "
            f"{rec['alerts_unacked']}; hazards {hz['matched']}/{hz['truth']}, "
            f"P {hz['precision']}, R {hz['recall']}, false {hz['false_positives']}, "
            f"duplicates {hz['registry_duplicates']}"
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {"machine_ref_ms": round(ref, 2), "records": records}
        args.json.write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
