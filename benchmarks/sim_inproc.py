"""The lockstep loop of the sim service and every robot's agent service in ONE process, with
the services' own code (SimService.publish, AgentService.handle/answer, every encode and
decode) but an in-memory bus instead of Zenoh: per-component CPU per sim second, measured
without the other processes of a loaded machine in the numbers, and a digest of what the
system computed (truth trajectories and every motion command) so that an optimisation that
must not change the results can be checked bit for bit.

    PYTHONPATH=. MUJOCO_GL=egl python benchmarks/sim_inproc.py [--robots 2] [--resolution 320x240]
        [--duration 20] [--scenario scenarios/big_home.toml] [--profile OUT.prof] [--json OUT]

Not in the numbers: Zenoh itself (puts, callbacks), the registry and the viewer; the agents
get no merged hazards back (no registry), so their behaviour can differ from a full run.
Messages are delivered in publication order, each agent answers the clock at once.
"""

from __future__ import annotations

import argparse
import cProfile
import hashlib
import json
import math
import os
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.robot_agent.__main__ import AgentService  # noqa: E402
from services.robot_agent.config import AgentConfig  # noqa: E402
from services.robot_agent.core import AgentCore  # noqa: E402
from services.sim.config import SimConfig  # noqa: E402
from services.sim.engine import Simulation  # noqa: E402
from services.sim.service import SimService  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402
from shared.session import BadInput  # noqa: E402

BIG_HOME = REPO / "scenarios" / "big_home.toml"


class _Bus:
    """Key -> handlers; a put is queued and delivered when the loop says so."""

    def __init__(self) -> None:
        self.handlers: dict[str, list] = defaultdict(list)
        self.queue: list[tuple[str, bytes]] = []
        self.bytes = 0
        self.puts = 0  # publications (what a router receives)
        self.deliveries = 0  # publication x matching subscriber (what it sends on)

    def route(self, key: str) -> list:
        out = []
        for pattern, handlers in self.handlers.items():
            if _matches(pattern, key):
                out += handlers
        return out


def _matches(pattern: str, key: str) -> bool:
    """Zenoh key expression match for the forms the services use: ``*`` is one chunk,
    ``**`` any number of chunks."""

    def rec(p: list[str], k: list[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(rec(p[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (p[0] == "*" or p[0] == k[0]) and rec(p[1:], k[1:])

    return rec(pattern.split("/"), key.split("/"))


class _Pub:
    def __init__(self, bus: _Bus, key: str):
        self.bus, self.key = bus, key

    def put(self, payload: bytes) -> None:
        self.bus.queue.append((self.key, payload))
        self.bus.bytes += len(payload)
        self.bus.puts += 1

    def undeclare(self) -> None:
        pass


class _Undeclarable:
    def undeclare(self) -> None:
        pass


class _Liveliness:
    def declare_subscriber(self, *a, **k):
        return _Undeclarable()


class _Session:
    def liveliness(self) -> _Liveliness:
        return _Liveliness()


class FakeContext:
    """What the services use of shared.session.ServiceContext, on the in-memory bus."""

    def __init__(self, name: str, bus: _Bus):
        self.name, self.bus = name, bus
        self.stop_event = threading.Event()
        self.bad_input = BadInput(name)
        self.session = _Session()
        self.owner = None  # the service using this context (set once it exists)

    def publisher(self, key_expr: str, encoding: str = "", reliable: bool = True) -> _Pub:
        return _Pub(self.bus, key_expr)

    def subscribe(self, key_expr: str, handler, indirect: bool = True) -> _Undeclarable:
        self.bus.handlers[key_expr].append((handler, self))
        return _Undeclarable()

    def announce(self) -> None:
        pass

    def console(self, key_expr: str, tick: int, t_s: float, level: str, text: str) -> None:
        pass


class _Clock:
    """Process CPU seconds charged to named components."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = defaultdict(float)
        self._name, self._t = None, 0.0

    def switch(self, name: str | None) -> None:
        t = time.process_time()
        if self._name is not None:
            self.cpu[self._name] += t - self._t
        self._name, self._t = name, t


def run(
    robots: int,
    res: tuple[int, int],
    duration_s: float,
    scenario: Path,
    seed: int = 1,
    profile: Path | None = None,
    out_dir: Path | None = None,
) -> dict:
    sc = load_scenario(scenario)
    w, h = res
    cfg = SimConfig(width_px=w, height_px=h, render_helpers=0)  # CPU of this process only
    ids = [r.id for r in sc.robots[:robots]]
    bus = _Bus()
    sim = Simulation(sc, ids, cfg, seed)
    sim_ctx = FakeContext("sim", bus)
    sim_svc = SimService(sim_ctx, sim, cfg, round(duration_s / cfg.dt_s), False, False)
    sim_ctx.owner = sim_svc
    plan = sc.plan()
    agents: dict[str, AgentService] = {}
    acfg = AgentConfig()
    for r in sc.robots[:robots]:
        core = AgentCore(r.id, acfg, r.start_m, math.radians(r.start_yaw_deg), plan)
        actx = FakeContext(f"agent:{r.id}", bus)
        svc = AgentService(
            actx, core, None if out_dir is None else out_dir / r.id, acfg.alert_resend_s
        )
        actx.owner = svc
        svc.console = lambda *a: None  # no printing; the LogLine encode is not what we measure
        svc.start()
        agents[r.id] = svc
    digest = hashlib.sha256()
    clock = _Clock()
    prof = cProfile.Profile(time.thread_time) if profile else None
    n_ticks = sim_svc.n_ticks
    wall0 = time.perf_counter()
    if prof:
        prof.enable()
    for k in range(n_ticks + 1):
        final = k >= n_ticks
        clock.switch("sim")
        sim_svc.publish(final)
        # Deliver in publication order; an agent handles each message as its loop would.
        while bus.queue:
            key, payload = bus.queue.pop(0)
            for handler, ctx in bus.route(key):
                bus.deliveries += 1
                clock.switch(ctx.name)
                handler(key, payload)
                if isinstance(ctx.owner, AgentService):
                    _drain(ctx.owner)
            clock.switch("sim")
        if final:
            break
        latest = sim_svc.inbox.latest()
        for rid in ids:
            cmd = latest.get(rid)
            if cmd is not None:
                sim.apply(rid, cmd)
                digest.update(cmd.encode())
        sim.advance()
        for rid in ids:
            digest.update(repr(sim.truth_pose(rid)).encode())
    clock.switch(None)
    if prof:
        prof.disable()
        prof.dump_stats(str(profile))
    wall = time.perf_counter() - wall0
    for svc in agents.values():
        svc.close()
    sim.close()
    sim_s = n_ticks * cfg.dt_s
    return {
        "robots": robots,
        "resolution": f"{w}x{h}",
        "mode": "inproc",
        "sim_s": sim_s,
        "wall_s": round(wall, 3),
        "rtf": round(sim_s / wall, 3),
        "cpu_ms_per_sim_s": {k: round(1e3 * v / sim_s, 1) for k, v in sorted(clock.cpu.items())},
        "bus_kb_per_sim_s": round(bus.bytes / 1e3 / sim_s, 1),
        # Sim and agents only (no registry, viewer, team map): a floor of the router's load.
        "bus_msgs_per_sim_s": round(bus.puts / sim_s, 1),
        "bus_deliveries_per_sim_s": round(bus.deliveries / sim_s, 1),
        "camera_frames": {rid: a.core.frames for rid, a in agents.items()},
        "digest": digest.hexdigest()[:16],
    }


def _drain(svc: AgentService) -> None:
    """What AgentService.run does with each queued message."""
    while not svc.inbox.empty():
        kind, msg = svc.inbox.get_nowait()
        svc.handle(kind, msg)
        svc._maybe_answer(force=False)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=2)
    p.add_argument("--resolution", default="320x240")
    p.add_argument("--duration", type=float, default=20.0, help="sim seconds")
    p.add_argument("--scenario", type=Path, default=BIG_HOME)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--profile", type=Path, default=None, help="cProfile (thread CPU) output")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--no-files", action="store_true", help="agents write no run-folder files")
    args = p.parse_args(argv)
    w, h = (int(v) for v in args.resolution.lower().split("x"))
    with tempfile.TemporaryDirectory(prefix="nao-inproc-") as tmp:
        # The agents write their logs, trajectories and checkpoints as in a real run.
        out = None if args.no_files else Path(tmp)
        rec = run(
            args.robots,
            (w, h),
            args.duration,
            args.scenario.resolve(),
            args.seed,
            args.profile,
            out,
        )
    print(json.dumps(rec))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rec, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
