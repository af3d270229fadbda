"""The iterated EKF smoother (evaluation/mrclam/single_ieks.py) against a batch least-squares
solution of the same cost on synthetic data, and the causal GTSAM baseline
(evaluation/mrclam/gtsam_causal.py): each pose from the data up to its time only."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse import lil_matrix

from evaluation.mrclam.data import RobotLog
from evaluation.mrclam.gtsam_batch import gtsam_batch
from evaluation.mrclam.gtsam_causal import calibrated_commands, gtsam_causal
from evaluation.mrclam.runs import MrclamConfig
from evaluation.mrclam.single_ieks import IteratedEkfSlam, Reference, iterate, reference_from
from evaluation.mrclam.single_rts import StoredEkfSlam
from services.robot_agent.estimator.geometry import range_bearing, wrap
from services.robot_agent.estimator.slam import NR, SlamConfig

# Motion noise that does not depend on the state (time-based only): the batch cost below is
# then a plain least-squares problem with fixed weights, the one the IEKS minimises.
CFG = SlamConfig(
    trans_noise_frac=0.0,
    lateral_noise_frac=0.0,
    rot_noise_frac=0.0,
    rot_per_m_rad=0.0,
    trans_std_per_sqrt_s=0.03,
    rot_std_per_sqrt_s=0.03,
    gate_chi2=1e6,
    new_landmark_chi2=1e6,
)
SIG = np.array([0.05, 0.02])  # sighting std (range, bearing)
LMS = np.array([[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0], [0.0, -2.0]])
N, DT, V, W = 80, 0.6, 0.2, 0.2


def _problem(seed: int = 1):
    """A circle driven with turn scale 0.95, sightings in the first and last 10 steps."""
    rng = np.random.default_rng(seed)
    truth = [np.array([0.0, -1.0, 0.0])]
    for _ in range(N):
        p = truth[-1]
        truth.append(p + [V * DT * math.cos(p[2]), V * DT * math.sin(p[2]), 0.95 * W * DT])
    obs = []
    for k in range(1, N + 1):
        if k < 10 or k > N - 10:
            for key, lm in enumerate(LMS):
                z, _, _ = range_bearing(truth[k], lm)
                if z[0] < 2.5:
                    zn = z + rng.normal(0, SIG)
                    obs.append((k, key, float(zn[0]), float(zn[1])))
    return obs


def _feed(f, obs):
    """Drive ``f`` (a stored or iterated filter) through the problem's steps and sightings."""
    f.checkpoint(0.0)
    oi = 0
    for k in range(1, N + 1):
        f.predict_velocity(V, W, DT)
        f.checkpoint(k * DT)
        while oi < len(obs) and obs[oi][0] == k:
            _, key, r, b = obs[oi]
            f.observe(r, b, np.diag(SIG**2), key=key, t_s=k * DT)
            oi += 1
    f.finish()
    return f


def _runner(obs, th0: float, heading_std: float):
    def run(ref: Reference | None) -> IteratedEkfSlam:
        return _feed(
            IteratedEkfSlam(CFG, 0.0, -1.0, th0, pose_std=(0.02, 0.02, heading_std), reference=ref),
            obs,
        )

    return run


def _step(x: np.ndarray) -> np.ndarray:
    """EkfSlam.predict_velocity's motion (chord of the arc), states x, y, th, kv, kw, a."""
    dth, d = W * DT, V * DT
    half = 0.5 * dth
    k = math.sin(half) / half
    dx, dy = d * k * math.cos(half), d * k * math.sin(half)
    ex, ey, et = x[3] * dx, x[3] * dy, (x[4] + x[5]) * dth
    c, s = math.cos(x[2]), math.sin(x[2])
    return np.array([x[0] + c * ex - s * ey, x[1] + s * ex + c * ey, x[2] + et, *x[3:6]])


def _batch(obs, th0: float, heading_std: float):
    """Residuals of the smoothing cost: prior, one motion residual per step, sightings."""
    q = np.sqrt(
        [
            CFG.trans_std_per_sqrt_s**2 * DT + 1e-10,
            CFG.trans_std_per_sqrt_s**2 * DT + 1e-10,
            CFG.rot_std_per_sqrt_s**2 * DT + 1e-10,
            *[CFG.scale_rw_per_sqrt_s**2 * DT] * 3,
        ]
    )
    p0 = np.array([0.0, -1.0, th0, 1.0, 1.0, 0.0])
    s0 = np.array(
        [0.02, 0.02, heading_std, CFG.speed_scale_std, CFG.turn_scale_std, CFG.turn_asym_std]
    )
    nx = 6 * (N + 1)

    def res(z: np.ndarray) -> np.ndarray:
        X, L = z[:nx].reshape(N + 1, 6), z[nx:].reshape(4, 2)
        out = [(X[0] - p0) / s0]
        for k in range(N):
            d = X[k + 1] - _step(X[k])
            d[2] = wrap(float(d[2]))
            out.append(d / q)
        for k, key, r, b in obs:
            zh, _, _ = range_bearing(X[k], L[key])
            out.append(np.array([r - zh[0], wrap(b - zh[1])]) / SIG)
        return np.concatenate(out)

    sp = lil_matrix((6 + 6 * N + 2 * len(obs), nx + 8), dtype=int)
    sp[:6, :6] = 1
    for k in range(N):
        sp[6 + 6 * k : 12 + 6 * k, 6 * k : 6 * k + 12] = 1
    for i, (k, key, _, _) in enumerate(obs):
        row = 6 + 6 * N + 2 * i
        sp[row : row + 2, 6 * k : 6 * k + 3] = 1
        sp[row : row + 2, nx + 2 * key : nx + 2 * key + 2] = 1
    return res, sp


def _gauss_newton(res, sp, z: np.ndarray, iters: int = 50) -> np.ndarray:
    """Batch Gauss-Newton with step halving; the Jacobian by finite differences over column
    groups that share no residual (greedy colouring of the sparsity pattern)."""
    S = sp.tocsc().astype(bool)
    rows = [set(S[:, j].nonzero()[0]) for j in range(S.shape[1])]
    groups: list[tuple[list[int], set]] = []
    for j, rj in enumerate(rows):
        for cols, used in groups:
            if not (used & rj):
                cols.append(j)
                used |= rj
                break
        else:
            groups.append(([j], set(rj)))
    mask = S.toarray()
    for _ in range(iters):
        r = res(z)
        J = np.zeros((len(r), len(z)))
        for cols, _ in groups:
            dz = np.zeros(len(z))
            dz[cols] = 1e-7
            d = (res(z + dz) - r) / 1e-7
            for j in cols:
                J[mask[:, j], j] = d[mask[:, j]]
        step = np.linalg.solve(J.T @ J, -J.T @ r)
        c0, a = float(r @ r), 1.0
        while a > 1e-3 and float(np.sum(res(z + a * step) ** 2)) > c0:
            a *= 0.5
        z = z + a * step
        if np.max(np.abs(a * step)) < 1e-10:
            break
    return z


def _as_vector(ref: Reference) -> np.ndarray:
    t = np.arange(N + 1) * DT
    X = np.column_stack([np.interp(t, ref.times, ref.robot[:, i]) for i in range(6)])
    return np.concatenate([X.ravel(), np.concatenate([ref.landmarks[k] for k in range(4)])])


def _as_reference(z: np.ndarray, like: Reference) -> Reference:
    nx = 6 * (N + 1)
    X = z[:nx].reshape(N + 1, 6)
    robot = np.array([np.r_[X[int(round(t / DT))], like.robot[0, 6:]] for t in like.times])
    return Reference(like.times, robot, {k: z[nx + 2 * k : nx + 2 * k + 2] for k in range(4)})


@pytest.fixture(scope="module")
def hard():
    """Start heading 0.4 rad off with a 0.3 rad prior std: far from linear."""
    obs = _problem()
    run = _runner(obs, 0.4, 0.3)
    res, sp = _batch(obs, 0.4, 0.3)
    rts = reference_from(run(None))[0]
    return obs, run, res, rts, _gauss_newton(res, sp, _as_vector(rts))


def test_reference_cost_is_the_batch_least_squares_cost(hard):
    """IteratedEkfSlam.ref_cost (the line search's merit) is the nonlinear smoothing cost."""
    _, run, res, rts, zb = hard
    for z in (_as_vector(rts), zb):
        f = run(_as_reference(z, rts))
        assert f.ref_cost == pytest.approx(0.5 * float(np.sum(res(z) ** 2)), rel=1e-6)


def test_batch_optimum_is_a_fixed_point(hard):
    """Linearised about the least-squares optimum, one pass returns it (zero gradient)."""
    _, run, _, rts, zb = hard
    d = _as_vector(reference_from(run(_as_reference(zb, rts)))[0]) - zb
    h = np.arange(2, 6 * (N + 1), 6)  # headings: compared on the circle
    d[h] = [wrap(float(a)) for a in d[h]]
    np.testing.assert_allclose(d, 0.0, atol=1e-6)


def test_one_pass_about_any_point_of_a_linear_problem_is_rts():
    """Pose-only, straight, no sightings and a fixed heading: the model is linear, so the
    pass linearised about any reference equals the plain RTS smoother."""
    cfg = SlamConfig(rot_std_per_sqrt_s=0.0, rot_noise_frac=0.0, rot_per_m_rad=0.0)
    scale = (0.02, 0.02, 0.0)

    def run(ref):
        f = IteratedEkfSlam(cfg, 0.0, 0.0, 0.0, pose_std=scale, reference=ref)
        f.checkpoint(0.0)
        for k in range(1, 30):
            f.predict_velocity(0.2, 0.0, 0.5)
            f.checkpoint(0.5 * k)
        f.finish()
        return f

    rts = reference_from(run(None))[0]
    far = Reference(rts.times, rts.robot + np.r_[0.5, -0.3, 0.0, 0.2, 0.0, 0.0, 0, 0, 0], {})
    out = reference_from(run(far))[0]
    np.testing.assert_allclose(out.robot, rts.robot, atol=1e-9)


def test_line_searched_iterations_reach_the_batch_optimum_from_rts(hard):
    _, run, res, rts, zb = hard
    cur, _, info = iterate(run, max_passes=14, tol_m=1e-5)
    assert np.all(np.diff(info["costs"]) < 0)  # every accepted step lowers the cost
    e_rts = np.max(np.abs(_as_vector(rts) - zb)[: 6 * (N + 1)].reshape(N + 1, 6)[:, :2])
    e = np.max(np.abs(_as_vector(cur) - zb)[: 6 * (N + 1)].reshape(N + 1, 6)[:, :2])
    assert e_rts > 0.02  # the RTS smoother (filter's linearisation) is off the optimum...
    assert e < 1e-3  # ...the iterations reach it


def test_without_reference_it_is_the_stored_filter():
    obs = _problem(seed=4)
    a = _runner(obs, 0.1, 0.1)(None)
    b = _feed(StoredEkfSlam(CFG, 0.0, -1.0, 0.1, pose_std=(0.02, 0.02, 0.1)), obs)
    np.testing.assert_array_equal(a.state, b.state)
    assert len(a.x_post) == len(b.x_post)


def test_stored_posterior_is_the_mean_right_after_the_update():
    """An instant closed by the next prediction stores the posterior, not the mean after
    that prediction (it did before: one step late)."""
    f = StoredEkfSlam(SlamConfig(), 0.0, 0.0, 0.0)
    f.predict_velocity(0.2, 0.1, 0.5)
    f.checkpoint(0.5)
    f.observe(2.0, 0.1, np.diag(SIG**2), key=7, t_s=0.5)
    f.predict_velocity(0.2, 0.1, 0.5)
    f.observe(1.9, 0.1, np.diag(SIG**2), key=7, t_s=1.0)
    post = f.state.copy()
    f.predict_velocity(0.2, 0.1, 0.5)
    f.finish()
    np.testing.assert_array_equal(f.x_post[-2][:NR], post[:NR])


# -- causal GTSAM ---------------------------------------------------------------------------


def _log(seed: int = 2, T: float = 40.0) -> RobotLog:
    rng = np.random.default_rng(seed)
    dt = 0.1
    t = np.arange(0.0, T, dt)
    v = np.full(len(t), 0.2)
    w = 0.3 * np.sin(0.2 * t)
    lag = int(round(MrclamConfig().lag_s / dt))
    pose, gt, meas = np.array([0.0, -1.0, 0.2]), [], []
    lms = [[2.0, 0.0], [0.0, 2.0], [-2.0, 0.5], [1.0, -2.0], [3.0, 2.0]]
    for i in range(len(t)):
        vv, ww = (v[i - lag], 0.95 * w[i - lag]) if i >= lag else (0.0, 0.0)
        if i % 5 == 0:
            for s, lm in enumerate(lms):
                z, _, _ = range_bearing(pose, np.array(lm))
                if z[0] < 4.0 and abs(z[1]) < 0.8:
                    meas.append(
                        [t[i], 6 + s, z[0] + rng.normal(0, 0.03), z[1] + rng.normal(0, 0.01)]
                    )
        gt.append([t[i], *pose])
        a = pose[2] + 0.5 * ww * dt
        pose = np.array(
            [pose[0] + vv * dt * math.cos(a), pose[1] + vv * dt * math.sin(a), pose[2] + ww * dt]
        )
    return RobotLog(1, np.column_stack([t, v, w]), np.array(meas), np.array(gt), 0, 0)


def test_causal_gtsam_pose_depends_only_on_the_past():
    """Cutting the log at 25 s leaves every earlier pose as it was; the batch moves them."""
    full = _log()
    cut = RobotLog(
        1,
        full.odom[full.odom[:, 0] < 25.0],
        full.meas[full.meas[:, 0] < 25.0],
        full.gt[full.gt[:, 0] < 25.0],
        0,
        0,
    )
    cfg, scfg = MrclamConfig(), SlamConfig()
    a, b = gtsam_causal(full, cfg, scfg), gtsam_causal(cut, cfg, scfg)
    k = b.t < 20.0
    np.testing.assert_array_equal(a.t[: k.sum()], b.t[k])
    np.testing.assert_allclose(a.x[: k.sum()], b.x[k], atol=1e-9)
    np.testing.assert_allclose(a.y[: k.sum()], b.y[k], atol=1e-9)
    g, h = gtsam_batch(full, cfg, scfg), gtsam_batch(cut, cfg, scfg)
    assert np.max(np.abs(g.x[: k.sum()] - h.x[k])) > 1e-4
    # At the end of the log the causal estimate has all the data, as the batch has.
    assert math.hypot(a.x[-1] - g.x[-1], a.y[-1] - g.y[-1]) < 0.02


def test_calibrated_commands_use_only_the_calibration_known_at_the_time():
    ts = np.array([0.0, 1.0, 2.0, 3.0])
    v, w = np.ones(4), np.array([1.0, -1.0, 1.0, -1.0])
    track = (np.array([0.5, 2.0]), np.array([[1.1, 0.9, 0.05], [1.2, 0.8, 0.0]]))
    cv, cw = calibrated_commands(ts, v, w, track)
    np.testing.assert_allclose(cv, [1.0, 1.1, 1.2, 1.2])
    np.testing.assert_allclose(cw, [1.0, -0.85, 0.8, -0.8])
