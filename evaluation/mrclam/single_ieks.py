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
        if reference is not None:
            r0 = reference.robot[0]
            self._xr = r0.copy()

    def _sync(self) -> None:
        if self.ref is not None:
            r = self.ref.at(self._clock)
            if r is not None:
                self._xr = r.copy()

    def _on_predict(self, F: np.ndarray, Q: np.ndarray) -> None:
        self._last_F = F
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


def ekf_slam_ieks(
    log: RobotLog,
    cfg: MrclamConfig,
    scfg,
    max_iterations: int = 5,
    tol_m: float = 0.01,
    checkpoint_s: float = 0.5,
) -> tuple[Trajectory, list[float]]:
    """The smoothed trajectory after at most ``max_iterations`` relinearised passes (0:
    ekf_rts), stopping once no smoothed position moved more than ``tol_m``; also the
    largest position change of each pass (ground-truth free)."""
    t0, c0 = time.perf_counter(), time.thread_time()
    ref = None
    changes: list[float] = []
    prev: tuple[np.ndarray, np.ndarray] | None = None
    for _ in range(max_iterations + 1):
        filtered, f = _run(log, cfg, scfg, ref, checkpoint_s)
        ref, t, xs, Ps, nfixed = reference_from(f)
        pos = ref.robot[:, :2]
        if prev is not None:
            px = np.interp(ref.times, prev[0], prev[1][:, 0])
            py = np.interp(ref.times, prev[0], prev[1][:, 1])
            changes.append(float(np.max(np.hypot(pos[:, 0] - px, pos[:, 1] - py))))
            if changes[-1] < tol_m:
                break
        prev = (ref.times, pos.copy())
    order = np.argsort(t, kind="stable")
    X = np.array([x[:3] for x in xs])
    cov = np.array([[P[0, 0], P[0, 1], P[1, 1]] for P in Ps])
    extra = dict(filtered.extra)
    extra.update(
        cpu_s=time.thread_time() - c0,
        iterations=len(changes),
        changes_m=changes,
        landmark_map={k: v.tolist() for k, v in ref.landmarks.items()},
    )
    th = np.array([wrap(float(a)) for a in X[order, 2]])
    return (
        Trajectory(
            t[order],
            X[order, 0],
            X[order, 1],
            th,
            time.perf_counter() - t0,
            extra,
            cov_xy=cov[order],
        ),
        changes,
    )

