"""Batch smoothing baseline with GTSAM: Pose2 odometry chain + BearingRange landmark factors.

Keyframes are every landmark-sighting time plus at least every ``max_keyframe_gap_s``.
Odometry between keyframes is the same lagged, held-command integration as dead
reckoning (optionally scaled by a given calibration, e.g. the EKF's online estimate); its covariance follows the EKF's time-based motion noise. Sightings use a Huber
robust kernel (the logs have a heavy outlier tail). Landmarks start at their first
sighting from dead reckoning; Levenberg-Marquardt solves the whole log at once; started from the EKF's trajectory and map
instead (``init``) it reaches the same cost on Dataset 6 (robots 1, 2, 4, 5 identical; robot 3
a slightly higher local minimum): the reference is the optimum of its cost, not a bad start.
"""

from __future__ import annotations

import math
import time

import gtsam
import numpy as np

from .mrclam_data import RobotLog
from .mrclam_runs import (
    MrclamConfig,
    Trajectory,
    initial_pose,
    measurement_cov,
    segments,
    usable_measurements,
)
from .slam import SlamConfig


def gtsam_batch(
    log: RobotLog,
    cfg: MrclamConfig,
    scfg: SlamConfig,
    max_keyframe_gap_s: float = 0.5,
    huber_k: float = 1.5,
    calibration: tuple[float, float, float] | None = None,
    init: Trajectory | None = None,
) -> Trajectory:
    """``calibration``: (k_v, k_w, a) applied to the commands (e.g. the EKF's estimate, so
    both methods see the same calibrated odometry); None uses the raw commands.
    ``init``: a trajectory (with ``extra["landmark_map"]``) to start the optimiser from,
    instead of dead reckoning; the cost is the same, only the starting point changes."""
    t_start, c_start = time.perf_counter(), time.thread_time()
    ts, v, w = segments(log, cfg.lag_s)
    if calibration is not None:
        kv, kw, a = calibration
        v = v * kv
        w = w * np.where(w >= 0.0, kw + a, kw - a)
    meas = usable_measurements(log, cfg, cooperative=False)
    meas = meas[meas[:, 0] >= ts[0]]
    t_end = ts[-1]
    kf = np.unique(
        np.concatenate([meas[:, 0], np.arange(ts[0], t_end, max_keyframe_gap_s), [ts[0]]])
    )
    X = gtsam.symbol_shorthand.X
    L = gtsam.symbol_shorthand.L
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    p0 = initial_pose(log, log.odom[0, 0])
    pose = gtsam.Pose2(*p0)
    graph.add(
        gtsam.PriorFactorPose2(
            X(0), pose, gtsam.noiseModel.Diagonal.Sigmas(np.array([0.02, 0.02, 0.01]))
        )
    )
    values.insert(X(0), pose)
    # Integrate the held commands between consecutive keyframes.
    k = 0
    t_now = kf[0]
    for i in range(1, len(kf)):
        dx = dy = dth = 0.0
        dist = 0.0
        while t_now < kf[i]:
            while k + 1 < len(ts) and ts[k + 1] <= t_now:
                k += 1
            t_next = min(kf[i], ts[k + 1]) if k + 1 < len(ts) else kf[i]
            dt = t_next - t_now
            d, a = v[k] * dt, w[k] * dt
            dx += d * math.cos(dth + 0.5 * a)
            dy += d * math.sin(dth + 0.5 * a)
            dth += a
            dist += abs(d)
            t_now = t_next
        T = kf[i] - kf[i - 1]
        st = math.sqrt(
            (scfg.trans_noise_frac * dist) ** 2 + scfg.trans_std_per_sqrt_s**2 * T + 1e-8
        )
        sl = math.sqrt(
            (scfg.lateral_noise_frac * dist) ** 2 + scfg.trans_std_per_sqrt_s**2 * T + 1e-8
        )
        sr = math.sqrt(
            (scfg.rot_noise_frac * abs(dth)) ** 2 + scfg.rot_std_per_sqrt_s**2 * T + 1e-8
        )
        rel = gtsam.Pose2(dx, dy, dth)
        graph.add(
            gtsam.BetweenFactorPose2(
                X(i - 1), X(i), rel, gtsam.noiseModel.Diagonal.Sigmas(np.array([st, sl, sr]))
            )
        )
        pose = pose.compose(rel)
        values.insert(X(i), pose)
    huber = gtsam.noiseModel.mEstimator.Huber.Create(huber_k)
    kf_index = {t: i for i, t in enumerate(kf)}
    seen = set()
    for t, subj, r, b in meas:
        i = kf_index[t]
        lk = L(int(subj))
        Rm = measurement_cov(cfg, float(r))
        nm = gtsam.noiseModel.Robust.Create(
            huber, gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(np.diag(Rm))[::-1].copy())
        )
        graph.add(
            gtsam.BearingRangeFactor2D(X(i), lk, gtsam.Rot2.fromAngle(float(b)), float(r), nm)
        )
        if lk not in seen:
            seen.add(lk)
            p = values.atPose2(X(i))
            a = p.theta() + b
            values.insert(lk, np.array([p.x() + r * math.cos(a), p.y() + r * math.sin(a)]))
    if init is not None:
        _start_from(values, init, kf, seen, X)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    out = np.array(
        [
            [result.atPose2(X(i)).x(), result.atPose2(X(i)).y(), result.atPose2(X(i)).theta()]
            for i in range(len(kf))
        ]
    )
    lms = {int(gtsam.Symbol(key).index()): result.atPoint2(key).tolist() for key in seen}
    return Trajectory(
        kf,
        out[:, 0],
        out[:, 1],
        out[:, 2],
        time.perf_counter() - t_start,
        {
            "keyframes": len(kf),
            "cpu_s": time.thread_time() - c_start,
            "factors": graph.size(),
            "landmark_map": lms,
            "final_error": graph.error(result),
            "initial_error": graph.error(values),
            "calibration": None if calibration is None else list(calibration),
        },
    )


def _start_from(values, init: Trajectory, kf: np.ndarray, landmarks: set, X) -> None:
    """Replace the dead-reckoning initial values by ``init``'s poses and landmark map."""
    th = np.unwrap(init.theta)
    for i, t in enumerate(kf):
        values.update(
            X(i),
            gtsam.Pose2(
                float(np.interp(t, init.t, init.x)),
                float(np.interp(t, init.t, init.y)),
                float(np.interp(t, init.t, th)),
            ),
        )
    lm = init.extra.get("landmark_map", {})
    for key in landmarks:
        j = int(gtsam.Symbol(key).index())
        if j in lm:
            values.update(key, np.asarray(lm[j], float))
