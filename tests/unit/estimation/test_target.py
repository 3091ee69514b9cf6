"""Target motion models: Van Loan discretization against closed forms and quadrature."""

import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm

from activesense.estimation import cv_model, discretize, nth_order_model, ou_model, ou_speed_sigma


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


# -- the Ornstein-Uhlenbeck velocity model (the sessions' bounded-speed target) -------------


def _ou_continuous(tau):
    F = np.zeros((4, 4))
    F[:2, 2:] = np.eye(2)
    F[2:, 2:] = -np.eye(2) / tau
    G = np.zeros((4, 2))
    G[2:] = np.eye(2)
    return F, G


@pytest.mark.parametrize("tau", [0.3, 1.0, 4.0, 20.0, 1e3, 1e6])
@pytest.mark.parametrize("dt", [0.1, 0.5, 2.0])
def test_ou_model_closed_form_equals_van_loan(tau, dt):
    q = 0.7
    F, G = _ou_continuous(tau)
    Phi_ref, Q_ref = discretize(F, G, q * np.eye(2), dt)
    Phi, Q = ou_model(dt, q, tau)
    np.testing.assert_allclose(Phi, Phi_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Q, Q_ref, rtol=1e-10, atol=1e-300)
    assert np.all(np.linalg.eigvalsh(Q) > 0)


@pytest.mark.parametrize("tau, dt", [(0.05, 0.5), (0.5, 0.5), (10.0, 0.5)])
def test_ou_model_against_quadrature(tau, dt):
    """Also where Van Loan's exp(+dt/tau) block loses precision (tau << dt)."""
    q = 0.02
    F, G = _ou_continuous(tau)
    Phi, Q = ou_model(dt, q, tau)
    np.testing.assert_allclose(Phi, expm(F * dt), rtol=1e-12, atol=1e-15)
    integrand = lambda s: expm(F * s) @ G @ (q * np.eye(2)) @ G.T @ expm(F * s).T
    Qref, _ = quad_vec(integrand, 0.0, dt, epsabs=1e-16, epsrel=1e-12)
    np.testing.assert_allclose(Q, Qref, rtol=1e-9, atol=1e-18)


def test_ou_model_tends_to_cv_as_tau_grows():
    Phi_cv, Q_cv = cv_model(0.5, 0.01)
    Phi, Q = ou_model(0.5, 0.01, 1e9)
    np.testing.assert_allclose(Phi, Phi_cv, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(Q, Q_cv, rtol=1e-8, atol=1e-18)


@pytest.mark.parametrize("q, tau", [(0.01, 20.0), (0.05, 4.0), (0.02, 10.0)])
def test_ou_stationary_speed_is_sqrt_q_tau_over_2(q, tau):
    """The velocity block's fixed point of P = Phi P Phi^T + Q (a discrete Lyapunov equation,
    solved by scipy) is sigma_v^2 I with sigma_v = sqrt(q tau / 2), at any dt."""
    from scipy.linalg import solve_discrete_lyapunov

    for dt in (0.1, 0.5):
        Phi, Q = ou_model(dt, q, tau)
        Pv = solve_discrete_lyapunov(Phi[2:, 2:], Q[2:, 2:])
        np.testing.assert_allclose(Pv, ou_speed_sigma(q, tau) ** 2 * np.eye(2), rtol=1e-12)
    assert ou_speed_sigma(q, tau) == pytest.approx(np.sqrt(q * tau / 2), rel=1e-15)


def test_ou_stationary_speed_by_simulation():
    """Seeded draws of the discretized model: the sample velocity std per axis after many
    correlation times is sqrt(q tau / 2) (4000 independent chains, 1.5% of it at 5 sigma)."""
    q, tau, dt = 0.01, 20.0, 0.5
    Phi, Q = ou_model(dt, q, tau)
    L = np.linalg.cholesky(Q)
    rng = np.random.default_rng(3)
    x = np.zeros((4000, 4))
    for _ in range(int(10 * tau / dt)):
        x = x @ Phi.T + rng.standard_normal(x.shape) @ L.T
    sd = x[:, 2:].std(axis=0)
    np.testing.assert_allclose(sd, ou_speed_sigma(q, tau), rtol=5 / np.sqrt(2 * 4000))


@pytest.mark.parametrize(
    "args, field",
    [((0.0, 0.01, 10.0), "dt"), ((0.5, -0.01, 10.0), "q"), ((0.5, 0.01, 0.0), "tau"),
     ((0.5, 0.01, float("inf")), "tau")],
)  # fmt: skip
def test_ou_model_validation(args, field):
    with pytest.raises(ValueError, match=field):
        ou_model(*args)
