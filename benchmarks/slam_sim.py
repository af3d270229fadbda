"""Simulated-home SLAM benchmark: the whole system under the supervisor, then per robot the
EKF's ATE RMSE vs dead reckoning, average NEES with its 95 % chi-square bounds, and the
estimator's per-frame cost.

    PYTHONPATH=. MUJOCO_GL=egl python benchmarks/slam_sim.py --duration 120 --out out/slam_sim

ATE and dead reckoning come from the run's metrics.json. NEES uses the pose/covariance
history that the agent's estimator keeps (about 1 Hz, in agent_<id>_state.json) against
truth_<id>.tum: NEES_k = e_k^T P_k^-1 e_k over (x, y, theta); the average over N samples of
a consistent filter lies within chi2(3N) quantiles / N (two-sided 95 %). ``--analyse DIR``
re-reads an existing run folder without running anything.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy.stats import chi2


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def read_tum(path: Path) -> np.ndarray:
    """(N, 4) t, x, y, yaw of a planar TUM file."""
    d = np.loadtxt(path, ndmin=2)
    yaw = 2.0 * np.arctan2(d[:, 6], d[:, 7])
    return np.column_stack([d[:, 0], d[:, 1], d[:, 2], yaw])


def nees(history: np.ndarray, truth: np.ndarray) -> tuple[float, int, tuple[float, float]]:
    """Average NEES of (x, y, theta), sample count and the 95 % bounds of the average."""
    vals = []
    for t, x, y, th, pxx, pxy, pyy, pxt, pyt, ptt in history:
        k = int(np.argmin(np.abs(truth[:, 0] - t)))
        if abs(truth[k, 0] - t) > 0.06:
            continue
        e = np.array([x - truth[k, 1], y - truth[k, 2],
                      (th - truth[k, 3] + math.pi) % (2 * math.pi) - math.pi])
        P = np.array([[pxx, pxy, pxt], [pxy, pyy, pyt], [pxt, pyt, ptt]])
        vals.append(float(e @ np.linalg.solve(P, e)))
    n = len(vals)
    if n == 0:
        return float("nan"), 0, (float("nan"), float("nan"))
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n) / n
    return float(np.mean(vals)), n, (float(lo), float(hi))


def analyse(run: Path) -> dict:
    metrics = json.loads((run / "metrics.json").read_text())
    robots = metrics.get("robots", metrics)
    out = {}
    for rid, m in robots.items():
        if not isinstance(m, dict) or "ate_rmse_m" not in m:
            continue
        row = {"distance_m": m.get("distance_m"), "ate_rmse_m": m["ate_rmse_m"],
               "dead_reckoning_ate_rmse_m": m.get("dead_reckoning_ate_rmse_m")}
        dr = row["dead_reckoning_ate_rmse_m"]
        row["dr_over_ekf"] = dr / m["ate_rmse_m"] if dr and m["ate_rmse_m"] > 0 else None
        state = run / f"agent_{rid}_state.json"
        truth = run / f"truth_{rid}.tum"
        if state.is_file() and truth.is_file():
            est = json.loads(state.read_text()).get("estimator", {})
            hist = np.asarray(est.get("history", []), float)
            if len(hist):
                avg, n, (lo, hi) = nees(hist, read_tum(truth))
                row.update({"nees_avg": avg, "nees_samples": n, "nees_95_bounds": [lo, hi],
                            "nees_consistent": bool(lo <= avg <= hi)})
            row.update({"frame_cost_ms": est.get("frame_cost_ms"),
                        "landmarks": est.get("landmarks"), "frames": est.get("frames"),
                        "calibration": est.get("calibration")})
        out[rid] = row
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=120.0, help="sim seconds")
    p.add_argument("--out", type=Path, default=Path("out/slam_sim"), help="run folder")
    p.add_argument("--analyse", type=Path, help="only analyse this existing run folder")
    p.add_argument("--json", type=Path, help="write the table here (default: OUT/slam_sim.json)")
    args, extra = p.parse_known_args(argv)
    run = args.analyse
    if run is None:
        run = args.out
        cmd = [sys.executable, "-m", "deploy.supervisor", "--duration", str(args.duration),
               "--out", str(run), "--router-endpoint", f"tcp/127.0.0.1:{free_port()}",
               "--no-progress", *extra]
        rc = subprocess.call(cmd)
        if rc != 0:
            print(f"supervisor exited {rc}", file=sys.stderr)
            return rc
    res = analyse(run)
    print(f"{'robot':>6} {'dist m':>7} {'EKF ATE':>8} {'DR ATE':>8} {'DR/EKF':>7} "
          f"{'NEES':>6} {'95% bounds':>13} {'ms/frame':>9} {'p95':>6} {'lms':>4}")
    for rid, r in res.items():
        c = r.get("frame_cost_ms") or {}
        b = r.get("nees_95_bounds", [float("nan")] * 2)
        print(f"{rid:>6} {r['distance_m'] or 0:7.1f} {r['ate_rmse_m']:8.3f} "
              f"{r['dead_reckoning_ate_rmse_m'] or float('nan'):8.3f} "
              f"{r['dr_over_ekf'] or float('nan'):7.1f} {r.get('nees_avg', float('nan')):6.2f} "
              f"{b[0]:6.2f}-{b[1]:<6.2f} {c.get('mean', float('nan')):9.3f} "
              f"{c.get('p95', float('nan')):6.3f} {r.get('landmarks') or 0:4d}")
    out = args.json or run / "slam_sim.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
