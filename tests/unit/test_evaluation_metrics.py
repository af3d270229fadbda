"""evaluation.trajectory on synthetic trajectories with known answers."""

from __future__ import annotations

import math

import numpy as np

from evaluation import trajectory as ev


def _circle(n=400, r=2.0):
    a = np.linspace(0, 2 * math.pi, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), a + math.pi / 2])


def test_associate_nearest_within_max_dt():
    t_gt = np.arange(0.0, 10.0, 0.01)
    t_est = np.array([-1.0, 0.004, 0.006, 5.0, 9.99, 12.0])
    i, j = ev.associate(t_est, t_gt, max_dt=0.02)
    assert list(i) == [1, 2, 3, 4]
    assert np.allclose(t_gt[j], [0.0, 0.01, 5.0, 9.99])


def test_ate_of_constant_offset_and_alignment():
    gt = _circle()
    est = gt.copy()
    est[:, :2] += [0.3, -0.4]
    assert math.isclose(ev.ate_rmse(est, gt), 0.5, rel_tol=1e-12)
    s = ev.ate(est, gt, align=False)
    assert math.isclose(s.rmse_m, 0.5) and math.isclose(s.max_m, 0.5)
    # A rigid rotation + translation vanishes once aligned.
    c, si = math.cos(0.3), math.sin(0.3)
    rot = est[:, :2] @ np.array([[c, -si], [si, c]]).T + [1.0, 2.0]
    assert ev.ate(rot, gt, align=True).rmse_m < 1e-9
    assert ev.ate(rot, gt, align=False).rmse_m > 0.5


def test_path_length_resampling_removes_jitter():
    t = np.arange(0.0, 10.0, 0.01)
    xy = np.column_stack([0.1 * t, np.zeros_like(t)])
    rng = np.random.default_rng(1)
    noisy = xy + rng.normal(0, 0.002, xy.shape)
    assert math.isclose(ev.path_length(xy), 0.999, rel_tol=1e-6)
    raw = ev.path_length(noisy)
    res = ev.path_length(noisy, t=t, resample_dt=0.5)
    assert raw > 1.5  # jitter dominates the raw sum
    assert abs(res - 1.0) < 0.05


def test_drift_precision_rpe():
    gt = np.column_stack([np.linspace(0, 10, 101), np.zeros(101), np.zeros(101)])
    est = gt.copy()
    est[:, 1] = np.linspace(0, 0.5, 101)  # lateral drift growing to 0.5 m over 10 m
    assert math.isclose(ev.drift_percent(est, gt), 5.0, rel_tol=1e-9)
    rmse = ev.ate_rmse(est, gt)
    assert math.isclose(ev.localization_precision(est, gt), 1 - rmse / 10.0, rel_tol=1e-12)
    # Each 1 m segment drifts 0.05 m sideways: RPE 0.05 m per m.
    assert abs(ev.rpe_per_m(est, gt, delta_m=1.0) - 0.05) < 1e-6
    assert ev.rpe_per_m(gt, gt) == 0.0


def test_average_nees_matches_dimension_for_gaussian_errors():
    rng = np.random.default_rng(3)
    P = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.01]])
    e = rng.multivariate_normal(np.zeros(3), P, size=20000)
    assert abs(ev.average_nees(e, np.broadcast_to(P, (20000, 3, 3))) - 3.0) < 0.1
    assert ev.average_nees(4 * e, np.broadcast_to(P, (20000, 3, 3))) > 30


def test_tum_round_trip(tmp_path):
    gt = _circle(50)
    t = np.arange(50) * 0.1 + 1.7e9
    p = tmp_path / "sub" / "traj.tum"
    ev.write_tum(p, t, gt[:, 0], gt[:, 1], gt[:, 2])
    t2, x2, y2, th2 = ev.read_tum(p)
    assert np.allclose(t2, t, atol=1e-6)
    assert np.allclose(x2, gt[:, 0]) and np.allclose(y2, gt[:, 1])
    assert np.allclose(np.cos(th2 - gt[:, 2]), 1.0)


def _ar1_errors(rng, n: int, rho: float, std: float) -> np.ndarray:
    """(n, 3) Gaussian errors, each component AR(1) with lag-1 correlation rho and std."""
    e = np.empty((n, 3))
    e[0] = rng.normal(size=3)
    for i in range(1, n):
        e[i] = rho * e[i - 1] + math.sqrt(1 - rho**2) * rng.normal(size=3)
    return std * e


def test_effective_samples_of_white_and_correlated_series():
    rng = np.random.default_rng(3)
    white = rng.normal(size=4000)
    assert 3000 < ev.effective_samples(white) <= 4000 * 1.2
    e = _ar1_errors(rng, 4000, 0.95, 1.0)[:, 0]
    tau = (1 + 0.95) / (1 - 0.95)  # 39 for an AR(1) mean
    assert 0.6 < ev.effective_samples(e) / (4000 / tau) < 1.6


def test_correlated_nees_bounds_accept_a_consistent_filter_and_reject_a_wrong_one():
    rng = np.random.default_rng(11)
    n, trials = 600, 200
    P = np.broadcast_to(np.eye(3), (n, 3, 3))
    naive_out = corrected_out = 0
    for _ in range(trials):
        s = ev.nees_series(_ar1_errors(rng, n, 0.95, 1.0), P)  # consistent: P is the truth
        avg = float(s.mean())
        lo, hi = ev.nees_bounds(3, n)
        naive_out += not lo <= avg <= hi
        lo, hi = ev.nees_bounds(3, ev.effective_samples(s))
        corrected_out += not lo <= avg <= hi
    # the interval for n independent samples rejects most consistent runs; the one for the
    # series' effective sample size about the nominal 5 %
    assert naive_out / trials > 0.5
    assert corrected_out / trials < 0.15
    # an over-confident filter (errors 1.5x its std) is still refused on a long run
    s = ev.nees_series(_ar1_errors(rng, 6000, 0.95, 1.5), np.broadcast_to(np.eye(3), (6000, 3, 3)))
    lo, hi = ev.nees_bounds(3, ev.effective_samples(s))
    assert s.mean() > hi
