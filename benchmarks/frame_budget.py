"""Per-frame CPU budget of the agent's camera pipeline (``AgentCore.on_camera`` and each of
its stages), measured in the in-process lockstep loop of benchmarks/sim_inproc.py: real
rendered frames of the big home, real agents, no Zenoh. Thread CPU time, not wall time, so
another process's turn on a shared machine is not charged to a stage.

    PYTHONPATH=. MUJOCO_GL=egl python benchmarks/frame_budget.py [--resolution 160x120 320x240]
        [--robots 2] [--duration 20] [--code DIR] [--json OUT]

``--code DIR`` imports the project's code from another checkout (e.g. a ``git archive`` of
main): run old and new in alternating pairs on the same machine and compare the medians with
``machine_ref_ms`` (benchmarks/sim_speed.py's fixed workload) beside each.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

TARGET_MS = {"160x120": 6.0, "320x240": 10.0}  # median on_camera CPU, machine_ref_ms 22-24
STAGES = ("hazards", "absence", "tracks", "features", "floor", "obstacles", "placement")
# Parts of the stages (module, attribute path): where a stage's time goes.
PARTS = {
    "detect": ("services.robot_agent.perception.hazards", "HazardDetector.detect"),
    "fast_orb": ("services.robot_agent.perception.features", "FeatureExtractor.extract"),
    "feature_map": ("services.robot_agent.perception.features", "FeatureMap.update"),
    "ekf_features": ("services.robot_agent.estimator.agent", "AgentEstimator.observe_features"),
    "edges": ("services.robot_agent.frame_pipeline", "laplacian_edges"),
    "boundary": ("services.robot_agent.frame_pipeline", "floor_boundary"),
    "grid_camera": ("services.robot_agent.mapping.grid", "OccupancyGrid.update_camera"),
    "blobs": ("services.robot_agent.perception.obstacles", "ObstacleDetector.find"),
    "furniture": (
        "services.robot_agent.perception.placement",
        "PlacementValidator.add_obstacle_points",
    ),
}


def _timed(fn, bucket: list[float]):
    def wrapper(*a, **k):
        t0 = time.thread_time_ns()
        try:
            return fn(*a, **k)
        finally:
            bucket.append((time.thread_time_ns() - t0) / 1e6)

    return wrapper


def measure(res: tuple[int, int], robots: int, duration_s: float) -> dict:
    """One in-process run; per-frame CPU ms of on_camera and of each stage."""
    import numpy as np

    from benchmarks import sim_inproc
    from services.robot_agent import core as core_mod
    from services.robot_agent import frame_pipeline as fp

    times: dict[str, list[float]] = defaultdict(list)
    stage_classes = {
        "hazards": "HazardStage",
        "absence": "AbsenceStage",
        "tracks": "TrackStage",
        "features": "FeatureStage",
        "floor": "FloorStage",
        "obstacles": "ObstacleStage",
        "placement": "PlacementStage",
    }
    saved = []
    for name, cls_name in stage_classes.items():
        cls = getattr(fp, cls_name)
        saved.append((cls, "run", cls.run))
        cls.run = _timed(cls.run, times[name])
    import importlib

    for name, (mod_name, path) in PARTS.items():
        obj = importlib.import_module(mod_name)
        *outer, attr = path.split(".")
        for part in outer:
            obj = getattr(obj, part)
        if hasattr(obj, attr):
            saved.append((obj, attr, getattr(obj, attr)))
            setattr(obj, attr, _timed(getattr(obj, attr), times[name]))
    saved.append((core_mod.AgentCore, "on_camera", core_mod.AgentCore.on_camera))
    core_mod.AgentCore.on_camera = _timed(core_mod.AgentCore.on_camera, times["on_camera"])
    # What the agents computed, to compare old and new code by results as well as by cost:
    # the EKF's position error against the sim's truth after every step, and what they found.
    from services.sim.engine import Simulation

    cores: list = []
    err2: dict[str, list[float]] = defaultdict(list)
    init, advance = core_mod.AgentCore.__init__, Simulation.advance

    def init_and_keep(self, *a, **k):
        init(self, *a, **k)
        cores.append(self)

    def advance_and_score(sim, *a, **k):
        out = advance(sim, *a, **k)
        for c in cores:
            t = sim.truth_pose(c.robot_id)
            x, y = (float(v) for v in c.ekf.pose[:2])
            err2[c.robot_id].append((x - float(t[0])) ** 2 + (y - float(t[1])) ** 2)
        return out

    saved += [(core_mod.AgentCore, "__init__", init), (Simulation, "advance", advance)]
    core_mod.AgentCore.__init__ = init_and_keep
    Simulation.advance = advance_and_score
    try:
        rec = sim_inproc.run(robots, res, duration_s, sim_inproc.BIG_HOME)
    finally:
        for cls, attr, fn in saved:
            setattr(cls, attr, fn)
    results = {
        c.robot_id: {
            "ekf_rmse_m": round(float(np.sqrt(np.mean(err2[c.robot_id]))), 4),
            "hazard_tracks": len(c.tracker.tracks(confirmed_only=True)),
            "obstacles": c.obstacles.confirmed_count,
            "feature_points": len(c.feature_map.points),
            "grid_known_cells": int(c.grid.observed_known().sum()) if c.grid is not None else 0,
        }
        for c in cores
    }
    out = {"inproc": rec, "results": results, "stages_ms": {}, "pipeline_file": fp.__file__}
    n = len(times["on_camera"])
    for name in ("on_camera", *STAGES, *PARTS):
        a = np.array(times.get(name) or [0.0])
        skip = min(10, len(a) // 10)  # warm-up frames
        a = a[skip:]
        out["stages_ms"][name] = {
            "p50": round(float(np.median(a)), 3),
            "mean": round(float(a.mean()), 3),
            "p90": round(float(np.percentile(a, 90)), 3),
            # mean over every frame (a stage that runs every 2nd frame costs half its p50)
            "per_frame": round(float(sum(times.get(name, [])) / max(n, 1)), 3),
        }
    return out


def _ref_ms(repo: Path) -> float:
    """machine_ref_ms of this checkout's sim_speed, in a child process: importing it here
    would import this checkout's project modules before ``--code``'s."""
    prog = "from benchmarks.sim_speed import machine_reference_ms as m; print(m())"
    env = dict(os.environ, PYTHONPATH=str(repo))
    out = subprocess.run(
        [sys.executable, "-c", prog], cwd=repo, env=env, capture_output=True, text=True, check=True
    )
    return float(out.stdout.split()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resolution", nargs="+", default=["160x120", "320x240"])
    p.add_argument("--robots", type=int, default=2)
    p.add_argument("--duration", type=float, default=20.0, help="sim seconds per run")
    p.add_argument("--code", type=Path, default=None, help="import the project from here")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    code = (args.code or here).resolve()
    ref_ms = _ref_ms(here)
    sys.path.insert(0, str(code))
    load = os.getloadavg()[0]
    rows = {}
    with tempfile.TemporaryDirectory(prefix="nao-frames-"):
        for text in args.resolution:
            w, h = (int(v) for v in text.lower().split("x"))
            rows[text] = measure((w, h), args.robots, args.duration)
    print(f"code {code}; machine_ref_ms {ref_ms:.1f}; load average {load:.2f}")
    print(f"{'stage':<10} " + " ".join(f"{r + ' p50':>13} {'per frame':>9}" for r in rows))
    for name in ("on_camera", *STAGES, *PARTS):
        cells = []
        for r in rows.values():
            s = r["stages_ms"][name]
            cells.append(f"{s['p50']:>13.2f} {s['per_frame']:>9.2f}")
        print(f"{name:<10} " + " ".join(cells))
    for text, r in rows.items():
        for rid, v in r["results"].items():
            print(f"{text} {rid}: " + ", ".join(f"{k} {x}" for k, x in v.items()))
        print(
            f"{text}: digest {r['inproc']['digest']}, target p50 <= {TARGET_MS.get(text)} ms; {r['pipeline_file']}"
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {"code": str(code), "machine_ref_ms": ref_ms, "load_avg_1m": load, "rows": rows}
        args.json.write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
