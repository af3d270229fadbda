"""The decentralized estimators run in one process on MR.CLAM logs: ``run_replica``
(estimator/replica.py, the agents' default) and ``run_decentralized`` (the CI method,
estimator/coop.py), with the replay's lockstep: the log is cut in windows; every robot's filter
takes its own commands and sightings of a window, then publishes its estimate, which its
teammates receive (or lose, with probability ``drop``) before the next window.

The agents over Zenoh (``nao-home mrclam-replay``) do the same through real processes; this
in-process run is the quick check that both give the same numbers, and the events of a
window (``window_events``) are what the replay publishes.
"""

from __future__ import annotations

import time

import numpy as np

from services.robot_agent.estimator.coop import CoopConfig, CoopSlam, slam_config_for
from services.robot_agent.estimator.replica import RawWindow, ReplicaSlam, WindowMaker, params_of

from .data import RobotLog
from .runs import N_ROBOTS, Trajectory, initial_pose


def window_events(log: RobotLog, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """(odometry rows t, v, w) and (sighting rows t, subject, range, bearing) in [t0, t1)."""
    o, m = log.odom, log.meas
    return o[(o[:, 0] >= t0) & (o[:, 0] < t1)], m[(m[:, 0] >= t0) & (m[:, 0] < t1)]


def feed(est: CoopSlam, odom: np.ndarray, meas: np.ndarray, t_end: float) -> None:
    est.feed_window([tuple(r) for r in odom.tolist()], [tuple(r) for r in meas.tolist()], t_end)


def trajectory(est: CoopSlam, runtime_s: float, cpu_s: float) -> Trajectory:
    rec = np.array(est.records)
    _, idx = np.unique(rec[::-1, 0], return_index=True)  # the last record of each time
    rec = rec[len(rec) - 1 - idx]
    cov = rec[:, [4, 5, 7]]
    extra = {"cpu_s": cpu_s, "counts": dict(est.counts)}
    return Trajectory(rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 3], runtime_s, extra, cov)


def run_decentralized(
    logs: dict[int, RobotLog],
    cfg: CoopConfig,
    window_s: float = 0.25,
    drop: float = 0.0,
    seed: int = 0,
) -> dict[int, Trajectory]:
    rng = np.random.default_rng(seed)
    t0 = min(float(lg.odom[0, 0]) for lg in logs.values())
    t_end = max(
        float(max(lg.odom[-1, 0], lg.meas[-1, 0] if len(lg.meas) else 0)) for lg in logs.values()
    )
    ests = {
        n: CoopSlam(
            cfg, tuple(initial_pose(lg, lg.odom[0, 0])), frozenset(range(1, N_ROBOTS + 1)), n
        )
        for n, lg in logs.items()
    }
    cpu = dict.fromkeys(logs, 0.0)
    wall0 = time.perf_counter()
    t = t0
    next_map = next_pub = t0
    while t <= t_end:
        t1 = t + window_s
        out = {}
        for n, est in ests.items():
            c0 = time.thread_time()
            feed(est, *window_events(logs[n], t, t1), t1)
            out[n] = est.estimate(t1)
            cpu[n] += time.thread_time() - c0
        if t1 < next_pub:
            out = {}
        else:
            next_pub = t1 + cfg.publish_period_s
        for n, e in out.items():
            for m, est in ests.items():
                if m != n and rng.random() >= drop:
                    est.on_teammate(n, e)
        if t1 >= next_map:
            next_map = t1 + cfg.map_period_s
            maps = {n: (*est.map_summary(), est.last_conditional) for n, est in ests.items()}
            for n, mp in maps.items():
                for m, est in ests.items():
                    if m != n and rng.random() >= drop:
                        c0 = time.thread_time()
                        est.on_teammate_map(*mp)
                        cpu[m] += time.thread_time() - c0
        t = t1
    wall = time.perf_counter() - wall0
    return {n: trajectory(est, wall, cpu[n]) for n, est in ests.items()}


def run_replica(
    logs: dict[int, RobotLog],
    cfg: CoopConfig,
    window_s: float = 0.25,
    drop: float = 0.0,
    seed: int = 0,
) -> dict[int, Trajectory]:
    """The replica method (estimator/replica.py) with the agents' schedule: at window k an
    agent adds its own window, publishes it, then fuses up to k - 1 and reports window
    k - 1; after reporting it fetches the teammates' windows it misses (lost with
    probability ``drop``, like the packets) from their histories."""
    rng = np.random.default_rng(seed)
    p = params_of(cfg)
    scfg = slam_config_for(cfg)
    t0 = min(float(lg.odom[0, 0]) for lg in logs.values())
    t_end = max(float(lg.odom[-1, 0]) for lg in logs.values())
    n_ticks = int(np.ceil((t_end - t0) / window_s))
    team = sorted(logs)
    ests = {n: ReplicaSlam(p, scfg, team, n, t0) for n in team}
    makers = {
        n: WindowMaker(n, tuple(initial_pose(lg, lg.odom[0, 0])), p) for n, lg in logs.items()
    }
    history: dict[int, dict[int, RawWindow]] = {n: {} for n in team}
    cpu = dict.fromkeys(logs, 0.0)
    wall0 = time.perf_counter()
    for k in range(n_ticks + 1):
        if k < n_ticks:
            a, b = t0 + k * window_s, t0 + (k + 1) * window_s
            for n, est in ests.items():
                c0 = time.thread_time()
                w = makers[n].make(k, b, *window_events(logs[n], a, b))
                est.add(w)
                history[n][k] = w
                cpu[n] += time.thread_time() - c0
            for n in team:
                for m in team:
                    if m != n and rng.random() >= drop:
                        ests[m].add(history[n][k])
        last = k - 1 if k < n_ticks else n_ticks - 1
        if last < 0:
            continue
        for n, est in ests.items():
            c0 = time.thread_time()
            est.advance(last)
            est.report(t0 + (last + 1) * window_s)
            cpu[n] += time.thread_time() - c0
            for m in team:
                if m != n:
                    for j in est.missing(m, last):
                        if rng.random() >= drop:
                            est.add(history[m][j])
    wall = time.perf_counter() - wall0
    out = {}
    for n, est in ests.items():
        rec = np.array(est.records, float)
        extra = {"cpu_s": cpu[n], "counts": dict(est.counts)}
        out[n] = Trajectory(
            rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 3], wall, extra, rec[:, [4, 5, 7]]
        )
    return out
