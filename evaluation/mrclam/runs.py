"""The three estimators run on one MR.CLAM robot log: dead reckoning, EKF-SLAM, GTSAM.

Time alignment: each odometry record is a *commanded* (v, w). The robot follows it
``lag_s`` later, and holds it until the next record (never applied backwards over a gap).
The lag is a fixed, documented property of the platform (0.18 s: MR.CLAM robots follow
their commands 0.16-0.20 s late), not fitted to ground truth. Speed and turn-rate scale
are estimated online by the EKF as two extra states (from odometry + landmark sightings).

Every method starts from the ground-truth pose at the first odometry record (the MR.CLAM
convention: the world frame is Vicon's), so errors are reported without any alignment.
Only landmark sightings (subjects > 5) are used unless ``others`` is given (cooperative).

What limits the accuracy on real logs (turn scale, heading noise, biased ranges, the map's
frame): docs/experiments-evaluation.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from services.robot_agent.estimator.geometry import range_bearing, wrap
from services.robot_agent.estimator.slam import EkfSlam, SlamConfig
from shared.codec import check

from .data import RobotLog

N_ROBOTS = 5  # subjects 1-5 are robots in every MR.CLAM data set


@dataclass(frozen=True)
class MrclamConfig:
    """How the MR.CLAM logs are fed to the estimators."""

    # Delay between a logged command and the robot's motion (platform property, see module doc).
    lag_s: float = 0.18
    # Range std of a sighting at zero range; with the next term 0.15 m at 2 m, 0.30 m at 5 m.
    # Range noise grows with range (docs/experiments-evaluation.md): a flat value trusts far
    # sightings too much.
    range_std_m: float = 0.05
    # Extra range std per metre of range (far sightings are noisier).
    range_std_per_m: float = 0.05
    # Bearing std (robust sigma 0.004-0.018 rad, inflated: timing error while turning).
    bearing_std_rad: float = 0.025
    # Sightings closer than this are dropped (heavy short-range tail of the range error).
    min_range_m: float = 0.3
    # Sightings farther than this are dropped (beyond the arena, misreads).
    max_range_m: float = 7.0
    # Cooperative mode: factor on another robot's position covariance when it is used as a
    # moving landmark (its estimate is correlated with ours through the shared landmarks).
    coop_cov_inflation: float = 2.0
    # Prior mean of the odometry heading drift per metre (the filter's state c).
    heading_drift_rad_per_m: float = 0.0
    # Team EKF (team.py): prior std of each robot's turn-rate bias while moving (rad/s);
    # a generic bound (0.01 rad/s is 9 rad over a 15-minute log), not a measured value.
    turn_bias_std_radps: float = 0.01
    # Resampling period of trajectories before evaluation.
    eval_dt_s: float = 0.1
    # Max time offset when pairing an estimate with a ground-truth sample.
    eval_max_dt_s: float = 0.02

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if name != "heading_drift_rad_per_m":
                check(math.isfinite(v) and v >= 0, name, "must be a finite number >= 0")


@dataclass
class Trajectory:
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    runtime_s: float
    extra: dict
    cov_xy: np.ndarray | None = None  # (N, 3) position covariance xx, xy, yy per pose


def segments(log: RobotLog, lag_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(start times, v, w): command k acts on [t_k + lag, t_{k+1} + lag)."""
    t = log.odom[:, 0] + lag_s
    return t, log.odom[:, 1], log.odom[:, 2]


def initial_pose(log: RobotLog, t0: float) -> np.ndarray:
    gt = log.gt
    th = np.unwrap(gt[:, 3])
    return np.array(
        [
            np.interp(t0, gt[:, 0], gt[:, 1]),
            np.interp(t0, gt[:, 0], gt[:, 2]),
            wrap(float(np.interp(t0, gt[:, 0], th))),
        ]
    )


def measurement_cov(cfg: MrclamConfig, r: float) -> np.ndarray:
    sr = cfg.range_std_m + cfg.range_std_per_m * r
    return np.diag([sr * sr, cfg.bearing_std_rad**2])


def usable_measurements(log: RobotLog, cfg: MrclamConfig, cooperative: bool) -> np.ndarray:
    m = log.meas
    keep = (m[:, 2] >= cfg.min_range_m) & (m[:, 2] <= cfg.max_range_m)
    if not cooperative:
        keep &= m[:, 1] > N_ROBOTS
    return m[keep]


def dead_reckoning(log: RobotLog, cfg: MrclamConfig) -> Trajectory:
    t0 = time.perf_counter()
    ts, v, w = segments(log, cfg.lag_s)
    dt = np.diff(ts)
    x, y, th = initial_pose(log, log.odom[0, 0])
    out = np.empty((len(ts), 3))
    out[0] = x, y, th
    for k in range(len(dt)):
        d, a = v[k] * dt[k], w[k] * dt[k]
        x += d * math.cos(th + 0.5 * a)
        y += d * math.sin(th + 0.5 * a)
        th = wrap(th + a)
        out[k + 1] = x, y, th
    return Trajectory(ts, out[:, 0], out[:, 1], out[:, 2], time.perf_counter() - t0, {})


def ekf_slam(
    log: RobotLog,
    cfg: MrclamConfig,
    scfg: SlamConfig,
    known: bool,
    others: dict[int, Trajectory] | None = None,
    calibration_pass: bool = False,
    ekf_factory=EkfSlam,
    on_time=None,
) -> Trajectory:
    """Range-bearing EKF-SLAM; landmarks are not given (known: barcode = landmark key).

    ``others`` (cooperative mode): estimated trajectories of the other robots (subject ->
    Trajectory with ``cov_xy``). A sighting of robot j is then a range-bearing update
    against j's estimated position at that time, its covariance inflated by j's position
    covariance (times ``cfg.coop_cov_inflation``, for the correlation it ignores).

    ``calibration_pass``: run the filter over the log once, keep only its estimated odometry
    calibration (k_v, k_w, a; from odometry + sightings, never ground truth), and run again
    starting from it (prior stds quartered). It targets the heading drift of the first,
    uncalibrated minute, which a filter cannot undo later: the map is built in that frame.
    It is offline (it reads the log twice), so it is reported as its own method.

    ``ekf_factory``: builds the filter (an EkfSlam subclass that records the run, as in
    single_rts.py); ``on_time(t)``: called with the filter's time after each prediction.
    """
    tick = on_time or (lambda _t: None)
    t_start, c_start = time.perf_counter(), time.thread_time()
    scales, factor = (1.0, 1.0, 0.0), 1.0
    if calibration_pass:
        first = ekf_slam(log, cfg, scfg, known, others)
        scales, factor = first.extra["calibration"], 0.25
    ts, v, w = segments(log, cfg.lag_s)
    meas = usable_measurements(log, cfg, cooperative=others is not None)
    x0, y0, th0 = initial_pose(log, log.odom[0, 0])
    ekf = ekf_factory(
        scfg,
        x0,
        y0,
        th0,
        scales=scales,
        scale_std_factor=factor,
        heading_drift_rad_per_m=cfg.heading_drift_rad_per_m,
    )
    out = np.empty((len(ts) + len(meas), 7))
    n_out = 0
    mi = 0
    t_now = ts[0]
    coop = {"used": 0, "rejected": 0}
    assoc: list[tuple[int, str, int | None]] = []

    def observe(rows):
        """The sightings of one image (rows sharing a timestamp)."""
        lm = rows[rows[:, 1] > N_ROBOTS]
        if known:
            for row in lm:
                _observe(ekf, cfg, row, known)
        elif len(lm):
            res = ekf.observe_frame(
                [(r, b, measurement_cov(cfg, r)) for _, _, r, b in lm], t_s=float(lm[0, 0])
            )
            # Scoring only: the barcode beside what the filter made of the sighting.
            assoc.extend((int(s), o.status, o.key) for s, o in zip(lm[:, 1], res, strict=True))
        for row in rows[rows[:, 1] <= N_ROBOTS]:
            if others is not None and int(row[1]) in others:
                ok = _observe_robot(ekf, cfg, row, others[int(row[1])])
                if ok is not None:
                    coop["used" if ok else "rejected"] += 1

    def next_frame(i):
        """End index of the image starting at measurement row i."""
        j = i + 1
        while j < len(meas) and meas[j, 0] == meas[i, 0]:
            j += 1
        return j

    def record():
        nonlocal n_out
        c = ekf.cov
        out[n_out] = t_now, *ekf.pose, c[0, 0], c[0, 1], c[1, 1]
        n_out += 1

    tick(t_now)
    # Sightings before motion starts: the robot stands still at its initial pose.
    while mi < len(meas) and meas[mi, 0] < t_now:
        mj = next_frame(mi)
        observe(meas[mi:mj])
        mi = mj
    for k in range(len(ts)):
        t_end = ts[k + 1] if k + 1 < len(ts) else ts[k] + 0.015
        while mi < len(meas) and meas[mi, 0] < t_end:
            tm = meas[mi, 0]
            if tm > t_now:
                ekf.predict_velocity(v[k], w[k], tm - t_now)
                t_now = tm
                tick(t_now)
            mj = next_frame(mi)
            observe(meas[mi:mj])
            mi = mj
            record()
        if t_end > t_now:
            ekf.predict_velocity(v[k], w[k], t_end - t_now)
            t_now = t_end
            tick(t_now)
        if k % 64 == 0 and not known:
            ekf.prune(t_now)
        record()
    out = out[:n_out]
    extra = {
        "counts": dict(ekf.counts),
        "speed_scale": ekf.scales[0],
        "turn_scale": ekf.scales[1],
        "landmarks": len(ekf.landmarks()),
        "calibration": ekf.calibration,
        "robot_sightings": coop,
        "nll": ekf.nll,
        "nll_count": ekf.nll_count,
        # CPU time of this thread: the cost on a shared, loaded machine (wall time lies).
        "cpu_s": time.thread_time() - c_start,
        "landmark_map": {int(k): [float(a) for a in xy] for k, xy in ekf.landmarks().items()},
    }
    if not known:
        extra["association"] = assoc
        extra["merges"] = list(ekf.merges)
        extra["monitor"] = ekf.monitor.summary(float(t_now))
    return Trajectory(
        out[:, 0],
        out[:, 1],
        out[:, 2],
        out[:, 3],
        time.perf_counter() - t_start,
        extra,
        cov_xy=out[:, 4:7],
    )


def _observe(ekf: EkfSlam, cfg: MrclamConfig, row: np.ndarray, known: bool) -> None:
    _, subj, r, b = row
    ekf.observe(
        float(r),
        float(b),
        measurement_cov(cfg, float(r)),
        key=int(subj) if known else None,
        t_s=float(row[0]),
    )


def _observe_robot(
    ekf: EkfSlam, cfg: MrclamConfig, row: np.ndarray, other: Trajectory
) -> bool | None:
    """Sighting of another robot at its estimated position; None when it has no estimate then."""
    t, _, r, b = (float(a) for a in row)
    if t < other.t[0] or t > other.t[-1]:
        return None
    k = min(int(np.searchsorted(other.t, t)), len(other.t) - 1)
    xy = np.array([other.x[k], other.y[k]])
    assert other.cov_xy is not None  # a teammate's track always carries its covariance
    cxx, cxy, cyy = other.cov_xy[k] * cfg.coop_cov_inflation
    _, _, Hl = range_bearing(ekf.pose, xy)
    R = measurement_cov(cfg, r) + Hl @ np.array([[cxx, cxy], [cxy, cyy]]) @ Hl.T
    before = ekf.counts["updated"]
    ekf.update_range_bearing(xy, r, b, R)
    return ekf.counts["updated"] > before


def estimate_lag(
    log: RobotLog,
    cfg: MrclamConfig,
    scfg: SlamConfig,
    known: bool = True,
    lags_s=(0.0, 0.1, 0.2, 0.3, 0.4),
    window_s: float | None = None,
) -> tuple[float, dict[float, float]]:
    """Command-to-motion lag that best predicts the robot's own landmark sightings.

    Runs EKF-SLAM once per candidate lag (on the first ``window_s`` seconds when given) and
    scores it by the predictive negative log-likelihood of the sightings (robust, see
    EkfSlam._lm_update). Ground truth is not used (only the initial pose, as the filter).
    The best grid point is refined by a parabola through it and its neighbours. Returns
    (lag, {candidate lag: NLL per scored sighting}).
    """
    from dataclasses import replace

    part = log
    if window_s is not None:
        t_end = log.odom[0, 0] + window_s
        part = replace(
            log, odom=log.odom[log.odom[:, 0] <= t_end], meas=log.meas[log.meas[:, 0] <= t_end]
        )
    scores: dict[float, float] = {}
    for lag in lags_s:
        tr = ekf_slam(part, replace(cfg, lag_s=float(lag)), scfg, known=known)
        scores[float(lag)] = tr.extra["nll"] / max(tr.extra["nll_count"], 1)
    grid = sorted(scores)
    i = min(range(len(grid)), key=lambda k: scores[grid[k]])
    best = grid[i]
    if 0 < i < len(grid) - 1:
        (a, fa), (b, fb), (c, fc) = ((grid[k], scores[grid[k]]) for k in (i - 1, i, i + 1))
        den = (b - a) * (fb - fc) - (b - c) * (fb - fa)
        if den != 0.0:
            vertex = b - 0.5 * ((b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)) / den
            best = float(min(max(vertex, a), c))
    return best, scores
