"""EKF: update against the information form, batch vs sequential, Lemma 4 vs the full update."""

import numpy as np

from activesense.estimation import (
    Sensor,
    cv_model,
    full_jacobian,
    noise_cov,
    position_posterior_cov,
    predict,
    update,
)


def spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + 0.1 * np.eye(n)


def test_predict_matches_eqs_3_3_3_4():
    rng = np.random.default_rng(0)
    Phi, Q = cv_model(0.1, 1.0)
    x, P = rng.normal(size=4), spd(rng, 4)
    x2, P2 = predict(x, P, Phi, Q)
    np.testing.assert_allclose(x2, Phi @ x)
    np.testing.assert_allclose(P2, Phi @ P @ Phi.T + Q, atol=1e-14)
    np.testing.assert_array_equal(P2, P2.T)


def test_update_equals_information_form():
    rng = np.random.default_rng(1)
    x, P = rng.normal(size=4), spd(rng, 4)
    H, R = rng.normal(size=(3, 4)), spd(rng, 3)
    r = rng.normal(size=3)
    x2, P2, nis = update(x, P, r, H, R)
    Pinf = np.linalg.inv(np.linalg.inv(P) + H.T @ np.linalg.solve(R, H))  # Eq. (3.22)
    np.testing.assert_allclose(P2, Pinf, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(x2, x + Pinf @ H.T @ np.linalg.solve(R, r), rtol=1e-10)
    S = H @ P @ H.T + R
    assert np.isclose(nis, r @ np.linalg.solve(S, r))


def test_batch_equals_sequential():
    rng = np.random.default_rng(2)
    x, P = rng.normal(size=4), spd(rng, 4)
    H1, H2 = rng.normal(size=(2, 4)), rng.normal(size=(1, 4))
    R1, R2 = np.diag([0.5, 0.2]), np.array([[0.3]])
    r1, r2 = rng.normal(size=2), rng.normal(size=1)
    xb, Pb, _ = update(x, P, np.r_[r1, r2], np.vstack([H1, H2]), np.diag([0.5, 0.2, 0.3]))
    # sequential: the second innovation is re-linearized about the same point, so shift it
    xs, Ps, _ = update(x, P, r1, H1, R1)
    xs, Ps, _ = update(xs, Ps, r2 - H2 @ (xs - x), H2, R2)
    np.testing.assert_allclose(xb, xs, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Pb, Ps, rtol=1e-12, atol=1e-12)


def test_lemma_4_position_block():
    rng = np.random.default_rng(3)
    P = spd(rng, 6)  # a constant-acceleration state, order 3
    t, sensors = np.array([1.0, 2.0]), [Sensor(2.0, 0.7), Sensor(sigma_theta=0.5)]
    spos = [np.array([5.0, -1.0]), np.array([-3.0, 4.0])]
    H = np.vstack([full_jacobian(t, s, k, 6) for s, k in zip(spos, sensors, strict=True)])
    R = np.diag(np.concatenate([np.diag(noise_cov(k)) for k in sensors]))
    _, P2, _ = update(np.zeros(6), P, np.zeros(3), H, R)
    P11 = position_posterior_cov(P[:2, :2], H[:, :2], R)
    np.testing.assert_allclose(P2[:2, :2], P11, rtol=1e-10, atol=1e-12)
