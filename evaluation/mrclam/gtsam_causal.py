"""Causal GTSAM baseline: the single-robot graph of gtsam_batch.py solved incrementally
(iSAM2), each keyframe's pose taken when it is added, i.e. from the data up to its time.

The batch solution (gtsam_batch) gives every pose the sightings that came after it, so it
is the counterpart of a smoothed filter (ekf_rts), not of the causal EKF. This is the
counterpart of the causal EKF: the same factors (keyframes, held-command odometry, Huber
sightings) added in time order, iSAM2 relinearising what moved, and the estimate of X(i)
read right after keyframe i's update. The odometry is calibrated with a *causal*
calibration: the commands held from time t are scaled by the filter's (k_v, k_w, a) as
estimated at t (``calibration_track``), never by the end-of-log value the batch is given.
"""

from __future__ import annotations

import math
import time

import gtsam
import numpy as np

from services.robot_agent.estimator.slam import SlamConfig

from .data import RobotLog
from .gtsam_batch import PRIOR_NOISE, _sighting_noise, odometry_steps
from .runs import MrclamConfig, Trajectory, initial_pose, segments, usable_measurements


def calibrated_commands(
    ts: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    calibration_track: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray]:
    """(v, w) with each command scaled by the calibration known at its start: the track is
    (times, rows of (k_v, k_w, a)), the last row at or before ts[k] applies (none yet: raw)."""
    if calibration_track is None:
        return v, w
    tc, cal = calibration_track
    i = np.searchsorted(np.asarray(tc, float), ts, side="right") - 1
    c = np.vstack([[1.0, 1.0, 0.0], np.asarray(cal, float)])[i + 1]
    kv, kw, a = c[:, 0], c[:, 1], c[:, 2]
    return v * kv, w * np.where(w >= 0.0, kw + a, kw - a)


def gtsam_causal(
    log: RobotLog,
    cfg: MrclamConfig,
    scfg: SlamConfig,
    calibration_track: tuple[np.ndarray, np.ndarray] | None = None,
    max_keyframe_gap_s: float = 0.5,
    huber_k: float = 1.5,
    relinearize_threshold: float = 0.01,
) -> Trajectory:
    """Each keyframe's iSAM2 estimate at its own time. ``calibration_track``: see
    calibrated_commands (e.g. the causal EKF's calibration at each stored instant)."""
    t_start, c_start = time.perf_counter(), time.thread_time()
    ts, v, w = segments(log, cfg.lag_s)
    v, w = calibrated_commands(ts, v, w, calibration_track)
    meas = usable_measurements(log, cfg, cooperative=False)
    meas = meas[meas[:, 0] >= ts[0]]
    kf = np.unique(
        np.concatenate([meas[:, 0], np.arange(ts[0], ts[-1], max_keyframe_gap_s), [ts[0]]])
    )
    at = np.searchsorted(kf, meas[:, 0])  # keyframe index of each sighting (kf holds them)
    X, L = gtsam.symbol_shorthand.X, gtsam.symbol_shorthand.L
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(relinearize_threshold)
    params.relinearizeSkip = 1
    isam = gtsam.ISAM2(params)
    huber = gtsam.noiseModel.mEstimator.Huber.Create(huber_k)
    steps = odometry_steps(ts, v, w, kf, scfg)
    seen: set[int] = set()
    out = np.empty((len(kf), 3))
    pose = gtsam.Pose2(*initial_pose(log, log.odom[0, 0]))
    mi = 0
    for i in range(len(kf)):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if i == 0:
            graph.add(gtsam.PriorFactorPose2(X(0), pose, PRIOR_NOISE))
        else:
            _, rel, sig = next(steps)
            graph.add(
                gtsam.BetweenFactorPose2(X(i - 1), X(i), rel, gtsam.noiseModel.Diagonal.Sigmas(sig))
            )
            pose = pose.compose(rel)  # the previous estimate moved by the odometry
        values.insert(X(i), pose)
        while mi < len(meas) and at[mi] == i:
            _, subj, r, b = meas[mi]
            lk = L(int(subj))
            nm = _sighting_noise(cfg, float(r), huber)
            graph.add(
                gtsam.BearingRangeFactor2D(X(i), lk, gtsam.Rot2.fromAngle(float(b)), float(r), nm)
            )
            if lk not in seen:
                seen.add(lk)
                a = pose.theta() + b
                values.insert(
                    lk, np.array([pose.x() + r * math.cos(a), pose.y() + r * math.sin(a)])
                )
            mi += 1
        isam.update(graph, values)
        pose = isam.calculateEstimatePose2(X(i))
        out[i] = pose.x(), pose.y(), pose.theta()
    final = isam.calculateEstimate()
    lms = {int(gtsam.Symbol(k).index()): final.atPoint2(k).tolist() for k in seen}
    return Trajectory(
        kf,
        out[:, 0],
        out[:, 1],
        out[:, 2],
        time.perf_counter() - t_start,
        {"keyframes": len(kf), "cpu_s": time.thread_time() - c_start, "landmark_map": lms},
    )
