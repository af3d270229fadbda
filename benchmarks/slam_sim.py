"""Simulated-home SLAM benchmark: the whole system under the supervisor, then per robot the
EKF's ATE RMSE vs dead reckoning, average NEES with its 95 % chi-square bounds, and the
estimator's per-frame cost.

    PYTHONPATH=. MUJOCO_GL=egl python benchmarks/slam_sim.py --duration 120 --out out/slam_sim

ATE and dead reckoning come from the run's metrics.json. NEES uses the pose/covariance
history that the agent's estimator keeps (about 1 Hz, in agent_<id>_state.json) against
truth_<id>.tum: NEES_k = e_k^T P_k^-1 e_k over (x, y, theta); the average over N samples of
a consistent filter lies within chi2(3N) quantiles / N (two-sided 95 %), N the series'
effective number of independent samples (its errors are correlated over many seconds).
``--analyse DIR``
re-reads an existing run folder without running anything.

Offline replay (seconds instead of a whole-system run): with ``NAO_ESTIMATOR_TRACE=DIR`` in
the environment every agent estimator writes its inputs to DIR; then

    python benchmarks/slam_sim.py --analyse RUN --replay DIR [--set max_per_frame=6 ...]

feeds them to a fresh AgentEstimator (FeatureSlamConfig fields overridden by ``--set``) and
reports ATE of its 1 Hz history, NEES and ms/frame, next to the pose-only filterpy EKF
(estimator.pose_ekf: odometry and inertial yaw, no map) on the same inputs as a second
baseline after dead reckoning; ``--noise`` also prints the feature
sightings' range/bearing error against range (world points from truth, by point id), the
data behind the range-noise model. ``--sonar`` fuses the traced sonar readings against the
run's plan (scenario.toml in RUN; without it the replay ignores them, as the filter did
before the sonar update); ``--sonar-noise`` prints the sonar residuals against the plan's
prediction from the true pose, per case (perp/edge/vertex, wall/furniture) and range.
``--set sonar.FIELD=V`` overrides SonarUpdateConfig, ``--set ekf.FIELD=V`` EkfConfig and
``--set pose_std=a,b,c`` the start pose std.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from dataclasses import fields, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from evaluation.trajectory import effective_samples, nees_bounds, nees_series
from shared import tum as shared_tum
from shared.net import free_port


def read_tum(path: Path) -> np.ndarray:
    """(N, 4) t, x, y, yaw of a planar TUM file."""
    return np.column_stack(shared_tum.read_tum(path))


def nees(history: np.ndarray, truth: np.ndarray) -> tuple[float, int, tuple[float, float]]:
    """Average NEES of (x, y, theta), sample count and the 95 % bounds of the average for the
    series' effective number of independent samples (evaluation.trajectory.effective_samples)."""
    errs, covs = [], []
    for t, x, y, th, pxx, pxy, pyy, pxt, pyt, ptt in history:
        k = int(np.argmin(np.abs(truth[:, 0] - t)))
        if abs(truth[k, 0] - t) > 0.06:
            continue
        errs.append([x - truth[k, 1], y - truth[k, 2], th - truth[k, 3]])  # angle wrapped there
        covs.append([[pxx, pxy, pxt], [pxy, pyy, pyt], [pxt, pyt, ptt]])
    if not errs:
        return float("nan"), 0, (float("nan"), float("nan"))
    vals = nees_series(errs, covs)
    lo, hi = nees_bounds(3, effective_samples(vals))
    return float(np.mean(vals)), len(vals), (float(lo), float(hi))


def analyse(run: Path) -> dict:
    metrics = json.loads((run / "metrics.json").read_text())
    robots = metrics.get("robots", metrics)
    out = {}
    for rid, m in robots.items():
        if not isinstance(m, dict) or "ate_rmse_m" not in m:
            continue
        row = {
            "distance_m": m.get("distance_m"),
            "ate_rmse_m": m["ate_rmse_m"],
            "dead_reckoning_ate_rmse_m": m.get("dead_reckoning_ate_rmse_m"),
        }
        dr = row["dead_reckoning_ate_rmse_m"]
        row["dr_over_ekf"] = dr / m["ate_rmse_m"] if dr and m["ate_rmse_m"] > 0 else None
        state = run / f"agent_{rid}_state.json"
        truth = run / f"truth_{rid}.tum"
        if state.is_file() and truth.is_file():
            est = json.loads(state.read_text()).get("estimator", {})
            hist = np.asarray(est.get("history", []), float)
            if len(hist):
                avg, n, (lo, hi) = nees(hist, read_tum(truth))
                row.update(
                    {
                        "nees_avg": avg,
                        "nees_samples": n,
                        "nees_95_bounds": [lo, hi],
                        "nees_consistent": bool(lo <= avg <= hi),
                    }
                )
            row.update(
                {
                    "frame_cost_ms": est.get("frame_cost_ms"),
                    "landmarks": est.get("landmarks"),
                    "frames": est.get("frames"),
                    "calibration": est.get("calibration"),
                }
            )
        out[rid] = row
    return out


def _load_trace(path: Path) -> list:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _truth_for(init: list, run: Path) -> tuple[str, np.ndarray] | None:
    """The robot whose truth starts nearest the trace's initial pose (within 0.5 m: under a
    realism profile a robot is put down some decimetres off its planned start)."""
    best = None
    for tp in sorted(run.glob("truth_*.tum")):
        tr = read_tum(tp)
        d = math.hypot(tr[0, 1] - init[1], tr[0, 2] - init[2])
        if d < 0.5 and (best is None or d < best[0]):
            best = (d, tp.stem[len("truth_") :], tr)
    return (best[1], best[2]) if best is not None else None


def _typed(cls, overrides: dict):
    """A config dataclass with string overrides converted to its fields' types."""
    kinds = {f.name: f.type for f in fields(cls)}

    def conv(k, v):
        t = kinds[k]
        if t in ("bool", bool):
            return str(v).lower() in ("1", "true", "yes")
        return int(v) if t in ("int", int) else float(v)

    return replace(cls(), **{k: conv(k, v) for k, v in overrides.items()})


def replay(trace: list, overrides: dict, sonar_map=None):
    """Run a fresh AgentEstimator over a recorded input trace; returns it. Overrides named
    ``sonar.FIELD`` go to SonarUpdateConfig, ``ekf.FIELD`` to EkfConfig, ``pose_std=a,b,c``
    replaces the start pose std, the others to FeatureSlamConfig. Sonar readings are fused
    against ``sonar_map`` (None: ignored, as without the sonar update)."""
    from services.robot_agent.estimator.agent import AgentEstimator, FeatureSlamConfig
    from services.robot_agent.estimator.pose_ekf import EkfConfig
    from services.robot_agent.estimator.sonar_map import SonarUpdateConfig

    ov = dict(overrides)
    pose_std = ov.pop("pose_std", None)
    groups = {"sonar": {}, "ekf": {}, "": {}}
    for k, v in ov.items():
        g, _, name = k.rpartition(".")
        groups[g][name] = v
    fc = _typed(FeatureSlamConfig, groups[""])
    sc = _typed(SonarUpdateConfig, groups["sonar"])
    ec = _typed(EkfConfig, groups["ekf"])
    _, x, y, th, std = trace[0]
    if pose_std is not None:
        std = [float(v) for v in pose_std.split(",")]
    est = AgentEstimator(ec, x, y, th, pose_std=tuple(std), features=fc, sonar=sc)
    for rec in trace[1:]:
        if rec[0] == "odom":
            est.predict_odometry(*rec[1:])
        elif rec[0] == "yaw":
            est.update_yaw(rec[1], rec[2])
        elif rec[0] == "feat":
            obs = [
                SimpleNamespace(point_id=i, confirmed=c, range_m=r, bearing_rad=b)
                for i, c, r, b in rec[2]
            ]
            est.observe_features(rec[1], obs)
        elif rec[0] == "sonar":
            est.update_sonar(rec[1], rec[2], rec[3], sonar_map)
        elif rec[0] == "pose_fix":
            est.update_pose_fix(rec[1], rec[2])
    return est


def replay_pose_ekf(trace: list, overrides: dict) -> np.ndarray:
    """The pose-only filterpy EKF (estimator.pose_ekf.PoseEkf: odometry, the inertial yaw as
    an absolute heading, no map) over the same trace: the baseline that shows what the map
    (features, sonar) adds. History rows as AgentEstimator's, sampled at the same frame times."""
    from services.robot_agent.estimator.pose_ekf import EkfConfig, PoseEkf

    ekf_ov = {k.partition(".")[2]: v for k, v in overrides.items() if k.startswith("ekf.")}
    _, x, y, th, std = trace[0]
    if "pose_std" in overrides:
        std = [float(v) for v in overrides["pose_std"].split(",")]
    ekf = PoseEkf(_typed(EkfConfig, ekf_ov), x, y, th, pose_std=tuple(std))
    hist, next_t = [], -1.0
    for rec in trace[1:]:
        if rec[0] == "odom":
            ekf.predict_odometry(rec[1], rec[2], rec[3], dt_s=rec[4] or 0.0)
        elif rec[0] == "yaw":
            ekf.update_yaw(rec[1], rec[2])
        elif rec[0] == "feat" and rec[1] >= next_t:
            next_t = rec[1] + 1.0
            P = ekf.cov
            cov = (P[0, 0], P[0, 1], P[1, 1], P[0, 2], P[1, 2], P[2, 2])
            hist.append([round(rec[1], 3), *ekf.pose, *cov])
    return np.asarray(hist, float).reshape(-1, 10)


def _ate(hist: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """RMSE and max of the position error of history rows against the nearest truth sample."""
    err = []
    for h in hist:
        k = int(np.argmin(np.abs(truth[:, 0] - h[0])))
        err.append(math.hypot(h[1] - truth[k, 1], h[2] - truth[k, 2]))
    if not err:
        return float("nan"), float("nan")
    return float(np.sqrt(np.mean(np.square(err)))), float(np.max(err))


def sonar_noise(trace: list, truth: np.ndarray, sonar_map) -> dict:
    """Each sonar reading against the plan's prediction from the true pose (the data behind
    the sonar noise model and gating): per case (perp/edge/vertex) and range bin the robust
    std and bias of the residual, and the share of gross outliers (> 0.15 m)."""
    from services.robot_agent.estimator.sonar_map import SonarUpdateConfig

    sc = SonarUpdateConfig()
    g = sonar_map.geom
    rows = []
    for rec in trace:
        if rec[0] != "sonar":
            continue
        k = int(np.argmin(np.abs(truth[:, 0] - rec[1])))
        if abs(truth[k, 0] - rec[1]) > 0.03:
            continue
        for side, z in (("left", rec[2]), ("right", rec[3])):
            if (
                z is None
                or z <= g.sonar_min_range_m + sc.min_margin_m
                or z >= g.sonar_max_range_m - sc.max_margin_m
            ):
                continue
            p = sonar_map.predict(truth[k, 1:4], side)
            if p.kind == "none":
                continue
            amb = p.second_m - p.range_m < sc.ambiguity_m
            wall = bool(sonar_map.is_wall[p.face])
            rows.append((p.kind, amb, wall, p.range_m, z - p.range_m))
    out = {}
    for kind in ("perp", "edge", "vertex"):
        for amb in (False, True):
            for wall in (True, False):
                sel = [r for r in rows if r[0] == kind and r[1] == amb and r[2] == wall]
                if len(sel) < 10:
                    continue
                a = np.asarray([(r[3], r[4]) for r in sel])
                key = f"{kind}{'-ambiguous' if amb else ''}-{'wall' if wall else 'furniture'}"
                bins = []
                for lo in np.arange(0.25, 2.5, 0.5):
                    m = (a[:, 0] >= lo) & (a[:, 0] < lo + 0.5)
                    if m.sum() < 10:
                        continue
                    e = a[m, 1]
                    inl = e[np.abs(e) < 0.15]
                    med = float(np.median(inl)) if len(inl) else float("nan")
                    mad = 1.4826 * float(np.median(np.abs(inl - med))) if len(inl) else float("nan")
                    bins.append(
                        {
                            "range_m": float(lo + 0.25),
                            "n": int(m.sum()),
                            "bias_m": med,
                            "std_m": mad,
                            "outliers": float(np.mean(np.abs(e) >= 0.15)),
                        }
                    )
                out[key] = {"n": len(sel), "bins": bins}
    return out


def feature_noise(trace: list, truth: np.ndarray) -> list[tuple[float, float, float, int]]:
    """(range bin centre, range error std, bearing error std, count): each sighting against
    its point's mean world position (all sightings of the point, placed with true poses)."""
    rows = []
    for rec in trace:
        if rec[0] != "feat":
            continue
        k = int(np.argmin(np.abs(truth[:, 0] - rec[1])))
        if abs(truth[k, 0] - rec[1]) > 0.06:
            continue
        _, x, y, th = truth[k]
        for i, _c, r, b in rec[2]:
            rows.append((i, x, y, th, r, b))
    if not rows:
        return []
    a = np.asarray(rows)
    wx = a[:, 1] + a[:, 4] * np.cos(a[:, 3] + a[:, 5])
    wy = a[:, 2] + a[:, 4] * np.sin(a[:, 3] + a[:, 5])
    ids = a[:, 0].astype(int)
    uniq, inv, cnt = np.unique(ids, return_inverse=True, return_counts=True)
    mx = np.bincount(inv, wx) / cnt
    my = np.bincount(inv, wy) / cnt
    dx, dy = mx[inv] - a[:, 1], my[inv] - a[:, 2]
    er = a[:, 4] - np.hypot(dx, dy)
    eb = (a[:, 5] - (np.arctan2(dy, dx) - a[:, 3]) + math.pi) % (2 * math.pi) - math.pi
    keep = cnt[inv] >= 5
    out = []
    for lo in np.arange(0.25, 3.0, 0.25):
        m = keep & (a[:, 4] >= lo) & (a[:, 4] < lo + 0.25)
        if m.sum() >= 20:
            # Robust std (1.4826 MAD): a few wrong matches must not dominate.
            sr = 1.4826 * np.median(np.abs(er[m] - np.median(er[m])))
            sb = 1.4826 * np.median(np.abs(eb[m] - np.median(eb[m])))
            out.append((float(lo + 0.125), float(sr), float(sb), int(m.sum())))
    return out


def plan_sonar_map(run: Path):
    """The sonar map of the run's scenario plan (scenario.toml in the run folder)."""
    from services.robot_agent.estimator.sonar_map import SonarMap
    from shared.scenario import load_scenario

    return SonarMap.from_plan(load_scenario(run / "scenario.toml").plan())


def replay_all(
    run: Path,
    tdir: Path,
    overrides: dict,
    noise: bool,
    sonar: bool = False,
    sonar_stats: bool = False,
) -> dict:
    out = {}
    smap = plan_sonar_map(run) if (sonar or sonar_stats) else None
    for tp in sorted(tdir.glob("trace_*.jsonl")):
        trace = _load_trace(tp)
        if not trace or trace[0][0] != "init":
            continue
        hit = _truth_for(trace[0], run)
        if hit is None:
            continue
        rid, truth = hit
        est = replay(trace, overrides, smap if sonar else None)
        rep = est.report()
        hist = np.asarray(rep["history"], float)
        avg, n, (lo, hi) = nees(hist, truth)
        ate, max_err = _ate(hist, truth)
        steps = np.hypot(np.diff(truth[:, 1]), np.diff(truth[:, 2]))
        base = replay_pose_ekf(trace, overrides)
        b_ate, b_max = _ate(base, truth)
        b_avg, _, b_bounds = nees(base, truth)
        row = {
            "ate_rmse_m": ate,
            "max_error_m": max_err,
            "distance_m": float(np.sum(steps[truth[1:, 0] <= hist[-1, 0]])) if len(hist) else 0.0,
            "nees_avg": avg,
            "nees_samples": n,
            "nees_95_bounds": [lo, hi],
            "frame_cost_ms": rep["frame_cost_ms"],
            "frame_cpu_ms": rep["frame_cpu_ms"],
            "landmarks": rep["landmarks"],
            "sonar": rep.get("sonar"),
            "frames": rep["frames"],
            "calibration": rep["calibration"],
            "pose_ekf": {
                "ate_rmse_m": b_ate,
                "max_error_m": b_max,
                "nees_avg": b_avg,
                "nees_95_bounds": list(b_bounds),
            },
        }
        if noise:
            row["feature_noise"] = feature_noise(trace, truth)
        if sonar_stats:
            row["sonar_noise"] = sonar_noise(trace, truth, smap)
        out[rid] = row
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=120.0, help="sim seconds")
    p.add_argument("--out", type=Path, default=Path("out/slam_sim"), help="run folder")
    p.add_argument("--analyse", type=Path, help="only analyse this existing run folder")
    p.add_argument("--json", type=Path, help="write the table here (default: OUT/slam_sim.json)")
    p.add_argument(
        "--replay",
        type=Path,
        help="replay the estimator traces in this folder (needs --analyse RUN for the truth)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="FeatureSlamConfig override for --replay (repeatable)",
    )
    p.add_argument("--noise", action="store_true", help="with --replay: feature error vs range")
    p.add_argument(
        "--sonar",
        action="store_true",
        help="with --replay: fuse the traced sonar readings against the run's plan",
    )
    p.add_argument(
        "--sonar-noise",
        action="store_true",
        help="with --replay: sonar residuals against the plan from the true pose",
    )
    args, extra = p.parse_known_args(argv)
    if args.replay is not None:
        if args.analyse is None:
            p.error("--replay needs --analyse RUN")
        ov = dict(kv.split("=", 1) for kv in args.set)
        res = replay_all(args.analyse, args.replay, ov, args.noise, args.sonar, args.sonar_noise)
        print(f"replay {ov}{' with sonar' if args.sonar else ''}")
        print(
            f"{'robot':>6} {'dist m':>7} {'ATE 1Hz':>8} {'max':>6} {'NEES':>6} {'95% bounds':>13} "
            f"{'ms/frame':>9} {'p95':>6} {'cpu ms':>6} {'lms':>4}  calibration"
        )
        for rid, r in res.items():
            c, b = r["frame_cost_ms"], r["nees_95_bounds"]
            print(
                f"{rid:>6} {r['distance_m']:7.1f} {r['ate_rmse_m']:8.3f} {r['max_error_m']:6.3f} "
                f"{r['nees_avg']:6.2f} {b[0]:6.2f}-{b[1]:<6.2f} "
                f"{c['mean']:9.3f} {c['p95']:6.3f} {r['frame_cpu_ms']['mean']:6.3f} "
                f"{r['landmarks']:4d}  " + " ".join(f"{v:.4f}" for v in r["calibration"])
            )
            pb = r["pose_ekf"]
            print(
                f"        pose-only filterpy EKF: ATE {pb['ate_rmse_m']:.3f} max "
                f"{pb['max_error_m']:.3f} NEES {pb['nees_avg']:.2f}"
            )
            if args.sonar and r.get("sonar"):
                print("        sonar " + " ".join(f"{k}={v}" for k, v in r["sonar"].items()))
            for rng, sr, sb, n in r.get("feature_noise", []):
                print(
                    f"        r {rng:4.2f} m: range std {sr:.3f} m, bearing std {sb:.4f} rad"
                    f" (n={n})"
                )
            for key, v in r.get("sonar_noise", {}).items():
                print(f"        sonar {key}: n={v['n']}")
                for bn in v["bins"]:
                    print(
                        f"          r {bn['range_m']:4.2f} m: n={bn['n']:5d} bias "
                        f"{bn['bias_m']:+.4f} std {bn['std_m']:.4f} outliers "
                        f"{bn['outliers']:.3f}"
                    )
        if args.json:
            args.json.write_text(json.dumps(res, indent=2))
        return 0
    run = args.analyse
    if run is None:
        run = args.out
        cmd = [
            sys.executable,
            "-m",
            "deploy.supervisor",
            "--duration",
            str(args.duration),
            "--out",
            str(run),
            "--router-endpoint",
            f"tcp/127.0.0.1:{free_port()}",
            "--no-progress",
            *extra,
        ]
        rc = subprocess.call(cmd)
        if rc != 0:
            print(f"supervisor exited {rc}", file=sys.stderr)
            return rc
    res = analyse(run)
    print(
        f"{'robot':>6} {'dist m':>7} {'EKF ATE':>8} {'DR ATE':>8} {'DR/EKF':>7} "
        f"{'NEES':>6} {'95% bounds':>13} {'ms/frame':>9} {'p95':>6} {'lms':>4}"
    )
    for rid, r in res.items():
        c = r.get("frame_cost_ms") or {}
        b = r.get("nees_95_bounds", [float("nan")] * 2)
        print(
            f"{rid:>6} {r['distance_m'] or 0:7.1f} {r['ate_rmse_m']:8.3f} "
            f"{r['dead_reckoning_ate_rmse_m'] or float('nan'):8.3f} "
            f"{r['dr_over_ekf'] or float('nan'):7.1f} {r.get('nees_avg', float('nan')):6.2f} "
            f"{b[0]:6.2f}-{b[1]:<6.2f} {c.get('mean', float('nan')):9.3f} "
            f"{c.get('p95', float('nan')):6.3f} {r.get('landmarks') or 0:4d}"
        )
    out = args.json or run / "slam_sim.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
