"""The summary's and the plots' measures against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from activesense.estimation.metrics import ellipse_xy, position_error, rmse, to_local
from activesense.estimation.planar import to_global


def test_rmse_and_position_error_closed_forms():
    assert rmse([3.0, 4.0]) == pytest.approx(math.sqrt(12.5))
    assert math.isnan(rmse([]))
    assert position_error([1.0, 2.0, 0.3], [4.0, 6.0]) == pytest.approx(5.0)


@pytest.mark.parametrize("seed", range(5))
def test_to_local_inverts_to_global(seed):
    rng = np.random.default_rng(seed)
    pose = np.array([*rng.normal(size=2) * 5, rng.uniform(-math.pi, math.pi)])
    p = rng.normal(size=2) * 3
    np.testing.assert_allclose(to_global(pose, to_local(pose, p)), p, atol=1e-12)


@pytest.mark.parametrize(
    "cov",
    [[[2.0, 0.3], [0.3, 0.5]], [[1.0, -0.9], [-0.9, 1.0]], [[0.01, 0.0], [0.0, 4.0]]],
    ids=["tilted", "correlated", "axis-aligned"],
)
def test_ellipse_points_lie_on_the_nsigma_contour(cov):
    mean = np.array([1.5, -2.0])
    x, y = ellipse_xy(mean, cov, nsigma=3.0, n=50)
    d = np.c_[x, y] - mean
    q = np.einsum("ij,jk,ik->i", d, np.linalg.inv(cov), d)  # (p - m)^T P^-1 (p - m)
    np.testing.assert_allclose(q, 9.0, rtol=1e-10)
    # the extent along each axis is nsigma * sqrt(P_ii) (a closed form of the ellipse)
    assert np.ptp(x) / 2 == pytest.approx(3.0 * math.sqrt(cov[0][0]), rel=2e-3)


def test_singular_covariance_draws_a_segment():
    x, y = ellipse_xy([0.0, 0.0], [[1.0, 1.0], [1.0, 1.0]], nsigma=2.0)
    np.testing.assert_allclose(x, y, atol=1e-12)  # along the eigenvector (1, 1)
    assert np.max(np.hypot(x, y)) == pytest.approx(2.0 * math.sqrt(2.0), rel=1e-3)
