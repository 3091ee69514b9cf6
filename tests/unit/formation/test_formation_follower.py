"""Follower EKF (Eqs. 2.6-2.12): Jacobians against central differences, closed forms."""

import numpy as np
import pytest

from activesense.estimation.angles import wrap_angle
from activesense.formation.follower import (
    FollowerNoise,
    MotionCommand,
    apply_command,
    bearing,
    bearing_jacobian,
    motion,
    motion_jacobians,
    predict,
    rotate_then_translate,
    update,
)


def num_jac(f, x, eps=1e-6):
    x = np.asarray(x, float)
    cols = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = eps
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("wL", [0.0, 0.3], ids=["straight-leader", "turning-leader"])
def test_motion_jacobians_match_central_differences(wL):
    x = np.array([-1.2, 1.9, 0.4])
    uL, uF, dt = (1.0, wL), (1.3, -0.2), 0.05
    Phi, G = motion_jacobians(x, uL, uF, dt)
    Phi_num = num_jac(lambda z: motion(z, uL, uF, dt), x)
    G_num = num_jac(lambda w: motion(x, uL, (uF[0] + w[0], uF[1] + w[1]), dt), np.zeros(2))
    np.testing.assert_allclose(Phi, Phi_num, atol=1e-8)
    np.testing.assert_allclose(G, G_num, atol=1e-8)


def test_motion_is_eq_2_7_for_a_straight_leader():
    x = np.array([-1.0, 2.0, 0.3])
    out = motion(x, (1.0, 0.0), (0.8, 0.5), 0.05)
    expect = [
        -1.0 + np.cos(0.3) * 0.8 * 0.05 - 1.0 * 0.05,
        2.0 + np.sin(0.3) * 0.8 * 0.05,
        0.3 + 0.5 * 0.05,
    ]
    np.testing.assert_allclose(out, expect, rtol=0, atol=1e-15)


def test_bearing_jacobian_matches_central_differences():
    x = np.array([-1.1, 2.2, 0.7])
    h_num = num_jac(lambda z: np.unwrap([bearing(x), bearing(z)])[1], x)
    np.testing.assert_allclose(bearing_jacobian(x[:2]), h_num, atol=1e-8)
    # Eq. (2.11): [-sin(theta), cos(theta), -d] / d
    d, th = np.hypot(x[0], x[1]), np.arctan2(x[1], x[0])
    np.testing.assert_allclose(bearing_jacobian(x[:2]), [-np.sin(th) / d, np.cos(th) / d, -1.0])


def test_predict_covariance_is_phi_p_phit_plus_gqgt():
    x = np.array([-1.0, 2.0, 0.2])
    P = np.diag([0.1, 0.1, 4e-4])
    noise = FollowerNoise(0.2, 0.1)
    dt, vF = 0.05, 1.2
    c, s = np.cos(0.2), np.sin(0.2)
    Phi = np.array([[1, 0, -s * vF * dt], [0, 1, c * vF * dt], [0, 0, 1]])
    G = np.array([[c * dt, 0], [s * dt, 0], [0, dt]])
    expect = Phi @ P @ Phi.T + G @ np.diag([0.04, 0.01]) @ G.T
    _, P1 = predict(x, P, (1.0, 0.0), (vF, 0.3), dt, noise)
    np.testing.assert_allclose(P1, expect, rtol=1e-14, atol=1e-16)


def test_update_covariance_matches_information_form():
    rng = np.random.default_rng(3)
    L = rng.normal(size=(3, 3))
    P = L @ L.T + 0.05 * np.eye(3)
    x = np.array([-1.0, 2.0, 0.1])
    sb = 0.02
    _, P1 = update(x, P, bearing(x) + 0.01, sb)
    h = bearing_jacobian(x[:2])
    info = np.linalg.inv(P) + np.outer(h, h) / sb**2
    np.testing.assert_allclose(P1, np.linalg.inv(info), rtol=1e-8, atol=1e-12)


def test_update_moves_estimate_by_kalman_gain_times_wrapped_innovation():
    x = np.array([-1.0, 2.0, 3.1])
    P = np.diag([0.1, 0.1, 0.01])
    z = float(wrap_angle(bearing(x) + 0.05))
    x1, _ = update(x, P, z, 0.02)
    h = bearing_jacobian(x[:2])
    K = P @ h / (h @ P @ h + 0.02**2)
    expect = x + K * 0.05
    np.testing.assert_allclose(x1[:2], expect[:2], atol=1e-12)
    assert abs(wrap_angle(x1[2] - expect[2])) < 1e-12


@pytest.mark.parametrize("wL", [0.0, 0.2], ids=["straight-leader", "turning-leader"])
def test_rotate_then_translate_reaches_the_target_without_noise(wL):
    x = np.array([-1.0, 2.0, 0.4])
    target = np.array([-0.9, 2.15])
    uL = (1.0, wL)
    cmd = rotate_then_translate(x, target, uL, 0.05)
    assert isinstance(cmd, MotionCommand) and cmd.v >= 0
    z = x
    for u in cmd.phases():
        z = motion(z, uL, u, 0.025)
    np.testing.assert_allclose(z[:2], target, atol=1e-12)
    # the filter's propagation goes through the same two halves
    xp, Pp = apply_command(x, np.eye(3) * 1e-3, cmd, uL, FollowerNoise(0.0, 0.0))
    np.testing.assert_allclose(xp, z, atol=1e-12)


@pytest.mark.parametrize(
    "call, field",
    [
        (lambda: FollowerNoise(sigma_v=-1.0), "sigma_v"),
        (lambda: FollowerNoise(sigma_w=float("nan")), "sigma_w"),
        (lambda: update(np.zeros(3), np.eye(3), 0.1, 0.02), "x"),
        (lambda: update(np.ones(3), np.eye(3), 0.1, 0.0), "sigma_beta"),
        (lambda: predict(np.ones(3), np.eye(3), (1, 0), (1, 0), -0.1, FollowerNoise()), "dt"),
        (lambda: predict(np.ones(2), np.eye(3), (1, 0), (1, 0), 0.1, FollowerNoise()), "x"),
        (lambda: rotate_then_translate(np.ones(3), [np.nan, 1.0], (1, 0), 0.05), "p_next"),
    ],
)
def test_bad_inputs_raise_value_error_naming_the_field(call, field):
    with pytest.raises(ValueError, match=field):
        call()
