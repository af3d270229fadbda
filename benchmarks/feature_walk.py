"""One robot walks straight on a scripted command (no planner) over a floor, in process, and
the agent's estimate is compared with the sim's truth: the check of the feature map's
repetitive-texture rules (services/robot_agent/perception/features.py).

    PYTHONPATH=. MUJOCO_GL=egl python benchmarks/feature_walk.py [--duration 30] [--json OUT]

Each walk runs three ways in the same invocation: the feature map as configured now, the
baseline (the old fixed 0.12-m gate, no refusal: what held a robot back on a wooden floor in
the seed-31 K=4 team run), and camera features off (sonar, odometry and IMU only). The home
is benchmarks/data/wood_walk_home.toml, the seed-31 6-room apartment the generator made
before the patrol-reach check changed its homes (the walks were found on it); the walks are
along the wood's rings (the living room's arm, the dining room) and on tiles (the hallway).
Prints a table (position error at 10/20/30 s and at the end) and writes JSON with
``machine_ref_ms``. The benchmark may read the truth; the agent never does.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.sim_inproc import FakeContext, _Bus, _drain  # noqa: E402
from benchmarks.sim_speed import machine_reference_ms  # noqa: E402
from services.robot_agent.__main__ import AgentService  # noqa: E402
from services.robot_agent.config import AgentConfig  # noqa: E402
from services.robot_agent.core import AgentCore  # noqa: E402
from services.robot_agent.estimator.agent import FeatureSlamConfig  # noqa: E402
from services.robot_agent.perception.features import FeatureConfig, FeatureMap  # noqa: E402
from services.sim.config import SimConfig  # noqa: E402
from services.sim.engine import Simulation  # noqa: E402
from services.sim.service import SimService  # noqa: E402
from shared.messages import MotionCommand  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402

HOME = REPO / "benchmarks" / "data" / "wood_walk_home.toml"
# (name, floor, start x, y, heading deg, seconds): straight walks found free of furniture.
WALKS = [
    ("living arm", "wood", 8.2, 3.0, 90.0, 30.0),
    ("dining", "wood", 0.4, 6.5, 90.0, 20.0),
    ("hallway", "tiles", 4.0, 0.8, 90.0, 24.0),
]
BASELINE = FeatureConfig(
    merge_radius_m=0.12, gate_base_m=0.12, gate_per_m2=0.0, repeat_margin_bits=0
)
SPEED_MPS = 0.15
START_S = 3.0  # standing still first (the start fix, a still camera)


def walk(scenario: Path, x: float, y: float, yaw_deg: float, secs: float, mode: str) -> dict:
    """One scripted walk; ``mode`` is "now", "baseline" or "off". Errors every second."""
    sc = load_scenario(scenario)
    r0 = dataclasses.replace(sc.robots[0], start_m=(x, y), start_yaw_deg=yaw_deg)
    sc = dataclasses.replace(sc, robots=[r0])
    cfg = SimConfig(width_px=320, height_px=240, render_helpers=0)
    bus, rid = _Bus(), r0.id
    sim = Simulation(sc, [rid], cfg, 1)
    sctx = FakeContext("sim", bus)
    n = round((secs + START_S) / cfg.dt_s)
    ssvc = SimService(sctx, sim, cfg, n, False, False)
    sctx.owner = ssvc
    acfg = AgentConfig()
    core = AgentCore(rid, acfg, r0.start_m, math.radians(yaw_deg), sc.plan())
    if mode == "baseline":
        core.feature_map = core.stages.features.feature_map = FeatureMap(BASELINE)
    elif mode == "off":
        core.ekf.fcfg = FeatureSlamConfig(max_per_frame=0)
    actx = FakeContext("agent:" + rid, bus)
    svc = AgentService(actx, core, None, acfg.alert_resend_s)
    actx.owner = svc
    svc.console = lambda *a: None
    svc.start()
    err: list[tuple[float, float]] = []
    try:
        for k in range(n + 1):
            final = k >= n
            ssvc.publish(final)
            while bus.queue:
                key, payload = bus.queue.pop(0)
                for handler, ctx in bus.route(key):
                    handler(key, payload)
                    if isinstance(ctx.owner, AgentService):
                        _drain(ctx.owner)
            if final:
                break
            t = k * cfg.dt_s
            vx = SPEED_MPS if t >= START_S else 0.0
            gait = "Forwards" if vx else "Stop"
            sim.apply(rid, MotionCommand(rid, k, gait, vx, 0.0, 0.0, 0.0, 0.38))
            sim.advance()
            if (k + 1) % round(1.0 / cfg.dt_s) == 0:  # each whole second after the step
                tp, e = sim.truth_pose(rid), core.ekf.pose
                t_walk = round((k + 1) * cfg.dt_s - START_S, 2)
                err.append((t_walk, math.hypot(tp[0] - e[0], tp[1] - e[1])))
    finally:
        svc.close()
        sim.close()
    fm = core.feature_map
    return {"errors": err, "refused": fm.refused, "points": len(fm.points)}


def _at(errors: list[tuple[float, float]], t_s: float) -> float | None:
    return next((e for t, e in errors if t >= t_s - 1e-6), None)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", type=Path, default=HOME)
    p.add_argument("--json", type=Path)
    a = p.parse_args(argv)
    ref_ms = machine_reference_ms()
    rows = []
    for name, floor, x, y, yaw, secs in WALKS:
        for mode in ("now", "baseline", "off"):
            r = walk(a.scenario, x, y, yaw, secs, mode)
            e = r["errors"]
            row = {"walk": name, "floor": floor, "mode": mode, "walked_m": SPEED_MPS * secs}
            row |= {f"err_{t}s_m": _at(e, t) for t in (10, 20, 30)}
            row |= {"err_end_m": e[-1][1], "refused": r["refused"], "points": r["points"]}
            rows.append(row)
    print(f"position error (m) of a scripted straight walk; machine_ref_ms {ref_ms:.1f}")
    print("| walk | floor | feature map | 10 s | 20 s | 30 s | end | refused | points |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        cells = [r[f"err_{t}s_m"] for t in (10, 20, 30)] + [r["err_end_m"]]
        errs = " | ".join("-" if v is None else f"{v:.2f}" for v in cells)
        print(
            f"| {r['walk']} | {r['floor']} | {r['mode']} | {errs} | {r['refused']} | {r['points']} |"
        )
    if a.json:
        a.json.write_text(json.dumps({"machine_ref_ms": ref_ms, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
