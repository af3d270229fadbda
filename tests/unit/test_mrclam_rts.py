"""RTS backward pass (evaluation.mrclam.rts) against the closed-form batch solution of a linear
Gaussian problem: the smoothed means and covariances must be the posterior of all states
given all measurements, also when the state is augmented midway (non-square F) and some
entries have no process noise."""

from __future__ import annotations

import numpy as np

from evaluation.mrclam.rts import BlockTransition, rts_smooth

K = 14  # instants 0..K-1
AUG_AT = 6  # the state grows from 3 to 5 entries at this instant


def _problem(seed: int):
    rng = np.random.default_rng(seed)
    m0, P0 = rng.normal(size=3), np.diag([0.5, 0.3, 0.2])
    Fs, Qs, Hs, Rs = [None], [None], [], []
    n = 3
    for k in range(K):
        if k:
            A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
            Q = np.zeros((n, n))
            Q[:3, :3] = np.diag(rng.uniform(0.01, 0.05, 3))  # entries >= 3: no noise
            if k == AUG_AT:
                J = rng.normal(size=(2, n))
                A = np.vstack([A, J @ A])
                Qa = np.zeros((n + 2, n + 2))
                Qa[:n, :n] = Q
                Qa[n:, n:] = np.diag([0.2, 0.1])
                Q, n = Qa, n + 2
            Fs.append(A)
            Qs.append(Q)
        m = int(rng.integers(1, 3))
        Hs.append(rng.normal(size=(m, n)))
        Rs.append(np.diag(rng.uniform(0.05, 0.2, m)))
    # True states and measurements.
    x = rng.multivariate_normal(m0, P0)
    zs = []
    for k in range(K):
        if k:
            x = Fs[k] @ x + rng.multivariate_normal(np.zeros(len(Qs[k])), Qs[k])
        zs.append(Hs[k] @ x + rng.multivariate_normal(np.zeros(len(Rs[k])), Rs[k]))
    return m0, P0, Fs, Qs, Hs, Rs, zs


def _kalman(m0, P0, Fs, Qs, Hs, Rs, zs):
    x, P = m0.copy(), P0.copy()
    x_post, P_post, x_pred = [], [], [None]
    for k in range(K):
        if k:
            x, P = Fs[k] @ x, Fs[k] @ P @ Fs[k].T + Qs[k]
            x_pred.append(x.copy())
        H, R = Hs[k], Rs[k]
        S = H @ P @ H.T + R
        G = P @ H.T @ np.linalg.inv(S)
        x = x + G @ (zs[k] - H @ x)
        P = P - G @ S @ G.T
        x_post.append(x.copy())
        P_post.append(P.copy())
    return x_post, P_post, x_pred


def _batch(m0, P0, Fs, Qs, Hs, Rs, zs):
    """Posterior of the stacked states given every measurement, in closed form: the states
    are linear in u = (x_0, w_1, ..., w_K-1), a Gaussian; condition on z = H x + v."""
    dims = [len(m0)] + [len(q) for q in Qs[1:]]
    offs = np.r_[0, np.cumsum(dims)]
    nu = offs[-1]
    mu = np.r_[m0, np.zeros(nu - len(m0))]
    Su = np.zeros((nu, nu))
    Su[: len(m0), : len(m0)] = P0
    for k in range(1, K):
        Su[offs[k] : offs[k + 1], offs[k] : offs[k + 1]] = Qs[k]
    T = np.zeros((nu, nu))  # stacked x = T u
    T[: dims[0], : dims[0]] = np.eye(dims[0])
    for k in range(1, K):
        T[offs[k] : offs[k + 1]] = Fs[k] @ T[offs[k - 1] : offs[k]]
        T[offs[k] : offs[k + 1], offs[k] : offs[k + 1]] += np.eye(dims[k])
    Hb = np.zeros((sum(len(z) for z in zs), nu))
    row = 0
    for k, H in enumerate(Hs):
        Hb[row : row + len(H), offs[k] : offs[k + 1]] = H
        row += len(H)
    Rb = np.zeros((row, row))
    row = 0
    for R in Rs:
        Rb[row : row + len(R), row : row + len(R)] = R
        row += len(R)
    mx, Sx = T @ mu, T @ Su @ T.T
    Sxz = Sx @ Hb.T
    S = Hb @ Sxz + Rb
    mean = mx + Sxz @ np.linalg.solve(S, np.concatenate(zs) - Hb @ mx)
    cov = Sx - Sxz @ np.linalg.solve(S, Sxz.T)
    return [mean[offs[k] : offs[k + 1]] for k in range(K)], [
        cov[offs[k] : offs[k + 1], offs[k] : offs[k + 1]] for k in range(K)
    ]


def test_rts_equals_the_batch_posterior_of_a_linear_problem():
    for seed in range(5):
        prob = _problem(seed)
        m0, P0, Fs, Qs, *_ = prob
        x_post, P_post, x_pred = _kalman(*prob)
        xs, Ps = rts_smooth(x_post, P_post, x_pred, lambda k, F=Fs, Q=Qs: (F[k], Q[k]))
        xb, Pb = _batch(*prob)
        for k in range(K):
            np.testing.assert_allclose(xs[k], xb[k], rtol=0, atol=1e-9)
            np.testing.assert_allclose(Ps[k], Pb[k], rtol=0, atol=1e-9)
        # The smoother uses the future: it must differ from the filter before the end.
        assert np.abs(xs[0] - x_post[0]).max() > 1e-3
        np.testing.assert_allclose(xs[-1], x_post[-1], rtol=0, atol=1e-12)


def test_keep_callback_sees_every_instant_last_to_first_and_wraps_angles():
    prob = _problem(7)
    _, _, Fs, Qs, *_ = prob
    x_post, P_post, x_pred = _kalman(*prob)
    full, _ = rts_smooth(x_post, P_post, x_pred, lambda k: (Fs[k], Qs[k]))
    seen = []
    rts_smooth(
        x_post, P_post, x_pred, lambda k: (Fs[k], Qs[k]), keep=lambda k, x, P: seen.append(k)
    )
    assert seen == list(range(K - 1, -1, -1))
    # Shifting an angle entry by 2 pi in the stored means changes nothing once wrapped.
    angles = np.array([0])
    shifted = [None] + [x + np.r_[2 * np.pi, np.zeros(len(x) - 1)] for x in x_pred[1:]]
    ref, _ = rts_smooth(x_post, P_post, x_pred, lambda k: (Fs[k], Qs[k]), angles=angles)
    got, _ = rts_smooth(x_post, P_post, shifted, lambda k: (Fs[k], Qs[k]), angles=angles)
    for a, b in zip(ref, got, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_block_transition_equals_its_dense_form():
    rng = np.random.default_rng(3)
    n = 14
    A = rng.normal(size=(n, n))
    P = A @ A.T + np.eye(n)
    blocks = {0: rng.normal(size=(3, 3)), 6: rng.normal(size=(4, 4))}
    q = {0: np.diag([0.1, 0.2, 0.3]), 6: 0.05 * np.eye(4)}
    tr = BlockTransition(blocks, q, np.arange(10, n), 0.01)
    F, Q = tr.dense(n)
    np.testing.assert_allclose(tr.left(P), F @ P, atol=1e-12)
    np.testing.assert_allclose(tr.predicted(tr.left(P)), F @ P @ F.T + Q, atol=1e-12)
    # And the backward pass gives the same with either form.
    x_post = [rng.normal(size=n) for _ in range(3)]
    x_pred = [None, rng.normal(size=n), rng.normal(size=n)]
    Ps = [P, P + np.eye(n), P + 2 * np.eye(n)]
    a, pa = rts_smooth(x_post, Ps, x_pred, lambda k: tr)
    b, pb = rts_smooth(x_post, Ps, x_pred, lambda k: (F, Q))
    for u, v in zip(a + pa, b + pb, strict=True):
        np.testing.assert_allclose(u, v, atol=1e-9)
