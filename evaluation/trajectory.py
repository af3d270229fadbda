"""Trajectory evaluation: association, ATE (optionally SE(2)-aligned), RPE, drift,
localization precision, path length, NEES, and TUM trajectory files that ``evo`` reads.

Pure numpy. Trajectories are arrays: ``xy`` (N, 2) or poses (N, 3) as (x, y, theta).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.geometry import wrap_angle
from shared.tum import read_tum, write_tum  # re-exported: evaluation reads runs' TUM files


def associate(t_est, t_gt, max_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Pair each estimate with the nearest ground-truth time within ``max_dt`` seconds.

    ``t_gt`` must be sorted ascending. Returns index arrays (i_est, i_gt) of equal length,
    keeping only the estimates that found a partner.
    """
    t_est = np.asarray(t_est, dtype=float)
    t_gt = np.asarray(t_gt, dtype=float)
    if t_est.size == 0 or t_gt.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    j = (
        np.clip(np.searchsorted(t_gt, t_est), 1, len(t_gt) - 1)
        if len(t_gt) > 1
        else np.zeros(len(t_est), dtype=int)
    )
    if len(t_gt) > 1:
        left_closer = np.abs(t_est - t_gt[j - 1]) <= np.abs(t_gt[j] - t_est)
        j = np.where(left_closer, j - 1, j)
    ok = np.abs(t_gt[j] - t_est) <= max_dt
    return np.nonzero(ok)[0], j[ok]


def align_se2(est_xy, gt_xy) -> tuple[np.ndarray, np.ndarray]:
    """R (2x2), t minimising sum ||R est + t - gt||^2 (Umeyama without scale)."""
    a = np.asarray(est_xy, float)[:, :2]
    b = np.asarray(gt_xy, float)[:, :2]
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    C = (b - mb).T @ (a - ma) / len(a)
    U, _, Vt = np.linalg.svd(C)
    D = np.diag([1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    return R, mb - R @ ma


def ate_rmse(est_xy, gt_xy) -> float:
    """Root-mean-square position error of already associated (N, 2) trajectories, metres."""
    e = np.asarray(est_xy, float)[:, :2] - np.asarray(gt_xy, float)[:, :2]
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


@dataclass(frozen=True)
class AteStats:
    """Absolute trajectory error statistics in metres (after alignment when asked)."""

    rmse_m: float
    mean_m: float
    median_m: float
    max_m: float
    final_m: float
    errors_m: np.ndarray  # per-pose position error


def ate(est, gt, align: bool = False) -> AteStats:
    """ATE of associated trajectories (N, >=2). ``align`` first applies the best SE(2)."""
    est = np.asarray(est, float)[:, :2]
    gt = np.asarray(gt, float)[:, :2]
    if len(est) == 0:
        raise ValueError("ate of an empty trajectory")
    if align:
        R, t = align_se2(est, gt)
        est = est @ R.T + t
    err = np.linalg.norm(est - gt, axis=1)
    return AteStats(
        rmse_m=float(np.sqrt(np.mean(err**2))),
        mean_m=float(err.mean()),
        median_m=float(np.median(err)),
        max_m=float(err.max()),
        final_m=float(err[-1]),
        errors_m=err,
    )


def path_length(xy, t=None, resample_dt: float | None = None) -> float:
    """Distance travelled along ``xy`` (N, 2), metres.

    Summing raw high-rate positions (e.g. 100 Hz motion capture) adds the jitter of every
    sample; with times ``t`` and ``resample_dt`` the path is first linearly resampled every
    ``resample_dt`` seconds, which removes most of it.
    """
    xy = np.asarray(xy, float)[:, :2]
    if len(xy) < 2:
        return 0.0
    if resample_dt is not None and t is not None:
        t = np.asarray(t, float)
        grid = np.arange(t[0], t[-1], resample_dt)
        grid = np.append(grid, t[-1]) if grid[-1] < t[-1] else grid
        xy = np.column_stack([np.interp(grid, t, xy[:, 0]), np.interp(grid, t, xy[:, 1])])
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))


def rpe_per_m(est, gt, delta_m: float = 1.0) -> float:
    """Mean relative translation error per metre over ground-truth segments of ``delta_m``.

    For each start pose i, j is the first pose at least ``delta_m`` further along the ground
    truth path; the relative motion of gt (i->j, in gt's frame i) is compared with the
    estimate's (i->j, in its frame i). Returns mean ||error|| / segment length (m per m).
    Poses need (x, y, theta).
    """
    est = np.asarray(est, float)
    gt = np.asarray(gt, float)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(gt[:, :2], axis=0), axis=1))])
    j_all = np.searchsorted(s, s + delta_m)
    errs = []
    for i, j in enumerate(j_all):
        if j >= len(gt):
            break
        rel = []
        for p in (est, gt):
            d = p[j, :2] - p[i, :2]
            c, si = np.cos(p[i, 2]), np.sin(p[i, 2])
            rel.append(np.array([c * d[0] + si * d[1], -si * d[0] + c * d[1]]))
        errs.append(np.linalg.norm(rel[0] - rel[1]) / (s[j] - s[i]))
    return float(np.mean(errs)) if errs else float("nan")


def drift_percent(est, gt, distance_m: float | None = None) -> float:
    """Final position error as a percentage of the distance travelled (gt path by default)."""
    d = path_length(gt) if distance_m is None else distance_m
    e = np.linalg.norm(np.asarray(est, float)[-1, :2] - np.asarray(gt, float)[-1, :2])
    return float(100.0 * e / d) if d > 0 else float("nan")


def localization_precision(est, gt, distance_m: float | None = None) -> float:
    """Localization precision := 1 - ATE_RMSE / distance travelled (dimensionless, <= 1).

    1.0 is a perfect estimate; 0.95 means the RMS position error is 5 % of the path length.
    It goes negative when the RMS error exceeds the distance travelled. ``distance_m``
    defaults to the (unresampled) ground-truth path length; pass a resampled one when gt is
    jittery high-rate data (see :func:`path_length`).
    """
    d = path_length(gt) if distance_m is None else distance_m
    if d <= 0:
        return float("nan")
    return float(1.0 - ate_rmse(est, gt) / d)


def average_nees(errors, covs) -> float:
    """Mean normalised estimation error squared: mean_i e_i^T P_i^-1 e_i.

    ``errors`` (N, k), ``covs`` (N, k, k). For a consistent filter it is close to k. When k
    is 3 the third component is taken as an angle and wrapped.
    """
    return float(np.mean(nees_series(errors, covs)))


def nees_series(errors, covs) -> np.ndarray:
    """Per-sample NEES e_i^T P_i^-1 e_i; shapes and angle wrapping as in :func:`average_nees`."""
    e = np.array(errors, dtype=float)
    if e.ndim == 1:
        e = e[:, None]
    if e.shape[1] == 3:
        e[:, 2] = wrap_angle(e[:, 2])
    P = np.asarray(covs, dtype=float).reshape(len(e), e.shape[1], e.shape[1])
    return np.sum(e * np.linalg.solve(P, e[:, :, None])[:, :, 0], axis=1)


def effective_samples(series) -> float:
    """Number of independent samples worth of a correlated series for its mean:
    n / tau, tau = 1 + 2 sum of autocorrelations, summed by Geyer's initial positive sequence
    (pairs of lags while their sum stays positive). A filter's errors are correlated over
    many seconds, so n samples of its NEES say much less than n independent draws."""
    x = np.asarray(series, dtype=float)
    n = len(x)
    x = x - x.mean()
    var = float(np.dot(x, x)) / n if n else 0.0
    if n < 4 or var <= 0.0:
        return float(n)
    f = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(f * np.conj(f))[:n] / (var * n)
    tau = -1.0
    for m in range(n // 2):
        pair = acf[2 * m] + acf[2 * m + 1]
        if pair <= 0.0:
            break
        tau += 2.0 * pair
    return float(n / max(tau, 1.0))


def nees_bounds(k: int, n: float, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided chi-square interval of the average NEES of ``n`` independent samples of a
    ``k``-dimensional consistent estimate: chi2(k n) quantiles divided by ``n``. For the
    samples of one run pass ``n`` = :func:`effective_samples` of the NEES series (which may
    be fractional): with n the raw count the interval is far too narrow for correlated
    errors and rejects a consistent filter most of the time."""
    from scipy.stats import chi2

    a = (1.0 - confidence) / 2.0
    return float(chi2.ppf(a, k * n) / n), float(chi2.ppf(1.0 - a, k * n) / n)


__all__ = [
    "AteStats",
    "align_se2",
    "associate",
    "ate",
    "ate_rmse",
    "average_nees",
    "nees_bounds",
    "nees_series",
    "effective_samples",
    "drift_percent",
    "localization_precision",
    "path_length",
    "read_tum",
    "rpe_per_m",
    "write_tum",
]
