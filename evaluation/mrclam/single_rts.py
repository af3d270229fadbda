"""Single-robot EKF-SLAM smoothed by a Rauch-Tung-Striebel backward pass (offline).

The causal filter's trajectory carries the early minutes' errors for ever: a pose is
estimated once, from what had been seen by then. GTSAM, the single-robot baseline, solves
the whole log at once, so every pose also uses the sightings that came after it. The fair
EKF counterpart is the same filter followed by an RTS backward pass (rts.py), which is
what ``ekf_rts`` reports: the same information as the batch, the filter's linearisation.

:class:`StoredEkfSlam` records, through the hooks of EkfSlam, one instant per group of
measurement updates (and one every ``checkpoint``): the predicted and the posterior mean,
the posterior covariance, and the transition from the previous instant, i.e. the product
of the motion Jacobians (robot block; the landmarks are static) and the noise they added,
with a landmark's augmentation [I; Jp] and its initial noise composed in, and a dropped
tentative landmark's selection. Known correspondences only: unknown ones also merge
landmarks, which this does not store.
"""

from __future__ import annotations

import time

import numpy as np

from services.robot_agent.estimator.slam import NR, EkfSlam

from .data import RobotLog
from .rts import rts_smooth
from .runs import MrclamConfig, Trajectory, ekf_slam


class StoredEkfSlam(EkfSlam):
    """EkfSlam that keeps what the RTS backward pass needs (memory: one n x n covariance
    per stored instant)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.x_post: list[np.ndarray] = [self._x.copy()]
        self.P_post: list[np.ndarray] = [self._P.copy()]
        self.x_pred: list[np.ndarray | None] = [None]
        self.trans: list[tuple[np.ndarray, np.ndarray] | None] = [None]
        self.times: list[float] = [0.0]
        self._open = False  # an instant is being updated (its posterior is not final yet)
        self._pend: tuple[np.ndarray, np.ndarray] | None = None  # transition since then
        self._clock = 0.0

    # -- the transition since the last instant -----------------------------------------------
    def _pending(self) -> tuple[np.ndarray, np.ndarray]:
        if self._open:
            self._close()
        if self._pend is None:
            n = self.n
            self._pend = (np.eye(n), np.zeros((n, n)))
        return self._pend

    def predict_odometry(self, *args, **kwargs) -> None:
        # An open instant's posterior is final now, before the mean moves (the hook below
        # runs after EkfSlam has propagated the mean: closing there stored the mean one
        # prediction step later as the instant's posterior).
        if self._open:
            self._close()
        super().predict_odometry(*args, **kwargs)

    def _on_predict(self, F: np.ndarray, Q: np.ndarray) -> None:
        Ft, Qt = self._pending()
        Ft[:NR] = F @ Ft[:NR]
        Qt[:NR] = F @ Qt[:NR]
        Qt[:, :NR] = Qt[:, :NR] @ F.T
        Qt[:NR, :NR] += Q

    def _on_landmark_noise(self, q: float) -> None:
        _, Qt = self._pending()
        di = np.arange(NR, len(Qt))
        Qt[di, di] += q

    def _on_add(self, Jp: np.ndarray, Q_new: np.ndarray) -> None:
        Ft, Qt = self._pending()
        n = len(Ft)
        J = np.zeros((2, n))
        J[:, :3] = Jp
        A = np.vstack([np.eye(n), J])
        F2 = A @ Ft
        Q2 = A @ Qt @ A.T
        Q2[n:, n:] += Q_new
        self._pend = (F2, Q2)

    def _on_update(self) -> None:
        if not self._open:
            self._start()

    def _start(self) -> None:
        """Open an instant: the state now is its prediction."""
        n = self.n
        if self._pend is None:
            self._pend = (np.eye(n), np.zeros((n, n)))
        self.x_pred.append(self._x[:n].copy())  # (the grown state once _add has filled it)
        self.trans.append(self._pend)
        self.times.append(self._clock)
        self._pend = None
        self._open = True

    def _close(self) -> None:
        n = self.n  # inside _add the arrays are already grown, n is not yet
        P = self._P[:n, :n]
        self.x_post.append(self._x[:n].copy())
        self.P_post.append(0.5 * (P + P.T))
        self._open = False

    def checkpoint(self, t_s: float) -> None:
        """Store an instant at time ``t_s`` even without a sighting (a pose to smooth)."""
        self._clock = t_s
        if self._pend is not None and not self._open:
            self._start()
            self._close()

    def mark_time(self, t_s: float) -> None:
        self._clock = t_s

    def finish(self) -> None:
        if self._open:
            self._close()
        if self._pend is not None:
            self._start()
            self._close()

    def remove_landmark(self, key: int) -> None:
        """A tentative landmark dropped (pruned, or restarted from a better sighting): in the
        stored transition a selection that leaves out its two rows (no noise)."""
        Ft, Qt = self._pending()
        a = NR + 2 * self.slot[key]
        keep = np.r_[0:a, a + 2 : len(Ft)]
        self._pend = (Ft[keep], Qt[np.ix_(keep, keep)])
        super().remove_landmark(key)


def ekf_slam_rts(
    log: RobotLog,
    cfg: MrclamConfig,
    scfg,
    checkpoint_s: float = 0.5,
    calibration_pass: bool = False,
) -> tuple[Trajectory, Trajectory]:
    """(filtered, smoothed) trajectories of one robot, known correspondences. The smoothed
    one has a pose per stored instant (every sighting time and at least every
    ``checkpoint_s``) with its position covariance; its runtime is forward + backward.
    ``calibration_pass``: the filter starts from the odometry calibration of a first pass
    (runs.ekf_slam's; GTSAM is given the same first-pass calibration), only the second pass
    is stored and smoothed."""
    t0, c0 = time.perf_counter(), time.thread_time()
    holder: dict[str, StoredEkfSlam] = {}

    def make(*a, **k):
        holder["f"] = StoredEkfSlam(*a, **k)
        return holder["f"]

    filtered = ekf_slam(
        log,
        cfg,
        scfg,
        known=True,
        calibration_pass=calibration_pass,
        ekf_factory=make,
        on_time=_on_time(holder, checkpoint_s),
    )
    f = holder["f"]
    f.finish()
    f.times[0] = float(filtered.t[0])
    # The filter's odometry calibration (k_v, k_w, a) at each stored instant: causal.
    filtered.extra["calibration_track"] = (
        np.array(f.times),
        np.array([x[3:6] for x in f.x_post]),
    )

    t, xs, Ps, nfixed = smooth(f)
    X = np.array([x[:3] for x in xs])
    cov = np.array([[P[0, 0], P[0, 1], P[1, 1]] for P in Ps])
    order = np.argsort(t, kind="stable")
    extra = dict(filtered.extra)
    extra["cpu_s"] = time.thread_time() - c0
    extra["instants"] = len(xs)
    extra["landmark_map"] = {
        int(inf.key): xs[-1][NR - nfixed + 2 * j :][:2].tolist() for j, inf in enumerate(f.info)
    }
    smoothed = Trajectory(
        t[order],
        X[order, 0],
        X[order, 1],
        X[order, 2],
        time.perf_counter() - t0,
        extra,
        cov_xy=cov[order],
    )
    return filtered, smoothed


def smooth(f: StoredEkfSlam) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray], int]:
    """RTS backward pass over a finished StoredEkfSlam: (times, smoothed means, smoothed
    covariances, number of fixed robot states dropped from both)."""
    # States held fixed (a zero prior std: the inertial ones on MR.CLAM) have zero rows in
    # P; they are dropped (exactly: they are decoupled) so that P_pred can be inverted.
    fixed = [i for i in range(NR) if f.P_post[0][i, i] <= 0.0]

    def act(n: int) -> np.ndarray:
        return np.setdiff1d(np.arange(n), fixed)

    xp = [x[act(len(x))] for x in f.x_post]
    Pp = [P[np.ix_(act(len(P)), act(len(P)))] for P in f.P_post]
    xq = [None if x is None else x[act(len(x))] for x in f.x_pred]

    def transition(k: int):
        tr = f.trans[k]
        assert tr is not None
        F, Q = tr
        r, c = act(F.shape[0]), act(F.shape[1])
        return F[np.ix_(r, c)], Q[np.ix_(r, r)]

    res = rts_smooth(xp, Pp, xq, transition, angles=np.array([2]))  # type: ignore[arg-type]
    assert res is not None
    xs, Ps = res
    return np.array(f.times), xs, Ps, len(fixed)


def _on_time(holder: dict, every_s: float):
    """Called by the run loop with the time of each prediction end (checkpoints)."""
    last: dict = {"t": -np.inf, "f": None}

    def cb(t_s: float) -> None:
        f = holder.get("f")
        if f is None:
            return
        if f is not last["f"]:  # a new pass (calibration_pass): its clock starts again
            last["t"], last["f"] = -np.inf, f
        f.mark_time(t_s)
        if t_s - last["t"] >= every_s:
            last["t"] = t_s
            f.checkpoint(t_s)

    return cb
