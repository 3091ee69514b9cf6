"""Target motion models: Van Loan discretization against closed forms and quadrature."""

import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm

from activesense.estimation import cv_model, discretize, nth_order_model


def test_cv_model_closed_form():
    dt, q = 0.1, 1.0
    Phi, Q = cv_model(dt, q)
    I2 = np.eye(2)
    np.testing.assert_allclose(Phi, np.block([[I2, dt * I2], [0 * I2, I2]]), atol=1e-15)
    Qref = q * np.block([[dt**3 / 3 * I2, dt**2 / 2 * I2], [dt**2 / 2 * I2, dt * I2]])
    np.testing.assert_allclose(Q, Qref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_nth_order_against_quadrature(order):
    dt, q = 0.37, 2.5
    Phi, Q = nth_order_model(order, dt, q)
    n = 2 * order
    F = np.zeros((n, n))
    for j in range(order - 1):
        F[2 * j : 2 * j + 2, 2 * j + 2 : 2 * j + 4] = np.eye(2)
    G = np.zeros((n, 2))
    G[-2:] = np.eye(2)
    np.testing.assert_allclose(Phi, expm(F * dt), atol=1e-14)
    integrand = lambda s: expm(F * s) @ G @ (q * np.eye(2)) @ G.T @ expm(F * s).T
    Qref, _ = quad_vec(integrand, 0.0, dt, epsabs=1e-14, epsrel=1e-12)
    np.testing.assert_allclose(Q, Qref, rtol=1e-9, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(Q) > -1e-15)


def test_discretize_general_model():
    rng = np.random.default_rng(0)
    F = rng.normal(size=(6, 6))
    G = rng.normal(size=(6, 2))
    Qc = np.array([[2.0, 0.3], [0.3, 1.0]])
    Phi, Q = discretize(F, G, Qc, 0.2)
    integrand = lambda s: expm(F * s) @ G @ Qc @ G.T @ expm(F * s).T
    Qref, _ = quad_vec(integrand, 0.0, 0.2, epsabs=1e-13, epsrel=1e-11)
    np.testing.assert_allclose(Q, Qref, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(Phi, expm(F * 0.2), rtol=1e-12)


@pytest.mark.parametrize(
    "args, field",
    [
        ((np.eye(2), np.eye(2), np.eye(2), -0.1), "dt"),
        ((np.eye(2), np.eye(3), np.eye(2), 0.1), "G"),
        ((np.ones((2, 3)), np.eye(2), np.eye(2), 0.1), "F"),
        ((np.eye(2), np.eye(2), np.eye(3), 0.1), "Qc"),
    ],
)
def test_discretize_validation(args, field):
    with pytest.raises(ValueError, match=field):
        discretize(*args)


def test_order_and_q_validation():
    with pytest.raises(ValueError, match="order"):
        nth_order_model(0, 0.1, 1.0)
    with pytest.raises(ValueError, match="q must"):
        cv_model(0.1, -1.0)
