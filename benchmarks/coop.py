"""Cooperative localization benchmark on MR.CLAM: centralized team EKF against the
decentralized agents over Zenoh (``nao-home mrclam-replay``), with and without message loss,
the single-robot EKF-SLAM and single-robot GTSAM.

    PYTHONPATH=. python benchmarks/coop.py [DATASET_DIR] [--robots 1-5] [--json OUT]

Per robot: ATE RMSE (no alignment) and position NEES (with its 95 % interval) of

- ``ekf_team``: the centralized team EKF in one process (evaluation/mrclam/team.py),
- ``decentralized``: one agent process per robot, each with a replica of the team filter
  fed with every robot's raw windows (estimator/replica.py, the agents' default method),
  replayed in lockstep over a secured router,
- ``decentralized_drop30``: the same with 30 % of the team messages lost (gaps repaired
  from the teammates' histories),
- ``ci``: the same agents with ``[agent.coop] method = "ci"``: split CI of teammates'
  positions and CI of their landmark maps (estimator/coop.py), no team state,
- ``single_ekf``: the same agents with no teammates (``--single``),
- ``gtsam``: single-robot GTSAM batch (evaluation/mrclam/gtsam_batch.py).

Plus each replay's team bytes and messages per second per agent, CPU per agent and the
replay's real-time factor. ``--kill N`` adds a decentralized run with robot N's agent killed
at 300 s for 60 s and resumed from its checkpoint. No number here is tuned on the reported
data set beyond what evaluation/mrclam/runner.py documents for the team filter (its
heading noise and landmark random walk, which the agents share).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.sim_speed import machine_reference_ms  # noqa: E402
from evaluation.mrclam import runner as mr  # noqa: E402
from evaluation.mrclam.data import load_dataset  # noqa: E402
from evaluation.mrclam.runs import ekf_slam  # noqa: E402
from evaluation.mrclam.team import team_ekf_slam  # noqa: E402


def default_dataset() -> Path:
    env = os.environ.get("NAO_HOME_MRCLAM_DIR")
    return Path(env) if env else ROOT.parent / "shared" / "datasets" / "mrclam6"


def replay(folder: Path, robots: str, out: Path, *extra: str) -> dict:
    cmd = [sys.executable, "-m", "deploy.mrclam_replay", str(folder), "--robots", robots]
    cmd += ["--out", str(out), *extra]
    t0 = time.monotonic()
    subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    m = json.loads((out / "metrics.json").read_text())
    m["bench_wall_s"] = time.monotonic() - t0
    return m


def _row(m: dict) -> dict:
    keep = (
        "ate_rmse_m",
        "max_error_m",
        "final_error_m",
        "nees_pos",
        "nees_pos_bounds_95",
        "nees_inside_or_below",
    )
    out = {k: m[k] for k in keep if k in m}
    for k in ("team_bytes_per_s", "team_msgs_per_s", "cpu_s"):
        if k in m:
            out[k] = m[k]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset_dir", nargs="?", type=Path, default=None)
    p.add_argument("--robots", default="1-5")
    p.add_argument("--json", type=Path, default=Path("out/coop_benchmark.json"))
    p.add_argument("--kill", type=int, help="also a run with this robot's agent killed 60 s")
    p.add_argument("--runs-dir", type=Path, help="keep the replays' run folders here")
    p.add_argument("--no-gtsam", action="store_true", help="skip single-robot GTSAM (slow)")
    args = p.parse_args(argv)
    folder = args.dataset_dir or default_dataset()
    if not folder.is_dir():
        print(f"MR.CLAM data not found at {folder} (set NAO_HOME_MRCLAM_DIR)", file=sys.stderr)
        return 2
    from deploy.mrclam_replay import parse_robots

    robots = parse_robots(args.robots)
    ref_ms = machine_reference_ms()
    data = load_dataset(folder)
    logs = data.robots
    cfg = mr.mrclam_config(True)
    res: dict[str, dict[str, dict]] = {str(n): {} for n in robots}
    # Centralized baseline, as the runner's --cooperative (every robot of the data set).
    tcfgs = {n: replace(cfg, **mr.TEAM_RANGE_MODEL) for n in logs}
    team = team_ekf_slam(
        logs,
        tcfgs,
        mr.team_slam_config(True),
        True,
        landmark_rw_m2_per_s=mr.TEAM_LANDMARK_RW_M2_PER_S,
    )
    scfg = mr.slam_config(True)
    from evaluation.mrclam.gtsam_batch import gtsam_batch

    for n in robots:
        res[str(n)]["ekf_team"] = _row(mr.evaluate(team[n], logs[n], cfg))
        if args.no_gtsam:
            continue
        first = ekf_slam(logs[n], cfg, scfg, known=True)
        g = gtsam_batch(logs[n], cfg, scfg, calibration=first.extra["calibration"])
        res[str(n)]["gtsam"] = _row(mr.evaluate(g, logs[n], cfg))
    base = args.runs_dir or Path(tempfile.mkdtemp(prefix="coop-bench-"))
    runs = {
        "decentralized": [],
        "decentralized_drop30": ["--drop", "0.3"],
        "ci": ["--method", "ci"],
        "single_ekf": ["--single"],
    }
    if args.kill is not None:
        runs["decentralized_kill"] = ["--kill", str(args.kill)]
    replays = {}
    for name, extra in runs.items():
        m = replay(folder, args.robots, base / name, *extra)
        replays[name] = {
            k: m[k] for k in ("mean_ate_rmse_m", "realtime_factor", "wall_s", "events")
        }
        for n in robots:
            res[str(n)][name] = _row(m["robots"][f"robot{n}"])
    methods = ["ekf_team", *runs] + ([] if args.no_gtsam else ["gtsam"])
    print(f"{'robot':<6}" + "".join(f"{m:>22}" for m in methods))
    for n in robots:
        cells = []
        for m in methods:
            r = res[str(n)][m]
            nees = r.get("nees_pos")
            cells.append(f"{r['ate_rmse_m']:.3f}" + (f" ({nees:.2f})" if nees else ""))
        print(f"{n:<6}" + "".join(f"{c:>22}" for c in cells))
    means = {m: float(np.mean([res[str(n)][m]["ate_rmse_m"] for n in robots])) for m in methods}
    print(f"{'mean':<6}" + "".join(f"{means[m]:>22.3f}" for m in methods))
    for name, r in replays.items():
        bps = [res[str(n)][name].get("team_bytes_per_s") or 0.0 for n in robots]
        cpu = [res[str(n)][name].get("cpu_s") or 0.0 for n in robots]
        ok = all(res[str(n)][name].get("nees_inside_or_below", False) for n in robots)
        print(
            f"{name}: {r['realtime_factor']:.1f}x real time, team bytes/s per agent "
            f"max {max(bps):.0f}, CPU per agent max {max(cpu):.1f} s, "
            f"every NEES inside its 95 % interval or below: {ok}"
        )
    print(f"ATE RMSE m (position NEES); machine_ref_ms {ref_ms:.1f}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(
        json.dumps(
            {
                "dataset": str(folder.name),
                "machine_ref_ms": ref_ms,
                "mean_ate_rmse_m": means,
                "replays": replays,
                "robots": res,
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
