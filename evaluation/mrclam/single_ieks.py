"""Iterated extended Kalman smoother (IEKS) for the single-robot EKF-SLAM (offline).

The RTS pass (single_rts.py) keeps the causal filter's linearisation points: a heading that
was wrong when a far landmark was first seen stays baked into the map. The IEKS is
Gauss-Newton on the smoother's cost in EKF/RTS form (Bell 1994): the forward filter is run
again, every model linearised about the previous iterate's smoothed trajectory and map
instead of its own running mean, and the RTS pass follows; repeated until the smoothed
positions move less than ``tol_m``. Iteration 0 is ``ekf_rts``.

Linearised about a reference r, the filter's steps are affine in the state x:
    motion   x' = f(r, u) + F(r) (x - r),  the noise Q(r);
    sighting z = h(r, l_r) + H(r, l_r) [x - r; l - l_r] + v;
    new landmark l = l_r + H_l^-1 (z - h(r, l_r) - H_p (x - r)) (the first sighting
    solved for the landmark, linearised at the reference landmark).
The robot reference is the previous smoothed state at each stored instant; between
instants it is propagated by f (the odometry steps are not smoother variables). The
landmark reference is the previous smoothed map (static states: one value for the log).
On a linear-Gaussian model the reference does not matter and one iteration is the RTS
smoother; at a fixed point the gradient of the smoothing cost is zero (the batch optimum).
Known correspondences only, as single_rts.
"""

from __future__ import annotations

import math
import time

import numpy as np

from services.robot_agent.estimator.geometry import (
    landmark_from_range_bearing,
    range_bearing,
    wrap,
)
from services.robot_agent.estimator.slam import NR

from .data import RobotLog
from .runs import MrclamConfig, Trajectory, ekf_slam
from .single_rts import StoredEkfSlam, _on_time, smooth


class Reference:
    """A linearisation point: robot blocks (N x NR) at stored instants ``times`` (sorted)
    and landmark positions by key."""

    def __init__(self, times: np.ndarray, robot: np.ndarray, landmarks: dict[int, np.ndarray]):
        self.times, self.robot, self.landmarks = np.asarray(times, float), robot, landmarks

    def at(self, t_s: float) -> np.ndarray | None:
        """The robot block of the last instant exactly at ``t_s``, or None."""
        i = int(np.searchsorted(self.times, t_s, side="right")) - 1
        if i >= 0 and self.times[i] == t_s:
            return self.robot[i]
        return None


class IteratedEkfSlam(StoredEkfSlam):
    """StoredEkfSlam whose motion, sighting and landmark-initialisation models are
    linearised about a Reference (None: about its own mean, i.e. StoredEkfSlam)."""

    def __init__(self, *args, reference: Reference | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.ref = reference
        self._xr = self._x[:NR].copy()  # the robot reference, propagated between instants
        self._last_F: np.ndarray | None = None
        # The smoothing cost at the reference (its nonlinear residuals; for the line search):
        # prior, motion residual between consecutive reference instants, sightings (Huber).
        self.ref_cost = 0.0
        self._act = np.array([i for i in range(NR) if self._P[i, i] > 0.0])
        self._qacc = np.zeros((NR, NR))  # motion noise since the last reference instant
        if reference is not None:
            r0 = reference.robot[0]
            self._xr = r0.copy()
            e = r0 - self._x[:NR]
            e[2] = wrap(float(e[2]))
            a = self._act
            self.ref_cost += 0.5 * float(e[a] @ np.linalg.solve(self._P[np.ix_(a, a)], e[a]))

    def _sync(self) -> None:
        if self.ref is not None:
            r = self.ref.at(self._clock)
            if r is not None:
                a = self._act
                Q = self._qacc[np.ix_(a, a)]
                if np.any(Q.diagonal() > 0.0):  # motion since the last reference instant
                    e = r - self._xr
                    e[2] = wrap(float(e[2]))
                    self.ref_cost += 0.5 * float(e[a] @ np.linalg.solve(Q, e[a]))
                self._qacc[:] = 0.0
                self._xr = r.copy()

    def _robust(self, e: np.ndarray, R: np.ndarray) -> float:
        """A sighting's cost: half its squared normalised residual, Huber beyond
        ``huber_chi2`` (as the filter weights it), constant beyond the gate (rejected)."""
        m = min(float(e @ np.linalg.solve(R, e)), self.cfg.gate_chi2)
        k2 = self.cfg.huber_chi2
        if k2 > 0.0 and m > k2:
            return math.sqrt(k2 * m) - 0.5 * k2
        return 0.5 * m

    def _residual(self, key: int, r: float, b: float) -> np.ndarray | None:
        assert self.ref is not None
        lr = self.ref.landmarks.get(key)
        if lr is None:
            return None
        zh, _, _ = range_bearing(self._xr[:3], lr)
        return np.array([r - zh[0], wrap(b - zh[1])])

    def _lm_update(self, j, r, b, R, gate, huber=0.0, pose_only=False):
        if self.ref is not None:
            self._sync()
            e = self._residual(self.info[j].key, r, b)
            if e is not None:
                self.ref_cost += self._robust(e, R)
        return super()._lm_update(j, r, b, R, gate, huber, pose_only)

    def _add(self, key: int, r: float, b: float, R: np.ndarray, t_s: float) -> bool:
        if self.ref is not None:
            self._sync()
            e = self._residual(key, r, b)
            if e is not None:
                self.ref_cost += self._robust(e, R)
        return super()._add(key, r, b, R, t_s)

    def _on_predict(self, F: np.ndarray, Q: np.ndarray) -> None:
        self._last_F = F
        self._qacc = F @ self._qacc @ F.T + Q
        super()._on_predict(F, Q)

    def predict_odometry(
        self, dx_m: float, dy_m: float, dtheta_rad: float, dt_s: float = 0.0
    ) -> None:
        if self.ref is None:
            super().predict_odometry(dx_m, dy_m, dtheta_rad, dt_s)
            return
        if self._open:  # the open instant's posterior is the mean before it is swapped
            self._close()
        self._sync()
        d = self._x[:NR] - self._xr
        d[2] = wrap(float(d[2]))
        self._x[:NR] = self._xr
        super().predict_odometry(dx_m, dy_m, dtheta_rad, dt_s)  # f(r), F(r), Q(r)
        assert self._last_F is not None
        self._xr = self._x[:NR].copy()
        self._x[:NR] += self._last_F @ d
        self._x[2] = wrap(float(self._x[2]))

    def _pose_offset(self) -> np.ndarray:
        d = self._x[:3] - self._xr[:3]
        d[2] = wrap(float(d[2]))
        return d

    def _lm_innovation(self, j: int, r: float, b: float):
        if self.ref is None:
            return super()._lm_innovation(j, r, b)
        self._sync()
        a = NR + 2 * j
        lr = self.ref.landmarks.get(self.info[j].key)
        if lr is None:
            lr = self._x[a : a + 2]
        zh, Hp, Hl = range_bearing(self._xr[:3], lr)
        dl = self._x[a : a + 2] - lr
        y = np.array([r - zh[0], wrap(b - zh[1])]) - Hp @ self._pose_offset() - Hl @ dl
        y[1] = wrap(float(y[1]))
        return np.array([0, 1, 2, a, a + 1]), np.hstack([Hp, Hl]), y

    def _landmark_init(self, key: int, r: float, b: float):
        if self.ref is None:
            return super()._landmark_init(key, r, b)
        self._sync()
        lr = self.ref.landmarks.get(key)
        dp = self._pose_offset()
        if lr is None:  # not in the reference map: the inverse model at the reference pose
            xy, Jp, Jz = landmark_from_range_bearing(self._xr[:3], r, b)
            return xy + Jp @ dp, Jp, Jz
        zh, Hp, Hl = range_bearing(self._xr[:3], lr)
        Hli = np.linalg.inv(Hl)
        y0 = np.array([r - zh[0], wrap(b - zh[1])])
        Jp = -Hli @ Hp
        return lr + Hli @ y0 + Jp @ dp, Jp, Hli


def reference_from(f: StoredEkfSlam):
    """The smoothed run of ``f`` as a Reference; also (times, smoothed means, covariances,
    number of fixed states dropped) as smooth() returns them."""
    t, xs, Ps, nfixed = smooth(f)
    fixed = [i for i in range(NR) if f.P_post[0][i, i] <= 0.0]
    act = np.setdiff1d(np.arange(NR), fixed)
    robot = np.array([x[:NR] for x in f.x_post])
    for k, x in enumerate(xs):
        robot[k, act] = x[: len(act)]
    m = NR - nfixed
    lms = {int(inf.key): xs[-1][m + 2 * j : m + 2 * j + 2].copy() for j, inf in enumerate(f.info)}
    order = np.argsort(t, kind="stable")
    return Reference(t[order], robot[order], lms), t, xs, Ps, nfixed


def blend(old: Reference, new: Reference, step: float) -> Reference:
    """old + step (new - old): a damped Gauss-Newton step (1: the plain one). Robot blocks
    are matched by time (old interpolated at new's instants; headings unwrapped), landmarks
    by key (one only in new: new's value)."""
    if step == 1.0:
        return new
    robot = new.robot.copy()
    for i in range(old.robot.shape[1]):
        col = old.robot[:, i]
        if i == 2:
            col = np.unwrap(col)
        o = np.interp(new.times, old.times, col)
        d = new.robot[:, i] - o
        if i == 2:
            d = np.array([wrap(float(a)) for a in d])
        robot[:, i] = o + step * d
    robot[:, 2] = [wrap(float(a)) for a in robot[:, 2]]
    lms = {
        k: (old.landmarks[k] + step * (v - old.landmarks[k])) if k in old.landmarks else v
        for k, v in new.landmarks.items()
    }
    return Reference(new.times, robot, lms)


def _run(log, cfg, scfg, reference: Reference | None, checkpoint_s: float):
    holder: dict[str, IteratedEkfSlam] = {}

    def make(*a, **k):
        holder["f"] = IteratedEkfSlam(*a, reference=reference, **k)
        return holder["f"]

    filtered = ekf_slam(
        log, cfg, scfg, known=True, ekf_factory=make, on_time=_on_time(holder, checkpoint_s)
    )
    f = holder["f"]
    f.finish()
    f.times[0] = float(filtered.t[0])
    return filtered, f


def _max_move(a: Reference, b: Reference) -> float:
    """Largest position difference of b's instants from a (interpolated at b's times)."""
    ax = np.interp(b.times, a.times, a.robot[:, 0])
    ay = np.interp(b.times, a.times, a.robot[:, 1])
    return float(np.max(np.hypot(b.robot[:, 0] - ax, b.robot[:, 1] - ay)))


def iterate(run, max_passes: int = 8, tol_m: float = 0.01, min_step: float = 0.25):
    """The line-searched iterations of ekf_slam_ieks over ``run(reference) -> finished
    IteratedEkfSlam`` (None: not relinearised). Returns the accepted iterate (a Reference),
    reference_from() of the pass linearised about it, and {passes, costs, moves_m}."""
    cur = reference_from(run(None))[0]
    f = run(cur)
    J, prop = f.ref_cost, reference_from(f)
    passes, costs, moves, step = 2, [f.ref_cost], [], 1.0
    while passes < max_passes:
        cand = blend(cur, prop[0], step)
        f = run(cand)
        passes += 1
        if f.ref_cost < J:
            moves.append(_max_move(cur, cand))
            cur, J, prop, step = cand, f.ref_cost, reference_from(f), 1.0
            costs.append(J)
            if moves[-1] < tol_m:
                break
        else:
            step *= 0.5
            if step < min_step:
                break
    return cur, prop, {"passes": passes, "costs": costs, "moves_m": moves}


def ekf_slam_ieks(
    log: RobotLog,
    cfg: MrclamConfig,
    scfg,
    max_passes: int = 8,
    tol_m: float = 0.01,
    min_step: float = 0.25,
    checkpoint_s: float = 0.5,
) -> Trajectory:
    """The IEKS trajectory of one robot (known correspondences), offline.

    Pass 1 is ekf_rts; every further pass is the filter + RTS linearised about the current
    iterate, which also gives that iterate's smoothing cost (IteratedEkfSlam.ref_cost) and
    the Gauss-Newton proposal. A step toward the proposal (first the whole one, then halved
    down to ``min_step``) is taken if its cost is lower (a backtracking line search: plain
    Gauss-Newton overshoots when the early heading is far off, and oscillates). Stops after
    ``max_passes`` forward-backward passes, when no step lowers the cost, or when an accepted
    step moved no position more than ``tol_m``. Ground-truth free. extra: ``passes``,
    ``costs`` (of the accepted iterates), ``moves_m``."""
    t0, c0 = time.perf_counter(), time.thread_time()
    runs: list = []

    def run(ref: Reference | None) -> IteratedEkfSlam:
        filtered, f = _run(log, cfg, scfg, ref, checkpoint_s)
        if not runs:  # the first pass is the causal filter (ekf_known) itself
            runs.append(filtered)
        return f

    cur, prop, info = iterate(run, max_passes, tol_m, min_step)
    filtered = runs[0]
    # The accepted iterate, with the covariances of the pass linearised about it.
    _, t, _, Ps, _ = prop
    cov = np.array([[P[0, 0], P[0, 1], P[1, 1]] for P in Ps])
    order = np.argsort(t, kind="stable")
    cov_at = np.column_stack([np.interp(cur.times, t[order], cov[order, i]) for i in range(3)])
    extra = dict(filtered.extra)
    extra.update(
        cpu_s=time.thread_time() - c0,
        **info,
        landmark_map={k: v.tolist() for k, v in cur.landmarks.items()},
    )
    R = cur.robot
    return Trajectory(
        cur.times, R[:, 0], R[:, 1], R[:, 2], time.perf_counter() - t0, extra, cov_xy=cov_at
    )
