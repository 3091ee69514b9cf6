"""Measurement models of Section 3.3.2: values, Jacobians (finite differences), residuals."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from activesense.estimation import Sensor, full_jacobian, jacobian, measure, noise_cov, residual

SENSORS = [Sensor(sigma_d=2.0, sigma_theta=0.7), Sensor(sigma_theta=0.5), Sensor(sigma_d=1.4)]
coord = st.floats(-50, 50)


def test_values_distance_then_bearing():
    z = measure(np.array([3.0, 4.0]), np.array([0.0, 0.0]), SENSORS[0])
    np.testing.assert_allclose(z, [5.0, math.atan2(4.0, 3.0)])
    assert measure(np.array([0.0, -1.0]), np.zeros(2), SENSORS[1]).shape == (1,)
    np.testing.assert_allclose(measure(np.array([-2.0, 0.0]), np.zeros(2), SENSORS[1]), [math.pi])
    np.testing.assert_allclose(measure(np.array([1.0, 1.0]), np.zeros(2), SENSORS[2]), [2**0.5])


@settings(max_examples=80, deadline=None, derandomize=True)
@given(tx=coord, ty=coord, sx=coord, sy=coord, k=st.integers(0, 2))
def test_jacobian_against_central_differences(tx, ty, sx, sy, k):
    t, s = np.array([tx, ty]), np.array([sx, sy])
    if np.hypot(*(t - s)) < 0.5:
        return
    sensor = SENSORS[k]
    H = jacobian(t, s, sensor)
    e = 1e-6
    for j in range(2):
        d = np.zeros(2)
        d[j] = e
        dz = residual(measure(t + d, s, sensor), measure(t - d, s, sensor), sensor) / (2 * e)
        np.testing.assert_allclose(H[:, j], dz, rtol=1e-5, atol=1e-8)
        dzs = residual(measure(t, s + d, sensor), measure(t, s - d, sensor), sensor) / (2 * e)
        np.testing.assert_allclose(-H[:, j], dzs, rtol=1e-5, atol=1e-8)


def test_jacobian_matches_eq_3_11():
    # h_d = -p / ||p||, h_theta = J p / p^T p with p = p_S - p_T and J = C(-pi/2)
    t, s = np.array([1.0, 2.0]), np.array([4.0, -2.0])
    p = s - t
    J = np.array([[0.0, 1.0], [-1.0, 0.0]])
    H = jacobian(t, s, SENSORS[0])
    np.testing.assert_allclose(H[0], -p / np.linalg.norm(p))
    np.testing.assert_allclose(H[1], J @ p / (p @ p))
    Hf = full_jacobian(t, s, SENSORS[0], 6)
    assert Hf.shape == (2, 6) and np.all(Hf[:, 2:] == 0) and np.all(Hf[:, :2] == H)


def test_noise_and_wrapped_residual():
    np.testing.assert_allclose(noise_cov(SENSORS[0]), np.diag([4.0, 0.49]))
    np.testing.assert_allclose(noise_cov(SENSORS[1]), [[0.25]])
    r = residual(np.array([1.0, math.pi - 0.1]), np.array([0.5, -math.pi + 0.1]), SENSORS[0])
    np.testing.assert_allclose(r, [0.5, -0.2], atol=1e-12)
    r = residual(np.array([-math.pi + 0.05]), np.array([math.pi - 0.05]), SENSORS[1])
    np.testing.assert_allclose(r, [0.1], atol=1e-12)
    assert residual(np.array([math.pi]), np.array([0.0]), SENSORS[1])[0] == pytest.approx(math.pi)


def test_validation():
    with pytest.raises(ValueError, match="coincide"):
        measure(np.zeros(2), np.zeros(2), SENSORS[0])
    with pytest.raises(ValueError, match="shape"):
        jacobian(np.zeros(3), np.ones(2), SENSORS[0])
    with pytest.raises(ValueError, match="sensor"):
        noise_cov("not a sensor")
    with pytest.raises(ValueError, match="shape"):
        residual(np.zeros(2), np.zeros(2), SENSORS[1])
    s = Sensor(sigma_d=1.0)
    assert (s.kappa_d, s.kappa_theta, s.dim) == (1, 0, 1)
