"""Simulator speed: physics step time, render time per frame and real-time factor.

Two measurements per resolution:
- ``engine``: the Simulation in this process with scripted commands (no Zenoh), i.e. the
  sim's own cost;
- ``service``: ``python -m services.sim`` as a subprocess in lockstep with scripted fake
  agents over a loopback router (what a run pays, minus the real agents' compute).

    PYTHONPATH=. python benchmarks/sim_speed.py [--duration 30] [--robots 2]
        [--resolution 320x240 ...] [--skip-service] [--json out/sim_speed.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from services.sim.config import SimConfig  # noqa: E402
from services.sim.engine import Simulation  # noqa: E402
from services.sim.fake_agent import FakeAgent, free_port, open_client, open_router, start_sim, stop  # noqa: E402
from services.sim.output import summary_ms  # noqa: E402
from shared.messages import MotionCommand  # noqa: E402
from shared.scenario import DEFAULT_SCENARIO, load_scenario  # noqa: E402


def engine_run(robots: int, width: int, height: int, duration_s: float) -> dict:
    sc = load_scenario(DEFAULT_SCENARIO)
    cfg = SimConfig(width_px=width, height_px=height)
    sim = Simulation(sc, [r.id for r in sc.robots[:robots]], cfg, seed=1)
    n = round(duration_s / cfg.dt_s)
    t0 = time.perf_counter()
    for k in range(n):
        sim.sense()
        for rid in sim.ids:
            sim.apply(rid, MotionCommand(rid, k, "Forwards", vx_mps=0.15, wz_radps=0.4 if (k // 40) % 2 else 0.0,
                                         head_pitch_rad=0.2))
        sim.advance()
    wall = time.perf_counter() - t0
    sim.close()
    return {"mode": "engine", "robots": robots, "resolution": f"{width}x{height}", "sim_s": n * cfg.dt_s,
            "wall_s": round(wall, 3), "rtf": round(n * cfg.dt_s / wall, 2),
            "step_ms": summary_ms(sim.step_ms), "render_ms": summary_ms(sim.render_ms)}


def service_run(robots: int, width: int, height: int, duration_s: float) -> dict:
    sc = load_scenario(DEFAULT_SCENARIO)
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp, open_router(port), open_client(port) as c:
        agents = [FakeAgent(c, r.id) for r in sc.robots[:robots]]
        proc = start_sim(port, "--robots", str(robots), "--duration", str(duration_s), "--resolution",
                         f"{width}x{height}", "--out-dir", tmp)
        try:
            if not agents[0].final.wait(duration_s * 20 + 60):
                raise RuntimeError("the sim did not finish")
            proc.wait(60)
        finally:
            stop(proc)
            for a in agents:
                a.close()
        if proc.returncode != 0:
            raise RuntimeError(f"sim exited {proc.returncode}: {proc.stderr.read()[-2000:]}")
        st = json.loads((Path(tmp) / "sim_stats.json").read_text())
    return {"mode": "service", "robots": robots, "resolution": f"{width}x{height}", "sim_s": st["sim_time_s"],
            "wall_s": st["wall_time_s"], "rtf": st["real_time_factor"], "step_ms": st["step_ms"],
            "render_ms": st["render_ms"], "tick_ms": st["tick_ms"], "lockstep_timeouts": st["lockstep_timeouts"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0, help="sim seconds per measurement")
    p.add_argument("--robots", type=int, default=2)
    p.add_argument("--resolution", action="append", help="WxH (repeatable; default 320x240)")
    p.add_argument("--skip-service", action="store_true", help="only the in-process engine")
    p.add_argument("--json", type=Path, default=Path("out/sim_speed.json"))
    args = p.parse_args(argv)
    rows = []
    for res in args.resolution or ["320x240"]:
        w, h = (int(v) for v in res.split("x"))
        rows.append(engine_run(args.robots, w, h, args.duration))
        if not args.skip_service:
            rows.append(service_run(args.robots, w, h, args.duration))
    print(f"{'mode':8} {'robots':>6} {'res':>8} {'sim s':>6} {'wall s':>7} {'RTF':>6} "
          f"{'step ms':>8} {'step p95':>8} {'render ms':>9} {'rend p95':>8} {'timeouts':>8}")
    for r in rows:
        print(f"{r['mode']:8} {r['robots']:>6} {r['resolution']:>8} {r['sim_s']:>6.1f} {r['wall_s']:>7.2f} "
              f"{r['rtf']:>6.2f} {r['step_ms']['mean']:>8.2f} {r['step_ms']['p95']:>8.2f} "
              f"{r['render_ms']['mean']:>9.2f} {r['render_ms']['p95']:>8.2f} {r.get('lockstep_timeouts', 0):>8}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"python": sys.version.split()[0], "rows": rows}, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
