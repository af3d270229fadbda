"""``nao-home mrclam DATASET_DIR --robot N ... --correspondences known|unknown --json OUT``.

Runs dead reckoning, range-bearing EKF-SLAM (landmarks not given) and GTSAM batch smoothing
(with --cooperative also the team EKF-SLAM of team.py, its RTS smoothing and its
GTSAM counterpart) on MR.CLAM robot logs and reports, per robot and method, ATE RMSE (no
alignment: every method starts at the ground-truth pose of the first odometry record), max
and final error, path length, runtime and, for methods with covariances, position NEES.
Ground truth is used only for that start pose and for scoring.
See runs.py for the time-lag and calibration choices.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from evaluation import trajectory as ev
from services.robot_agent.estimator.association import AssociationConfig, chi2_gate
from services.robot_agent.estimator.slam import SlamConfig

from .data import RobotLog, load_dataset
from .runs import MrclamConfig, Trajectory, dead_reckoning, ekf_slam, estimate_lag
from .team import team_ekf_slam_rts

DEFAULT_METHODS = ("ekf", "ekf_calibrated", "ekf_rts", "dead_reckoning", "gtsam")
# Opt-in (--methods): the iterated smoother runs the filter several times over.
METHODS = (*DEFAULT_METHODS, "ekf_ieks", "gtsam_causal")
# How each method is described in reports.
METHOD_NOTES = {
    "ekf": "EKF-SLAM, one causal pass",
    "ekf_calibrated": "EKF-SLAM started from the odometry calibration of a first EKF pass (offline)",
    "ekf_rts": "ekf smoothed by a Rauch-Tung-Striebel backward pass (offline, like gtsam; known "
    "correspondences only; runtime = forward + backward pass)",
    "ekf_ieks": "iterated extended Kalman smoother: ekf + RTS relinearised about the previous "
    "smoothed run, line-searched on the smoothing cost (offline; known correspondences only)",
    "gtsam_causal": "GTSAM incremental (iSAM2), each pose estimated at its own time (causal, the "
    "counterpart of ekf); odometry calibrated with the EKF's estimate at that time",
    "ekf_cooperative": "EKF-SLAM + sightings of other robots at their EKF estimates (--cooperative)",
    "ekf_team": "one EKF-SLAM over all robots and their shared map, every robot's sightings in "
    "time order (--cooperative; runtime = the whole team's)",
    "ekf_team_rts": "ekf_team smoothed by a Rauch-Tung-Striebel backward pass over its "
    "stored update instants (offline; runtime = forward + backward pass, whole team)",
    "dead_reckoning": "lagged held commands, uncalibrated",
    "gtsam": "GTSAM batch (LM, Huber), odometry calibrated with the EKF's estimate when it ran",
    "gtsam_team": "GTSAM batch over all robots, the shared map and the robot-to-robot sightings, "
    "odometry calibrated with the team EKF's final estimates (--cooperative; like gtsam, it "
    "always uses the barcodes)",
}


def slam_config(known: bool = True) -> SlamConfig:
    """The EKF-SLAM settings used on MR.CLAM. Known correspondences: robust sightings instead
    of a hard gate (a wide gate, Huber weights). Unknown ones: see below and
    services/robot_agent/estimator/association.py."""
    if known:
        return SlamConfig(huber_chi2=4.0, gate_chi2=100.0, new_landmark_chi2=100.0)
    # The sightings of one instant are associated jointly (association.py): chi-square
    # gates at 99 %, a pairing must be 10x as likely as any free rival, a landmark needs
    # confirm_hits consistent sightings; the updates are iterated (first sightings at an
    # uncertain heading are nonlinear). Probabilities and counts only: nothing in metres.
    return SlamConfig(
        huber_chi2=4.0,
        gate_chi2=chi2_gate(2, 0.99),
        new_landmark_chi2=chi2_gate(2, 0.99),
        iterations=3,
        confirm_hits=3,
        tentative_updates_pose=False,
        association=AssociationConfig(min_likelihood_ratio=10.0),
    )


def mrclam_config(known: bool = True) -> MrclamConfig:
    """How the logs are fed to the estimators: the measured range model (std growing with
    range) in both modes. Until #25 unknown correspondences kept a flat 0.2 m std with which
    their distance gates had been tuned on Dataset 6; the chi-square gates need no such
    setting (``known`` is kept for callers)."""
    del known
    return MrclamConfig()


# Range std of the team filter, in both correspondence modes (see mrclam_config).
TEAM_RANGE_MODEL = {
    "range_std_m": MrclamConfig.range_std_m,
    "range_std_per_m": MrclamConfig.range_std_per_m,
}


# Heading noise of the team methods while moving, rad/sqrt(s): measured on Dataset 6 against
# ground truth (diagnosis only) over 1-16 s windows of calibrated odometry, 0.021-0.032 per
# robot (the single-robot filter keeps SlamConfig's 0.02, with which its gates were tuned).
TEAM_ROT_STD_PER_SQRT_S = 0.028
# Landmark random walk of the team methods, m^2/s (see team_ekf_slam: a stand-in for the
# sightings' time-correlated errors). Chosen on Dataset 6 for consistency: the team EKF's
# position NEES 4.30 -> 2.33 (2 expected) with ATE unchanged (mean 0.144 -> 0.143 m);
# 3e-5 gives 3.25, 3e-4 gives 1.73 and ATE 0.152. A tuned value, not a measured one.
TEAM_LANDMARK_RW_M2_PER_S = 1e-4


def team_slam_config(known: bool = True) -> SlamConfig:
    """slam_config with the team methods' measured heading noise (both modes)."""
    return replace(slam_config(known), rot_std_per_sqrt_s=TEAM_ROT_STD_PER_SQRT_S)


def slice_log(log: RobotLog, start_s: float, end_s: float) -> RobotLog:
    """The part of a log between start_s and end_s seconds after its first odometry record."""
    t0 = log.odom[0, 0]
    a, b = t0 + start_s, t0 + end_s

    def cut(arr):
        return arr[(arr[:, 0] >= a) & (arr[:, 0] <= b)]

    return replace(log, odom=cut(log.odom), meas=cut(log.meas), gt=cut(log.gt))


def position_nees(tr: Trajectory, t: np.ndarray, err: np.ndarray) -> dict:
    """Average position NEES (2 dof: 2 for a consistent estimate) of the errors ``err`` at
    times ``t``, the covariance interpolated between the trajectory's records, with the 95 %
    chi-square interval for the series' effective number of independent samples."""
    assert tr.cov_xy is not None  # only called for methods with covariances
    c = np.column_stack([np.interp(t, tr.t, tr.cov_xy[:, k]) for k in range(3)])
    cov = np.stack([c[:, 0], c[:, 1], c[:, 1], c[:, 2]], axis=1).reshape(-1, 2, 2)
    series = ev.nees_series(err, cov)
    lo, hi = ev.nees_bounds(2, ev.effective_samples(series))
    return {"nees_pos": float(np.mean(series)), "nees_pos_bounds_95": [lo, hi]}


def evaluate(tr: Trajectory, log: RobotLog, cfg: MrclamConfig) -> dict:
    """Metrics of one trajectory against ground truth (resampled to cfg.eval_dt_s)."""
    te = np.arange(tr.t[0], tr.t[-1], cfg.eval_dt_s)
    th = np.unwrap(tr.theta)
    est = np.column_stack(
        [np.interp(te, tr.t, tr.x), np.interp(te, tr.t, tr.y), np.interp(te, tr.t, th)]
    )
    i, j = ev.associate(te, log.gt[:, 0], cfg.eval_max_dt_s)
    gt = log.gt[j, 1:4]
    e = est[i]
    stats = ev.ate(e, gt)
    gt_len = ev.path_length(log.gt[:, 1:3], t=log.gt[:, 0], resample_dt=0.5)
    duration = float(log.odom[-1, 0] - log.odom[0, 0])
    out = {
        "ate_rmse_m": stats.rmse_m,
        "max_error_m": stats.max_m,
        "final_error_m": stats.final_m,
        "ate_rmse_aligned_m": ev.ate(e, gt, align=True).rmse_m,
        "path_length_m": ev.path_length(est[:, :2]),
        "gt_path_length_m": gt_len,
        "localization_precision": 1.0 - stats.rmse_m / gt_len if gt_len > 0 else float("nan"),
        "runtime_s": tr.runtime_s,
        "realtime_factor": duration / max(tr.runtime_s, 1e-9),
        "evaluated_poses": int(len(i)),
    }
    if tr.cov_xy is not None:
        out.update(position_nees(tr, te[i], e[:, :2] - gt[:, :2]))
    if "cpu_s" in tr.extra:  # CPU time, the honest cost when the machine is shared
        out["cpu_s"] = tr.extra["cpu_s"]
        out["realtime_factor_cpu"] = duration / max(tr.extra["cpu_s"], 1e-9)
    return out


def run_robot(
    log: RobotLog,
    cfg: MrclamConfig,
    scfg: SlamConfig,
    known: bool,
    methods=DEFAULT_METHODS,
    others: dict[int, Trajectory] | None = None,
    ekf: Trajectory | None = None,
    team: Trajectory | None = None,
    team_gtsam: Trajectory | None = None,
    team_rts: Trajectory | None = None,
) -> tuple[dict, dict]:
    """``others``: other robots' EKF trajectories (adds "ekf_cooperative"); ``ekf``: this
    robot's EKF run if already done; ``team``, ``team_gtsam``, ``team_rts``: its
    trajectories from the team EKF, the team GTSAM batch and the team EKF's RTS smoothing
    (add "ekf_team", "gtsam_team", "ekf_team_rts")."""
    trajs: dict[str, Trajectory] = {}
    stored = None
    if ("ekf_rts" in methods or "gtsam_causal" in methods) and known:
        from .single_rts import ekf_slam_rts

        # Its forward pass is not reused as "ekf": the stored copies make it slower, and
        # its round-off differs (robot 2 of Dataset 6: 0.391 against 0.399 m).
        stored = ekf_slam_rts(log, cfg, scfg)
        if "ekf_rts" in methods:
            trajs["ekf_rts"] = stored[1]
    if "ekf_ieks" in methods and known:
        from .single_ieks import ekf_slam_ieks

        trajs["ekf_ieks"] = ekf_slam_ieks(log, cfg, scfg)
    if "gtsam_causal" in methods and stored is not None:
        from .gtsam_causal import gtsam_causal

        track = stored[0].extra["calibration_track"]  # the filter's calibration at each time
        trajs["gtsam_causal"] = gtsam_causal(log, cfg, scfg, calibration_track=track)
    if "ekf" in methods or "gtsam" in methods:
        trajs["ekf"] = ekf if ekf is not None else ekf_slam(log, cfg, scfg, known=known)
    if "ekf_calibrated" in methods:
        trajs["ekf_calibrated"] = ekf_slam(log, cfg, scfg, known=known, calibration_pass=True)
    if others is not None:
        trajs["ekf_cooperative"] = ekf_slam(log, cfg, scfg, known=known, others=others)
    if team is not None:
        trajs["ekf_team"] = team
    if team_rts is not None:
        trajs["ekf_team_rts"] = team_rts
    if team_gtsam is not None:
        trajs["gtsam_team"] = team_gtsam
    if "dead_reckoning" in methods:
        trajs["dead_reckoning"] = dead_reckoning(log, cfg)
    if "gtsam" in methods:
        from .gtsam_batch import gtsam_batch  # gtsam is optional for the agent itself

        trajs["gtsam"] = gtsam_batch(log, cfg, scfg, calibration=trajs["ekf"].extra["calibration"])
    if "ekf" not in methods:
        trajs.pop("ekf", None)
    metrics = {m: evaluate(tr, log, cfg) for m, tr in trajs.items()}
    for m, tr in trajs.items():
        x = tr.extra
        if m.startswith("ekf"):
            metrics[m].update(
                {
                    "speed_scale": x["speed_scale"],
                    "turn_scale": x["turn_scale"],
                    "calibration": list(x["calibration"]),
                    "landmarks": x["landmarks"],
                    "counts": x["counts"],
                    "robot_sightings": x["robot_sightings"],
                }
            )
    return metrics, trajs


def format_table(results: dict) -> str:
    cols = (
        "ate_rmse_m",
        "max_error_m",
        "final_error_m",
        "path_length_m",
        "runtime_s",
        "realtime_factor_cpu",
    )
    lines = [f"{'robot':>5} {'method':<15}" + "".join(f"{c:>20}" for c in cols)]
    for robot, per in results.items():
        for m, r in per.items():
            lines.append(
                f"{robot:>5} {m:<15}" + "".join(f"{r.get(c, float('nan')):>20.3f}" for c in cols)
            )
    for m in (*METHODS, "ekf_cooperative", "ekf_team", "ekf_team_rts", "gtsam_team"):
        vals = [per[m]["ate_rmse_m"] for per in results.values() if m in per]
        if vals:
            lines.append(f"{'mean':>5} {m:<15}{np.mean(vals):>20.3f}")
    return "\n".join(lines)


def _lag_arg(text: str) -> float | str:
    if text == "auto":
        return text
    v = float(text)
    if not 0.0 <= v < 5.0:
        raise argparse.ArgumentTypeError("lag must be in [0, 5) s or 'auto'")
    return v


# The documented 0.16-0.20 s, widened: on Dataset 6 the likelihood peaks at 0.23-0.30 s (the
# robots' acceleration limits add to the pure delay).
AUTO_LAGS_S = (0.10, 0.175, 0.25, 0.325, 0.40)
AUTO_LAG_WINDOW_S = 300.0  # enough sightings to score a lag, a third of a log's cost


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="nao-home mrclam", description=__doc__.splitlines()[0])
    p.add_argument("dataset_dir", type=Path, help="MR.CLAM dataset folder (.dat or .dat.gz)")
    p.add_argument("--robot", type=int, action="append", help="robot number (repeatable)")
    p.add_argument("--correspondences", choices=("known", "unknown"), default="known")
    p.add_argument("--json", type=Path, help="write results here")
    p.add_argument(
        "--cooperative",
        action="store_true",
        help="also run EKF-SLAM that uses sightings of the other robots, placed at "
        "their own (non-cooperative) EKF estimates, and one team EKF-SLAM over all "
        "robots and their shared map: needs every robot's logs",
    )
    p.add_argument(
        "--methods",
        default=",".join(DEFAULT_METHODS),
        help=f"comma-separated, of {','.join(METHODS)}",
    )
    p.add_argument(
        "--lag-s",
        type=_lag_arg,
        default=MrclamConfig.lag_s,
        help="command-to-motion delay in seconds, or 'auto': per robot, the lag "
        "whose EKF best predicts the robot's own sightings (no ground truth; "
        "first 300 s, 0.10-0.40 s grid; every method then uses it)",
    )
    p.add_argument(
        "--slice",
        type=float,
        nargs=2,
        metavar=("START_S", "END_S"),
        help="use only this time window (seconds after the first odometry)",
    )
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    methods = tuple(m for m in args.methods.split(",") if m)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        print(f"unknown method(s) {bad}; choose from {METHODS}", file=sys.stderr)
        return 2
    try:
        # Cooperative mode needs the other robots' estimates, hence all logs.
        data = load_dataset(args.dataset_dir, None if args.cooperative else args.robot)
    except (FileNotFoundError, ValueError) as exc:
        print(f"cannot load {args.dataset_dir}: {exc}", file=sys.stderr)
        return 2
    known = args.correspondences == "known"
    scfg = slam_config(known)
    logs = {n: slice_log(log, *args.slice) if args.slice else log for n, log in data.robots.items()}
    wanted = args.robot or sorted(logs)
    cfgs, lag_scores = {}, {}
    for n in logs if args.cooperative else wanted:
        lag = args.lag_s
        if lag == "auto":
            lag, lag_scores[n] = estimate_lag(
                logs[n], mrclam_config(known), scfg, known, AUTO_LAGS_S, AUTO_LAG_WINDOW_S
            )
        cfgs[n] = replace(mrclam_config(known), lag_s=float(lag))
    first: dict[int, Trajectory] = {}
    team: dict[int, Trajectory] = {}
    team_gtsam: dict[int, Trajectory] = {}
    team_rts: dict[int, Trajectory] = {}
    if args.cooperative:
        first = {n: ekf_slam(log, cfgs[n], scfg, known=known) for n, log in logs.items()}
        # The team filter always uses the range model that grows with range (measured; the
        # flat one is kept only for the single-robot filter's unknown-correspondence gates).
        tcfgs = {n: replace(c, **TEAM_RANGE_MODEL) for n, c in cfgs.items()}
        # Both modes use the consistent team models: chi-square gates are only as good as
        # the covariances they are built from (unknown correspondences without the walk and
        # with the single-robot heading noise, team mean ATE 0.335 m whole logs; with: 0.16).
        tscfg = team_slam_config(known)
        rw = TEAM_LANDMARK_RW_M2_PER_S
        team, team_rts = team_ekf_slam_rts(logs, tcfgs, tscfg, known, landmark_rw_m2_per_s=rw)
        if "gtsam" in methods:
            from .gtsam_batch import gtsam_team

            calib = {n: tr.extra["calibration"] for n, tr in team.items()}
            team_gtsam = gtsam_team(logs, tcfgs, tscfg, calib, landmark_rw_m2_per_s=rw)
    results = {}
    for n in wanted:
        others = {m: tr for m, tr in first.items() if m != n} if args.cooperative else None
        results[str(n)], _ = run_robot(
            logs[n],
            cfgs[n],
            scfg,
            known,
            methods,
            others,
            first.get(n),
            team.get(n),
            team_gtsam.get(n),
            team_rts.get(n),
        )
        for r in results[str(n)].values():
            r["lag_s"] = cfgs[n].lag_s
            if n in lag_scores:
                r["lag_nll_per_sighting"] = {str(k): v for k, v in lag_scores[n].items()}
    print(format_table(results))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(
                {
                    "methods": METHOD_NOTES,
                    "correspondences": args.correspondences,
                    "robots": results,
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
