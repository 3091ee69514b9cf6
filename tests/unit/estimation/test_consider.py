"""The Schmidt (consider) target estimator against independent dense forms: numerical
Hessians and Monte Carlo for the second-order noise, the joint Joseph-form update with the
robots' gain held at zero for the Schmidt update, joint Gaussian conditioning for the
correlated update."""

import numpy as np
import pytest
import scipy.linalg

from activesense.estimation import consider
from activesense.estimation import measurement as meas


def _spd(rng, n, scale=1.0):
    A = rng.standard_normal((n, n))
    return scale * (A @ A.T / n + 0.2 * np.eye(n))


def _h(rows):
    def f(d):
        out = []
        for name in rows:
            out.append(np.hypot(d[0], d[1]) if name == "range" else np.arctan2(d[1], d[0]))
        return np.array(out)

    return f


def _hessians_fd(f, delta, h=1e-4):
    m = len(f(delta))
    Hs = np.zeros((m, 2, 2))
    for a in range(2):
        for b in range(2):
            ea, eb = np.eye(2)[a] * h, np.eye(2)[b] * h
            Hs[:, a, b] = (
                f(delta + ea + eb) - f(delta + ea - eb) - f(delta - ea + eb) + f(delta - ea - eb)
            ) / (4 * h * h)
    return Hs


ROWS = [("range",), ("bearing",), ("range", "bearing")]


@pytest.mark.parametrize("rows", ROWS, ids=["range", "bearing", "both"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_second_order_noise_equals_the_numerical_hessian_form(rows, seed):
    rng = np.random.default_rng(seed)
    delta = rng.uniform(0.5, 3.0, 2) * rng.choice([-1, 1], 2)
    P_d = _spd(rng, 2, 0.3)
    Hs = _hessians_fd(_h(rows), delta)
    want = np.array([[0.5 * np.trace(Ha @ P_d @ Hb @ P_d) for Hb in Hs] for Ha in Hs])
    got = consider.second_order_noise(delta, P_d, rows)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-10)


def test_second_order_noise_is_the_covariance_of_the_quadratic_term_monte_carlo():
    """cov(1/2 e^T H_a e, 1/2 e^T H_b e) for e ~ N(0, P_d), by sampling (seeded)."""
    rng = np.random.default_rng(4)
    delta, P_d = np.array([1.2, -0.7]), _spd(rng, 2, 0.2)
    rows = ("range", "bearing")
    Hs = _hessians_fd(_h(rows), delta)
    e = rng.multivariate_normal(np.zeros(2), P_d, size=400_000)
    q = 0.5 * np.einsum("ni,aij,nj->na", e, Hs, e)
    want = np.cov(q.T)
    got = consider.second_order_noise(delta, P_d, rows)
    np.testing.assert_allclose(got, want, rtol=0.03, atol=1e-4 * np.abs(want).max())


def test_second_order_noise_rejects_a_zero_delta_and_unknown_rows():
    with pytest.raises(ValueError, match="nonzero"):
        consider.second_order_noise([0.0, 0.0], np.eye(2), ("range",))
    with pytest.raises(ValueError, match="range"):
        consider.second_order_noise([1.0, 0.0], np.eye(2), ("height",))


def _joseph_schmidt(P_joint, n_c, H_c, H_x, R, r):
    """Textbook Schmidt-Kalman on the joint [c; x]: the optimal gain's c rows zeroed, the
    covariance by the Joseph form (valid for any gain)."""
    H = np.hstack([H_c, H_x])
    S = H @ P_joint @ H.T + R
    K = P_joint @ H.T @ np.linalg.inv(S)
    K[:n_c] = 0.0
    I_KH = np.eye(len(P_joint)) - K @ H
    P_plus = I_KH @ P_joint @ I_KH.T + K @ R @ K.T
    return K @ r, P_plus


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_schmidt_update_is_the_joint_joseph_update_with_the_consider_gain_zero(seed):
    rng = np.random.default_rng(seed)
    n_c, n, m = 9, 4, 5
    P_joint = _spd(rng, n_c + n)
    H_c, H_x = rng.standard_normal((m, n_c)), rng.standard_normal((m, n))
    R, r, x = _spd(rng, m, 0.5), rng.standard_normal(m), rng.standard_normal(n)
    dz, P_plus = _joseph_schmidt(P_joint, n_c, H_c, H_x, R, r)
    x2, P2, P_cx2 = consider.schmidt_update(
        x, P_joint[n_c:, n_c:], P_joint[:n_c, n_c:], P_joint[:n_c, :n_c], r, H_x, H_c, R
    )
    np.testing.assert_allclose(x2, x + dz[n_c:], atol=1e-12)
    np.testing.assert_allclose(P2, P_plus[n_c:, n_c:], atol=1e-11)
    np.testing.assert_allclose(P_cx2, P_plus[:n_c, n_c:], atol=1e-11)
    np.testing.assert_allclose(P_plus[:n_c, :n_c], P_joint[:n_c, :n_c], atol=1e-11)


def test_target_update_is_schmidt_on_the_stacked_team_measurements():
    """Three robots (range, bearing, both), Jacobians by central differences of the
    measurement, the noise's second-order term from numerical Hessians."""
    rng = np.random.default_rng(11)
    sensors = [
        meas.Sensor(sigma_d=0.3, sigma_theta=None),
        meas.Sensor(sigma_d=None, sigma_theta=0.05),
        meas.Sensor(sigma_d=0.3, sigma_theta=0.05),
    ]
    N, n = 3, 9
    robot_x = np.c_[rng.uniform(-5, 5, (N, 2)), rng.uniform(-3, 3, N)]
    P_joint = 0.05 * _spd(rng, n + 4)
    tx = np.array([0.4, -0.3, 0.2, 0.1])
    targets = [meas.measure(tx[:2] + 0.2, robot_x[i, :2], s) + 0.01 for i, s in enumerate(sensors)]
    H_rows, r_rows, R_blocks = [], [], []
    for i, (z, s) in enumerate(zip(targets, sensors, strict=True)):
        rows = ("range",) * s.kappa_d + ("bearing",) * s.kappa_theta
        f = _h(rows)
        d0 = tx[:2] - robot_x[i, :2]
        J = np.array([(f(d0 + e) - f(d0 - e)) / 2e-6 for e in 1e-6 * np.eye(2)]).T
        Hf = np.zeros((len(z), n + 4))
        Hf[:, 3 * i : 3 * i + 2] = -J
        Hf[:, n : n + 2] = J
        H_rows.append(Hf)
        r_rows.append(meas.residual(z, meas.measure(tx[:2], robot_x[i, :2], s), s))
        D = np.zeros((2, n + 4))
        D[:, n : n + 2], D[:, 3 * i : 3 * i + 2] = np.eye(2), -np.eye(2)
        P_d = D @ P_joint @ D.T
        Hs = _hessians_fd(f, d0)
        R2 = np.array([[0.5 * np.trace(a @ P_d @ b @ P_d) for b in Hs] for a in Hs])
        R_blocks.append(meas.noise_cov(s) + R2)
    m = sum(len(b) for b in R_blocks)
    R = np.zeros((m, m))
    j = 0
    for b in R_blocks:
        R[j : j + len(b), j : j + len(b)] = b
        j += len(b)
    H = np.vstack(H_rows)
    dz, P_plus = _joseph_schmidt(P_joint, n, H[:, :n], H[:, n:], R, np.concatenate(r_rows))
    got = consider.target_update(
        tx, P_joint[n:, n:], robot_x, P_joint[:n, :n], targets, sensors, P_joint[:n, n:]
    )
    np.testing.assert_allclose(got[0], tx + dz[n:], atol=1e-6)
    np.testing.assert_allclose(got[1], P_plus[n:, n:], atol=1e-7)
    np.testing.assert_allclose(got[2], P_plus[:n, n:], atol=1e-7)


def test_target_update_without_measurements_returns_the_prior():
    tx, tP = np.ones(4), np.eye(4)
    x, P, C = consider.target_update(tx, tP, np.zeros((2, 3)), np.eye(6), [np.zeros(0)] * 2, [])
    assert x is tx and P is tP and C.shape == (6, 4) and not C.any()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_correlated_update_is_the_target_part_of_a_joint_conditioning(seed):
    """A linear measurement of the robots alone, conditioned densely on the joint Gaussian
    [robots; target]; the target's part equals the correlated update driven by the robots'
    part."""
    rng = np.random.default_rng(seed)
    n_R, n_T, m = 9, 4, 6
    P = _spd(rng, n_R + n_T)
    mu = rng.standard_normal(n_R + n_T)
    H = np.hstack([rng.standard_normal((m, n_R)), np.zeros((m, n_T))])
    R, z = _spd(rng, m, 0.3), rng.standard_normal(m)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    mu_post = mu + K @ (z - H @ mu)
    P_post = P - K @ S @ K.T
    tx, tP, C = consider.correlated_update(
        mu[n_R:], P[n_R:, n_R:], P[:n_R, n_R:], P[:n_R, :n_R], P_post[:n_R, :n_R],
        mu_post[:n_R] - mu[:n_R],
    )  # fmt: skip
    np.testing.assert_allclose(tx, mu_post[n_R:], atol=1e-10)
    np.testing.assert_allclose(tP, P_post[n_R:, n_R:], atol=1e-10)
    np.testing.assert_allclose(C, P_post[:n_R, n_R:], atol=1e-10)


def test_cross_propagation_and_prediction_are_the_joint_ones():
    rng = np.random.default_rng(5)
    N = 3
    P = _spd(rng, 3 * N + 4)
    Phis = rng.standard_normal((N, 3, 3))
    Phi, Q = rng.standard_normal((4, 4)), _spd(rng, 4)
    F = np.zeros((3 * N + 4, 3 * N + 4))
    for i in range(N):
        F[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = Phis[i]
    F[3 * N :, 3 * N :] = np.eye(4)
    np.testing.assert_allclose(
        consider.propagate_cross(P[: 3 * N, 3 * N :], Phis), (F @ P @ F.T)[: 3 * N, 3 * N :],
        atol=1e-12,
    )  # fmt: skip
    G = np.eye(3 * N + 4)
    G[3 * N :, 3 * N :] = Phi
    x = rng.standard_normal(4)
    x2, P2, C2 = consider.predict(x, P[3 * N :, 3 * N :], P[: 3 * N, 3 * N :], Phi, Q)
    want = G @ P @ G.T
    np.testing.assert_allclose(x2, Phi @ x, atol=1e-12)
    np.testing.assert_allclose(P2, want[3 * N :, 3 * N :] + Q, atol=1e-12)
    np.testing.assert_allclose(C2, want[: 3 * N, 3 * N :], atol=1e-12)


def _target_update_loop(tx, tP, robot_x, robot_P, targets, sensors, C):
    """target_update robot by robot with the per-measurement functions (the form the batched
    one replaced): the same model, written independently of its array code."""
    n_R = robot_P.shape[0]
    HT, HR, rs, Rs = [], [], [], []
    for i, z in enumerate(targets):
        if z.size == 0:
            continue
        s, ps = sensors[i], robot_x[i, :2]
        if np.hypot(*(tx[:2] - ps)) < 1e-9:
            continue
        H = meas.jacobian(tx[:2], ps, s)
        Ht = np.zeros((H.shape[0], tx.size))
        Ht[:, :2] = H
        Hr = np.zeros((H.shape[0], n_R))
        Hr[:, 3 * i : 3 * i + 2] = -H
        HT.append(Ht)
        HR.append(Hr)
        a, b = slice(0, 2), slice(3 * i, 3 * i + 2)
        P_d = tP[a, a] + robot_P[b, b] - C[b, a] - C[b, a].T
        rows = ("range",) * s.kappa_d + ("bearing",) * s.kappa_theta
        Rs.append(meas.noise_cov(s) + consider.second_order_noise(tx[:2] - ps, P_d, rows))
        rs.append(meas.residual(z, meas.measure(tx[:2], ps, s), s))
    if not HT:
        return tx, tP, C
    R = scipy.linalg.block_diag(*Rs)
    return consider.schmidt_update(
        tx, tP, C, robot_P, np.concatenate(rs), np.vstack(HT), np.vstack(HR), R
    )


@pytest.mark.parametrize("seed", range(12))
def test_target_update_of_the_whole_team_at_once_equals_the_robot_by_robot_form(seed, sensor_kinds):
    """Teams of 1-25 robots with mixed sensors, some silent, one sometimes on the target."""
    rng = np.random.default_rng(seed)
    N = int(rng.integers(1, 26))
    n = 3 * N
    sensors = [sensor_kinds[int(k)] for k in rng.integers(0, 3, N)]
    robot_x = np.c_[rng.uniform(-8, 8, (N, 2)), rng.uniform(-3, 3, N)]
    P_joint = 0.05 * _spd(rng, n + 4)
    tx = np.array([0.4, -0.3, 0.2, 0.1])
    if seed % 3 == 0:
        robot_x[0, :2] = tx[:2]  # on the target: no measurement from it
    targets = []
    for i, s in enumerate(sensors):
        z = meas.measure(tx[:2] + rng.normal(0, 0.3, 2), robot_x[i, :2] + 1e-3, s)
        targets.append(z if rng.random() < 0.8 else np.zeros(0))
    if seed % 3 == 1 and sensors[-1].kappa_theta:  # a bearing residual across +-pi: wrapped
        robot_x[-1, :2] = tx[:2] + [5.0, -1e-3]  # predicted bearing just under pi
        targets[-1] = meas.measure(tx[:2] - [0.0, 0.05], robot_x[-1, :2], sensors[-1])
    args = (tx, P_joint[n:, n:], robot_x, P_joint[:n, :n], targets, sensors, P_joint[:n, n:])
    want = _target_update_loop(*args)
    got = consider.target_update(*args)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-14)


def test_target_update_refuses_a_measurement_of_the_wrong_size():
    s = meas.Sensor(sigma_d=0.3, sigma_theta=0.05)
    args = (np.array([1.0, 1.0, 0, 0]), np.eye(4), np.zeros((1, 3)), np.eye(3))
    with pytest.raises(ValueError, match=r"shape \(2,\), got \(1,\)"):
        consider.target_update(*args, [np.array([1.0])], [s])
    with pytest.raises(ValueError, match="sensor must be a Sensor"):
        consider.target_update(*args, [np.array([1.0, 0.5])], ["lidar"])
