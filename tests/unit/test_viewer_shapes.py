"""The viewer's pose shapes: the covariance ellipse in closed form against numpy's eigh."""

import math

import numpy as np

from services.viewer.recorder import _ellipse


def test_ellipse_lies_on_the_two_sigma_contour_and_spans_the_eigen_axes():
    rng = np.random.default_rng(3)
    for _ in range(200):
        a = rng.normal(size=(2, 2))
        cov = a @ a.T * rng.uniform(1e-6, 2.0)
        pts = _ellipse(1.5, -0.5, cov)
        assert pts.shape == (25, 2) and np.allclose(pts[0], pts[-1])  # closed
        d = pts - (1.5, -0.5)
        q = np.einsum("ij,jk,ik->i", d, np.linalg.inv(cov), d)
        assert np.allclose(q, 4.0, rtol=1e-6)  # every point at Mahalanobis distance 2
        vals = np.linalg.eigh(cov)[0]
        far = np.max(np.hypot(d[:, 0], d[:, 1]))
        assert math.isclose(far, 2.0 * math.sqrt(vals[1]), rel_tol=1e-9)  # major axis reached


def test_degenerate_covariance_gives_a_segment_not_nan():
    pts = _ellipse(0.0, 0.0, np.array([[0.04, 0.0], [0.0, 0.0]]))
    assert np.isfinite(pts).all()
    assert np.allclose(pts[:, 1], 0.0) and math.isclose(np.max(pts[:, 0]), 0.4)
