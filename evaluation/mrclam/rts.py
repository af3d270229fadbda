"""Rauch-Tung-Striebel backward pass over a stored (extended) Kalman filter run.

The filter stores, at each instant k it updates: the predicted mean x_pred[k] (just
before the update), the posterior mean and covariance x_post[k], P_post[k], and the
transition from instant k-1 to k as a function returning (F_k, Q_k): the product of the
per-step Jacobians between the two instants and the noise they added, so that the
predicted covariance is P_pred[k] = F_k P_post[k-1] F_k^T + Q_k (it is recomputed here,
not stored: half the memory). F_k may be wider than tall: a state augmented between two
instants (a new landmark) has F_k = [I; J] and its initial noise in Q_k. numpy and LAPACK.

Backward, from the last instant N (smoothed = filtered there):
    C_k = P_post[k] F_{k+1}^T P_pred[k+1]^-1
    x_s[k] = x_post[k] + C_k (x_s[k+1] - x_pred[k+1])
    P_s[k] = P_post[k] + C_k (P_s[k+1] - P_pred[k+1]) C_k^T
The differences of the entries listed in ``angles`` are wrapped to [-pi, pi).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.linalg import lapack

from shared.geometry import wrap_angle


def _spd_solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A^-1 B for a symmetric positive definite A: Cholesky, triangular inverse and two
    products (cheaper than LU here: docs/experiments-evaluation.md); LU if A is not
    numerically positive definite."""
    try:
        L = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        return np.linalg.solve(A, B)
    Li, info = lapack.dtrtri(L, lower=1)
    if info != 0:
        return np.linalg.solve(A, B)
    return Li.T @ (Li @ B)


class BlockTransition:
    """A square transition that is the identity but for diagonal ``blocks`` (start index ->
    matrix), with noise on ``q_blocks`` (start index -> matrix) and ``q_diag`` added to the
    diagonal at ``q_idx``: F P and F P F^T + Q without dense n x n products (a team filter
    instant moves one or two robots of five)."""

    def __init__(self, blocks: dict, q_blocks: dict, q_idx: np.ndarray, q_diag: float):
        self.blocks, self.q_blocks, self.q_idx, self.q_diag = blocks, q_blocks, q_idx, q_diag

    def left(self, P: np.ndarray) -> np.ndarray:
        FP = P.copy()
        for b, B in self.blocks.items():
            FP[b : b + len(B)] = B @ P[b : b + len(B)]
        return FP

    def predicted(self, FP: np.ndarray) -> np.ndarray:
        Pp = FP.copy()
        for b, B in self.blocks.items():
            Pp[:, b : b + len(B)] = FP[:, b : b + len(B)] @ B.T
        for b, Qb in self.q_blocks.items():
            Pp[b : b + len(Qb), b : b + len(Qb)] += Qb
        Pp[self.q_idx, self.q_idx] += self.q_diag
        return Pp

    def dense(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        F, Q = np.eye(n), np.zeros((n, n))
        for b, B in self.blocks.items():
            F[b : b + len(B), b : b + len(B)] = B
        for b, Qb in self.q_blocks.items():
            Q[b : b + len(Qb), b : b + len(Qb)] = Qb
        Q[self.q_idx, self.q_idx] += self.q_diag
        return F, Q


def rts_smooth(
    x_post: Sequence[np.ndarray],
    P_post: Sequence[np.ndarray],
    x_pred: Sequence[np.ndarray],
    transition: Callable[[int], tuple[np.ndarray, np.ndarray] | BlockTransition],
    angles: np.ndarray | None = None,
    keep: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray]] | None:
    """Smoothed means and covariances of every instant, last to first.

    ``x_pred[k]`` and ``transition(k)`` are those of instant k >= 1 (index 0 unused);
    a transition is (F, Q) or a BlockTransition.
    ``angles``: indices (into every state, the smallest included) of angle entries.
    ``keep(k, x_s, P_s)``: called for each instant, from the last to the first; without it
    the lists of all smoothed means and covariances are returned (small problems), with it
    only what ``keep`` takes is kept (memory: one smoothed covariance at a time)."""
    n_inst = len(x_post)
    xs, Ps = np.array(x_post[-1], float), np.array(P_post[-1], float)
    out_x, out_P = [xs], [Ps]
    if keep is not None:
        keep(n_inst - 1, xs, Ps)
    for k in range(n_inst - 2, -1, -1):
        tr = transition(k + 1)
        P = P_post[k]
        if isinstance(tr, BlockTransition):
            FP = tr.left(P)
            P_pred = tr.predicted(FP)
        else:
            F, Q = tr
            FP = F @ P
            P_pred = FP @ F.T + Q
        P_pred = 0.5 * (P_pred + P_pred.T)
        C = _spd_solve(P_pred, FP).T  # P F^T P_pred^-1 (both symmetric)
        d = xs - x_pred[k + 1]
        if angles is not None:
            a = angles[angles < len(d)]
            d[a] = wrap_angle(d[a])
        xs = x_post[k] + C @ d
        if angles is not None:
            a = angles[angles < len(xs)]
            xs[a] = wrap_angle(xs[a])
        Ps = P + C @ (Ps - P_pred) @ C.T
        Ps = 0.5 * (Ps + Ps.T)
        if keep is not None:
            keep(k, xs, Ps)
        else:
            out_x.append(xs)
            out_P.append(Ps)
    if keep is not None:
        return None
    return out_x[::-1], out_P[::-1]
