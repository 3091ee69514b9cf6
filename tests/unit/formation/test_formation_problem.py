"""Objective of Eq. (2.13) and its polar form (2.14), against an explicit EKF update."""

import numpy as np

from activesense.formation.follower import bearing_jacobian
from activesense.formation.problem import (
    objective,
    objective_polar,
    polar_coefficients,
    posterior_weighted_trace,
    weighted_trace,
)


def random_prior(rng):
    L = rng.normal(size=(3, 3))
    return L @ L.T + 0.01 * np.eye(3)


def test_objective_is_the_weighted_trace_drop_of_the_ekf_update():
    rng = np.random.default_rng(0)
    for _ in range(20):
        P = random_prior(rng)
        p = rng.normal(size=2) * 2
        d0, sb = 2.3, 0.05
        h = bearing_jacobian(p)
        P_post = P - np.outer(P @ h, P @ h) / (h @ P @ h + sb**2)  # Eq. (2.12)
        W = np.diag([1.0, 1.0, d0])
        expect = np.trace(W @ P_post @ W)
        assert np.isclose(posterior_weighted_trace(P, p, sb, d0), expect, rtol=1e-12)
        assert np.isclose(weighted_trace(P, d0), np.trace(W @ P @ W), rtol=1e-14)


def test_polar_form_equals_direct_form():
    rng = np.random.default_rng(1)
    P = random_prior(rng)
    d0, sb = np.sqrt(5.0), 0.02
    co = polar_coefficients(P, d0, sb)
    d = rng.uniform(0.5, 3.0, size=50)
    th = rng.uniform(-np.pi, np.pi, size=50)
    p = d[:, None] * np.stack([np.cos(th), np.sin(th)], axis=-1)
    np.testing.assert_allclose(objective_polar(co, d, th), objective(P, p, sb, d0), rtol=1e-11)
    # negative d is the antipodal angle (both parametrise the same point)
    np.testing.assert_allclose(
        objective_polar(co, -d, th + np.pi), objective(P, p, sb, d0), rtol=1e-11
    )
