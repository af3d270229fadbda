"""A pose correction agreed on by several sonar readings, for a filter whose prior is wide.

With a pose known to a few centimetres, one sonar reading is gated against its own
innovation covariance: an echo from an unplanned object fails the gate. With a prior of a
few decimetres (a robot put down by hand) the gate lets almost anything through, and one
echo from a chair that is not in the plan moves the pose by half a metre and makes the
filter sure of it. Here the readings taken while the prior is wide are pooled, each a
linearised constraint ``y_i = H_i d + noise`` on the same pose error ``d`` (over a window of
a few seconds the odometry keeps the error nearly constant), and only a correction that
most of them agree on is accepted (RANSAC over pairs of readings, each pair solved together
with the prior so that two 1-D readings fix a 3-D correction).

Pure numpy: no transport, no filter state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Consensus:
    """The agreed correction ``delta_pose`` (x, y, theta) and which readings agree."""

    delta_pose: np.ndarray
    inliers: np.ndarray  # bool, one per reading


def pose_consensus(
    H: np.ndarray,
    y: np.ndarray,
    r_var: np.ndarray,
    P: np.ndarray,
    tol_m: np.ndarray,
    min_inliers: int,
    min_fraction: float,
    distinct_m: float,
    prior_chi2: float = 11.34,
    min_spread: float = 0.0,
    two_sided_m: float = 0.1,
    max_pairs: int = 600,
) -> Consensus | str:
    """The correction most readings agree on, or the reason there is none.

    ``H`` (m, 3) and ``y`` (m,): the readings' Jacobians and innovations; ``r_var`` (m,):
    their noise variances; ``P`` (3, 3): the pose prior; ``tol_m`` (m,): the residual under
    which a reading agrees. Refused ("few", "split", "ambiguous") when fewer than
    ``min_inliers`` agree, when they are under ``min_fraction`` of the pool, or when a
    hypothesis more than ``distinct_m`` away (in position) gathers as many agreeing readings
    as the best one less one (a symmetric room, a corridor). A hypothesis counts only when
    it is credible under the prior (chi-square below ``prior_chi2``, 99 % for 3 dof) and when
    its agreeing readings look in more than one direction: the smallest eigenvalue of the
    mean outer product of their unit position gradients is at least ``min_spread`` (0.1:
    about 18 degrees apart). And a correction of more than ``two_sided_m`` must be seen
    from both sides: among its agreeing readings, some that it shortens and some that it
    lengthens (a gradient within 60 degrees of it, and of its opposite). An unplanned
    object only ever shortens readings, so its echoes, however many and from however
    many headings, can agree on a shift towards it, but the wall behind the robot then
    disagrees."""
    m = len(y)
    if m < max(2, min_inliers):
        return "few"
    Pi = np.linalg.inv(P)
    w = 1.0 / r_var
    # Every pair of readings (the most recent ones first when there are too many).
    ii, jj = np.triu_indices(m, 1)
    if len(ii) > max_pairs:
        keep = np.argsort(-(ii + jj), kind="stable")[:max_pairs]
        ii, jj = ii[keep], jj[keep]
    # Per pair: (P^-1 + sum w h h^T) d = sum w h y, solved in one batch.
    A = Pi[None] + w[ii, None, None] * H[ii, :, None] * H[ii, None, :]
    A += w[jj, None, None] * H[jj, :, None] * H[jj, None, :]
    b = w[ii, None] * H[ii] * y[ii, None] + w[jj, None] * H[jj] * y[jj, None]
    D = np.linalg.solve(A, b[..., None])[..., 0]  # (pairs, 3)
    agree = np.abs(y[None, :] - D @ H.T) < tol_m[None, :]  # (pairs, m)
    counts = agree.sum(axis=1)
    credible = np.einsum("pi,ij,pj->p", D, Pi, D) < prior_chi2
    ok = credible & (_spread(agree, H) >= min_spread) & _two_sided(agree, H, D, two_sided_m)
    counts = np.where(ok, counts, 0)
    best = int(np.argmax(counts))
    n_best = int(counts[best])
    if n_best < min_inliers:
        return "few"
    if n_best < min_fraction * m:
        return "split"
    far = np.hypot(*(D[:, :2] - D[best, :2]).T) > distinct_m
    if far.any() and int(counts[far].max()) >= n_best - 1:
        return "ambiguous"
    # Refit on the agreeing readings, with the prior.
    inl = agree[best]
    Hi, yi, wi = H[inl], y[inl], w[inl]
    d = np.linalg.solve(Pi + (Hi * wi[:, None]).T @ Hi, (Hi * wi[:, None]).T @ yi)
    inl = np.abs(y - H @ d) < tol_m
    if (
        int(inl.sum()) < min_inliers
        or _spread(inl[None], H)[0] < min_spread
        or not _two_sided(inl[None], H, d[None], two_sided_m)[0]
    ):
        return "few"
    return Consensus(d, inl)


def _unit_xy(H: np.ndarray) -> np.ndarray:
    return H[:, :2] / np.maximum(np.linalg.norm(H[:, :2], axis=1), 1e-12)[:, None]


def _two_sided(agree: np.ndarray, H: np.ndarray, D: np.ndarray, small_m: float) -> np.ndarray:
    """Per hypothesis: its position correction is small, or agreeing readings have
    gradients both within 60 degrees of it and of its opposite."""
    n = np.linalg.norm(D[:, :2], axis=1)
    c = (_unit_xy(H) @ D[:, :2].T).T / np.maximum(n, 1e-12)[:, None]  # (hyp, readings)
    both = (agree & (c > 0.5)).any(axis=1) & (agree & (c < -0.5)).any(axis=1)
    return (n <= small_m) | both


def _spread(agree: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Per row of ``agree`` (hypotheses x readings): the smallest eigenvalue of the mean
    outer product u u^T of the agreeing readings' unit position gradients u."""
    u = _unit_xy(H)
    n = np.maximum(agree.sum(axis=1), 1)
    a = agree @ (u[:, 0] * u[:, 0]) / n
    b = agree @ (u[:, 0] * u[:, 1]) / n
    c = agree @ (u[:, 1] * u[:, 1]) / n
    return 0.5 * (a + c) - np.sqrt(0.25 * (a - c) ** 2 + b * b)


__all__ = ["Consensus", "pose_consensus"]
