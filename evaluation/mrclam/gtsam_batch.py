"""Batch smoothing baseline with GTSAM: Pose2 odometry chain + BearingRange landmark factors.

Keyframes are every landmark-sighting time plus at least every ``max_keyframe_gap_s``.
Odometry between keyframes is the same lagged, held-command integration as dead reckoning
(optionally scaled by a given calibration, e.g. the EKF's online estimate); its covariance
follows the EKF's time-based motion noise. Sightings use a Huber robust kernel (the logs have
a heavy outlier tail). Landmarks start at their first sighting from dead reckoning;
Levenberg-Marquardt solves the whole log at once. Started from the EKF's trajectory and map
instead (``init``) it reaches the same cost on Dataset 6 (robots 1, 2, 4, 5 identical; robot 3
a slightly higher local minimum): the reference is the optimum of its cost, not a bad start.
"""

from __future__ import annotations

import functools
import math
import time

import gtsam
import numpy as np

from services.robot_agent.estimator.slam import SlamConfig

from .data import RobotLog
from .runs import (
    N_ROBOTS,
    MrclamConfig,
    Trajectory,
    initial_pose,
    measurement_cov,
    segments,
    usable_measurements,
)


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
    _odometry_chain(graph, values, X, initial_pose(log, log.odom[0, 0]), ts, v, w, kf, scfg)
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


_EPOCHS = 1_000_000  # landmark variable key = subject * _EPOCHS + epoch


def _odometry_chain(
    graph, values, X, p0, ts, v, w, kf, scfg: SlamConfig, moving_only: bool = False
) -> None:
    """Prior on X(0) at p0 and BetweenFactors from the held commands (ts, v, w) integrated
    between consecutive keyframe times kf; initial values by dead reckoning. The noise
    growing with time counts the whole gap, or with ``moving_only`` only the time with a
    non-zero command (as the team EKF: no motion noise at standstill)."""
    pose = gtsam.Pose2(*p0)
    graph.add(gtsam.PriorFactorPose2(X(0), pose, PRIOR_NOISE))
    values.insert(X(0), pose)
    for i, rel, sigmas in odometry_steps(ts, v, w, kf, scfg, moving_only):
        graph.add(
            gtsam.BetweenFactorPose2(X(i - 1), X(i), rel, gtsam.noiseModel.Diagonal.Sigmas(sigmas))
        )
        pose = pose.compose(rel)
        values.insert(X(i), pose)


PRIOR_NOISE = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.02, 0.02, 0.01]))


def odometry_steps(ts, v, w, kf, scfg: SlamConfig, moving_only: bool = False):
    """(i, relative Pose2 from keyframe i-1 to i, its sigmas (along, lateral, turn)) for
    every keyframe i >= 1: the held commands (ts, v, w) integrated between the keyframe
    times kf, the noise as in _odometry_chain."""
    k = 0
    t_now = kf[0]
    for i in range(1, len(kf)):
        dx = dy = dth = 0.0
        dist = moved = 0.0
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
            if v[k] != 0.0 or w[k] != 0.0 or not moving_only:
                moved += dt
            t_now = t_next
        T = moved
        st = math.sqrt(
            (scfg.trans_noise_frac * dist) ** 2 + scfg.trans_std_per_sqrt_s**2 * T + 1e-8
        )
        sl = math.sqrt(
            (scfg.lateral_noise_frac * dist) ** 2 + scfg.trans_std_per_sqrt_s**2 * T + 1e-8
        )
        sr = math.sqrt(
            (scfg.rot_noise_frac * abs(dth)) ** 2 + scfg.rot_std_per_sqrt_s**2 * T + 1e-8
        )
        yield i, gtsam.Pose2(dx, dy, dth), np.array([st, sl, sr])


def _sighting_noise(cfg: MrclamConfig, r: float, huber):
    """Huber-robust (bearing, range) noise of a sighting, the EKF's measurement model."""
    Rm = measurement_cov(cfg, float(r))
    return gtsam.noiseModel.Robust.Create(
        huber, gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(np.diag(Rm))[::-1].copy())
    )


def gtsam_team(
    logs: dict[int, RobotLog],
    cfgs: dict[int, MrclamConfig],
    scfg: SlamConfig,
    calibrations: dict[int, tuple[float, float, float]],
    max_keyframe_gap_s: float = 0.5,
    huber_k: float = 1.5,
    covariances: bool = True,
    landmark_rw_m2_per_s: float = 0.0,
    landmark_epoch_s: float = 2.0,
) -> dict[int, Trajectory]:
    """Batch counterpart of the team EKF (team.py): every robot's odometry chain, the
    shared landmarks and the robot-to-robot sightings in one graph, solved at once.
    ``calibrations``: per robot (k_v, k_w, turn bias while moving), e.g. the team EKF's
    final estimates, applied to the commands (the bias is rad/s added while moving).
    ``covariances``: also each keyframe's marginal position covariance (``cov_xy``, world
    frame, from gtsam.Marginals; for the NEES), computed after the runtime is taken.
    ``landmark_rw_m2_per_s``: the team EKF's landmark random walk (see team_ekf_slam), here
    one variable per landmark and ``landmark_epoch_s`` window with sightings, consecutive
    ones tied by a zero-mean step of variance rate x elapsed time. The time noise of the
    odometry counts only the time spent moving, as in the team EKF."""
    t_start, c_start = time.perf_counter(), time.thread_time()
    L = gtsam.symbol_shorthand.L
    keys = {n: functools.partial(gtsam.symbol, chr(ord("a") + k)) for k, n in enumerate(logs)}
    streams, kfs, rows = {}, {}, []
    for n, log in logs.items():
        ts, v, w = segments(log, cfgs[n].lag_s)
        kv, kw, bias = calibrations[n]
        moving = (v != 0.0) | (w != 0.0)
        streams[n] = (ts, v * kv, kw * w + np.where(moving, bias, 0.0))
        for t, subj, r, b in usable_measurements(log, cfgs[n], cooperative=True):
            rows.append((float(t), n, int(subj), float(r), float(b)))
    span = {n: (st[0][0], st[0][-1]) for n, st in streams.items()}
    rows = [
        e
        for e in rows
        if span[e[1]][0] <= e[0] <= span[e[1]][1]
        and (e[2] > N_ROBOTS or (e[2] in logs and e[2] != e[1]))
        and (e[2] > N_ROBOTS or span[e[2]][0] <= e[0] <= span[e[2]][1])
    ]
    rows.sort(key=lambda e: e[0])  # time order: landmark epochs are created in order
    for n in logs:
        ts = streams[n][0]
        own = [t for t, m, s, _, _ in rows if m == n or s == n]  # both ends need a pose
        kfs[n] = np.unique(np.concatenate([own, np.arange(ts[0], ts[-1], max_keyframe_gap_s)]))
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for n, log in logs.items():
        ts, v, w = streams[n]
        p0 = initial_pose(log, log.odom[0, 0])
        _odometry_chain(graph, values, keys[n], p0, ts, v, w, kfs[n], scfg, moving_only=True)
    index = {n: {t: i for i, t in enumerate(kf)} for n, kf in kfs.items()}
    huber = gtsam.noiseModel.mEstimator.Huber.Create(huber_k)
    seen = set()
    epochs: dict[int, list[int]] = {}  # landmark -> its epochs with sightings, in order
    t0 = min(t for t, *_ in rows) if rows else 0.0
    walk = landmark_rw_m2_per_s > 0.0
    for t, n, subj, r, b in rows:
        xi = keys[n](index[n][t])
        nm = _sighting_noise(cfgs[n], r, huber)
        bearing = gtsam.Rot2.fromAngle(b)
        if subj > N_ROBOTS:
            e = int((t - t0) // landmark_epoch_s) if walk else 0
            lk = L(subj * _EPOCHS + e)
            graph.add(gtsam.BearingRangeFactor2D(xi, lk, bearing, r, nm))
            if lk not in seen:
                seen.add(lk)
                prev = epochs.setdefault(subj, [])
                if prev:  # the landmark as last seen, moved by the random walk since
                    lp = L(subj * _EPOCHS + prev[-1])
                    sd = math.sqrt(landmark_rw_m2_per_s * landmark_epoch_s * (e - prev[-1]))
                    graph.add(
                        gtsam.BetweenFactorPoint2(
                            lp, lk, np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, sd)
                        )
                    )
                    values.insert(lk, values.atPoint2(lp))
                else:
                    p = values.atPose2(xi)
                    a = p.theta() + b
                    values.insert(lk, np.array([p.x() + r * math.cos(a), p.y() + r * math.sin(a)]))
                prev.append(e)
        else:
            xj = keys[subj](index[subj][t])
            graph.add(gtsam.BearingRangeFactorPose2(xi, xj, bearing, r, nm))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    cpu, wall = time.thread_time() - c_start, time.perf_counter() - t_start
    lms = {j: result.atPoint2(L(j * _EPOCHS + e[-1])).tolist() for j, e in epochs.items()}
    marginals = gtsam.Marginals(graph, result) if covariances else None
    out = {}
    for n, kf in kfs.items():
        poses = [result.atPose2(keys[n](i)) for i in range(len(kf))]
        xyz = np.array([[p.x(), p.y(), p.theta()] for p in poses])
        cov = None
        if marginals is not None:
            cov = np.array(
                [
                    _world_xy_cov(marginals.marginalCovariance(keys[n](i)), p.theta())
                    for i, p in enumerate(poses)
                ]
            )
        extra = {
            "keyframes": len(kf),
            "cpu_s": cpu,
            "factors": graph.size(),
            "landmark_map": lms,
            "final_error": graph.error(result),
            "initial_error": graph.error(values),
            "calibration": list(calibrations[n]),
        }
        out[n] = Trajectory(kf, xyz[:, 0], xyz[:, 1], xyz[:, 2], wall, extra, cov)
    return out


def _world_xy_cov(cov: np.ndarray, theta: float) -> tuple[float, float, float]:
    """(xx, xy, yy) in the world frame of a Pose2 marginal, whose tangent space is the
    body frame: a position perturbation d in it moves the pose by R(theta) d."""
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s], [s, c]])
    w = R @ cov[:2, :2] @ R.T
    return float(w[0, 0]), float(w[0, 1]), float(w[1, 1])
