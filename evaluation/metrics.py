"""Run metrics (metrics.json): localization against ground truth, hazards against the
scenario's ground-truth list, registry duplicates, and the sim's own statistics.

Evaluation may read ground truth (the sim's TUM files and the scenario's hazard list); the
agents never do. Localization precision is 1 − ATE RMSE / distance travelled (see
:func:`evaluation.trajectory.localization_precision`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from evaluation import trajectory as ev
from shared.scenario import Scenario

HAZARD_MATCH_RADIUS_M = 0.5  # a registry hazard within this of a true one of its type is a hit


def _load(path: Path):
    t, x, y, th = ev.read_tum(path)
    return t, np.column_stack([x, y, th])


def trajectory_metrics(est_path: Path, truth_path: Path, odom_path: Path | None = None) -> dict:
    t_e, est = _load(est_path)
    t_g, gt = _load(truth_path)
    i_e, i_g = ev.associate(t_e, t_g, max_dt=0.03)
    if len(i_e) < 2:
        return {"error": "too few associated poses"}
    e, g = est[i_e], gt[i_g]
    dist = ev.path_length(gt[:, :2], t_g, resample_dt=0.5)
    raw = ev.ate(e, g)
    out = {
        "distance_m": round(dist, 3),
        "poses": int(len(i_e)),
        "ate_rmse_m": raw.rmse_m,
        "ate_aligned_rmse_m": ev.ate(e, g, align=True).rmse_m,
        "max_error_m": raw.max_m,
        "final_error_m": raw.final_m,
        "rpe_per_m": ev.rpe_per_m(e, g, delta_m=1.0) if dist > 1.0 else None,
        "drift_percent": ev.drift_percent(e, g, dist) if dist > 0 else None,
        "localization_precision": ev.localization_precision(e, g, dist) if dist > 0 else None,
    }
    if odom_path is not None and odom_path.is_file():
        t_o, odo = _load(odom_path)
        j_o, j_g = ev.associate(t_o, t_g, max_dt=0.03)
        if len(j_o) >= 2:
            dr = ev.ate(odo[j_o], gt[j_g])
            out["dead_reckoning_ate_rmse_m"] = dr.rmse_m
            out["dead_reckoning_final_error_m"] = dr.final_m
            out["ekf_vs_dead_reckoning_ratio"] = dr.rmse_m / raw.rmse_m if raw.rmse_m > 0 else None
    return {
        k: (round(v, 5) if isinstance(v, float) and math.isfinite(v) else v) for k, v in out.items()
    }


NEES_SAMPLE_DT_S = 1.0  # NEES sampled once per sim second: neighbouring poses are not independent


def nees_metrics(est_path: Path, cov_path: Path, truth_path: Path) -> dict:
    """Average NEES of the pose (x, y, theta) and of the position alone against truth, sampled
    every NEES_SAMPLE_DT_S, with the 95 % chi-square interval for the effective number of
    independent samples of that series (and, for comparison, the one that treats every sample
    as independent). A consistent filter lands inside the interval; below it is over-cautious,
    above over-confident.
    """
    t_e, est = _load(est_path)
    t_g, gt = _load(truth_path)
    cov = np.loadtxt(cov_path, delimiter=",", skiprows=1, ndmin=2)
    if len(cov) != len(t_e) or not np.allclose(cov[:, 0], t_e, atol=1e-3):
        return {"error": "covariance log does not match the estimate"}
    keep = np.unique(np.floor(t_e / NEES_SAMPLE_DT_S), return_index=True)[1]
    i_e, i_g = ev.associate(t_e[keep], t_g, max_dt=0.03)
    if len(i_e) < 2:
        return {"error": "too few associated poses"}
    rows = keep[i_e]
    xx, xy, xt, yy, yt, tt = (cov[rows, c] for c in range(1, 7))
    P = np.stack(
        [np.stack([xx, xy, xt], -1), np.stack([xy, yy, yt], -1), np.stack([xt, yt, tt], -1)], 1
    )
    err = est[rows] - gt[i_g]
    n = len(rows)
    pose = ev.nees_series(err, P)
    position = ev.nees_series(err[:, :2], P[:, :2, :2])
    n_pose, n_pos = ev.effective_samples(pose), ev.effective_samples(position)
    out: dict[str, Any] = {
        "nees_samples": n,
        "nees_pose": float(pose.mean()),
        "nees_position": float(position.mean()),
        # the samples are correlated over tens of seconds: the interval is the chi-square one
        # for the series' effective number of independent samples (evaluation.trajectory)
        "nees_effective_samples": round(n_pose, 1),
        "nees_pose_bounds_95": [round(b, 3) for b in ev.nees_bounds(3, n_pose)],
        "nees_position_bounds_95": [round(b, 3) for b in ev.nees_bounds(2, n_pos)],
        # the interval as if the n samples were independent (too narrow: see the docstring)
        "nees_pose_bounds_95_iid": [round(b, 3) for b in ev.nees_bounds(3, n)],
    }
    lo, hi = out["nees_pose_bounds_95"]
    out["nees_consistent"] = bool(lo <= out["nees_pose"] <= hi)
    lo, hi = out["nees_pose_bounds_95_iid"]
    out["nees_consistent_iid"] = bool(lo <= out["nees_pose"] <= hi)
    return out


def hazard_metrics(
    hazards: list[dict], scenario: Scenario, radius_m: float = HAZARD_MATCH_RADIUS_M
) -> dict:
    """Greedy nearest matching by type. Cleared hazards are not counted as reported."""
    reported = [h for h in hazards if h.get("state") != "cleared"]
    truth = list(scenario.hazards)
    pairs = sorted(
        (
            (math.dist((h["x_m"], h["y_m"]), t.position_m), i, j)
            for i, h in enumerate(reported)
            for j, t in enumerate(truth)
            if h["hazard_type"] == t.type
        ),
    )
    used_r, used_t, errors, matches = set(), set(), [], []
    duplicates = 0
    for d, i, j in pairs:
        if d > radius_m:
            break
        if i in used_r:
            continue
        if j in used_t:
            duplicates += 1  # a second registry hazard on an already found object
            used_r.add(i)
            continue
        used_r.add(i)
        used_t.add(j)
        errors.append(d)
        matches.append(
            {
                "hazard_id": reported[i]["hazard_id"],
                "truth_id": truth[j].id,
                "type": truth[j].type,
                "error_m": round(d, 3),
            }
        )
    tp = len(used_t)
    fp = len(reported) - tp - duplicates
    per_class = {}
    for cls in sorted({t.type for t in truth} | {h["hazard_type"] for h in reported}):
        n_t = sum(1 for t in truth if t.type == cls)
        n_r = sum(1 for h in reported if h["hazard_type"] == cls)
        hit = sum(1 for m in matches if m["type"] == cls)
        per_class[cls] = {
            "truth": n_t,
            "reported": n_r,
            "matched": hit,
            "precision": hit / n_r if n_r else None,
            "recall": hit / n_t if n_t else None,
        }
    return {
        "reported": len(reported),
        "truth": len(truth),
        "matched": tp,
        "false_positives": fp,
        "registry_duplicates": duplicates,
        "precision": tp / (tp + fp) if (tp + fp) else None,
        "recall": tp / len(truth) if truth else None,
        "median_position_error_m": float(np.median(errors)) if errors else None,
        "p90_position_error_m": float(np.percentile(errors, 90)) if errors else None,
        "per_class": per_class,
        "matches": matches,
    }


def coverage_metrics(
    grid_path: Path, scenario: Scenario, robot_id: str, duration_s: float | None = None
) -> dict:
    """Coverage and occupancy accuracy of one agent's grid_<id>.npz against the scenario's
    true floor plan (definitions in evaluation.coverage): ``coverage`` is the
    fraction of the robot's room's free floor (room minus actual furniture, objects and walls)
    that its grid holds as observed free (camera, sonar and the body's own footprint);
    ``time_to_90_coverage_s`` and ``coverage_over_time`` use the first time each cell became
    free; ``occupancy_accuracy`` is the cell accuracy over the grid's observed cells."""
    from evaluation.coverage import grid_scores

    try:
        room = scenario.robot(robot_id).room
        with np.load(grid_path) as z:
            return grid_scores(
                scenario,
                room,
                z["logodds"],
                z["observed"],
                z["free_since_s"],
                tuple(z["origin"]),
                float(z["resolution"]),
                float(z["known_logodds"]),
                duration_s,
            )
    except (OSError, KeyError, ValueError) as exc:
        return {"error": f"grid: {exc}"}


def compute(run_dir: Path, scenario: Scenario, robot_ids: list[str]) -> dict:
    metrics: dict = {"robots": {}}
    sim_stats = _json(run_dir / "sim_stats.json")
    for rid in robot_ids:
        est, truth = run_dir / f"{rid}_est.tum", run_dir / f"truth_{rid}.tum"
        r: dict = {}
        if est.is_file() and truth.is_file() and est.stat().st_size and truth.stat().st_size:
            r.update(trajectory_metrics(est, truth, run_dir / f"{rid}_odom.tum"))
            cov = run_dir / f"{rid}_est_cov.csv"
            if cov.is_file():
                r.update(nees_metrics(est, cov, truth))
        else:
            r["error"] = "missing trajectory files"
        agent = _json(run_dir / f"agent_{rid}_stats.json")
        if agent:
            r["agent"] = agent
        if sim_stats and "collisions" in sim_stats:
            r["collisions"] = sim_stats["collisions"].get(rid)
        grid = run_dir / f"grid_{rid}.npz"
        if grid.is_file():
            dur = sim_stats.get("sim_time_s") if sim_stats else None
            r.update(coverage_metrics(grid, scenario, rid, dur))
        metrics["robots"][rid] = r
    hazards = _json(run_dir / "hazards.json") or []
    metrics["hazards"] = hazard_metrics(hazards, scenario)
    metrics["hazards_registered"] = hazards
    if sim_stats:
        metrics["sim"] = sim_stats
    from evaluation import team

    try:
        metrics["team"] = team.compute(
            run_dir,
            scenario,
            robot_ids,
            sim_stats,
            hazards,
            metrics["hazards"]["matches"],
            lost=_json(run_dir / "lost_robots.json"),
        )
    except (OSError, KeyError, ValueError) as exc:
        metrics["team"] = {"error": f"team metrics: {exc}"}
    return metrics


def _json(path: Path):
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
