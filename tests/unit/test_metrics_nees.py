"""NEES of a run's pose estimate from its TUM and covariance logs (evaluation.metrics.nees_metrics):
errors drawn from the logged covariance are consistent; a 10x inflated covariance is not."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.metrics import nees_metrics
from evaluation.trajectory import nees_bounds, write_tum
from services.robot_agent.__main__ import COV_LOG_HEADER


def _write_run(tmp_path, scale: float, seed: int = 3):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 300.0, 0.05)
    gx, gy, gth = np.cos(t / 50), np.sin(t / 50), np.unwrap(t / 50 + np.pi / 2)
    P = np.diag([0.02**2, 0.03**2, np.radians(1.5) ** 2])
    P[0, 1] = P[1, 0] = 0.5 * 0.02 * 0.03
    e = rng.multivariate_normal(np.zeros(3), P, size=len(t))
    write_tum(tmp_path / "truth.tum", t, gx, gy, gth)
    write_tum(tmp_path / "est.tum", t, gx + e[:, 0], gy + e[:, 1], gth + e[:, 2])
    Ps = P * scale
    rows = [
        f"{ti:.3f},{Ps[0, 0]:.6e},{Ps[0, 1]:.6e},{Ps[0, 2]:.6e},{Ps[1, 1]:.6e},"
        f"{Ps[1, 2]:.6e},{Ps[2, 2]:.6e}"
        for ti in t
    ]
    (tmp_path / "cov.csv").write_text("\n".join([COV_LOG_HEADER, *rows]) + "\n")
    return tmp_path / "est.tum", tmp_path / "cov.csv", tmp_path / "truth.tum"


def test_consistent_errors_land_inside_the_chi2_interval(tmp_path):
    m = nees_metrics(*_write_run(tmp_path, scale=1.0))
    assert m["nees_samples"] == 300  # one sample per sim second
    assert m["nees_pose"] == pytest.approx(3.0, abs=0.45)
    assert m["nees_position"] == pytest.approx(2.0, abs=0.35)
    assert m["nees_consistent"]


def test_an_inflated_covariance_is_flagged_as_over_cautious(tmp_path):
    m = nees_metrics(*_write_run(tmp_path, scale=10.0))
    assert m["nees_pose"] < m["nees_pose_bounds_95"][0]
    assert not m["nees_consistent"]


def test_a_covariance_log_out_of_step_with_the_estimate_is_refused(tmp_path):
    est, cov, truth = _write_run(tmp_path, scale=1.0)
    cov.write_text("\n".join(cov.read_text().splitlines()[:-5]) + "\n")
    assert "error" in nees_metrics(est, cov, truth)


def test_bounds_shrink_towards_k_with_more_samples():
    lo10, hi10 = nees_bounds(3, 10)
    lo1k, hi1k = nees_bounds(3, 1000)
    assert lo10 < lo1k < 3.0 < hi1k < hi10
