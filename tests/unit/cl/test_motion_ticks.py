"""The compiled tick loop of a robot's own block against propagate_robot applied tick by tick."""

from __future__ import annotations

import numpy as np
import pytest

from activesense.cl.motion import propagate_robot, propagate_robot_ticks


def _random_block(rng):
    A = rng.standard_normal((3, 3))
    cov = A @ A.T + 0.1 * np.eye(3)
    phi = np.eye(3) + 0.1 * rng.standard_normal((3, 3))
    pose = np.array([*rng.uniform(-20, 20, 2), rng.uniform(-np.pi, np.pi)])
    Q = np.diag(rng.uniform(0.001, 0.1, 2))
    return pose, cov, phi, Q


@pytest.mark.parametrize("n", [0, 1, 4, 17])
def test_compiled_ticks_equal_propagate_robot_tick_by_tick(n):
    rng = np.random.default_rng(n)
    for _ in range(50):
        pose, cov, phi, Q = _random_block(rng)
        v, w = rng.uniform(-2, 2, n), rng.uniform(-3, 3, n)
        dt = rng.uniform(0, 0.5, n)
        ref_p, ref_c, ref_a = pose, cov, phi
        for j in range(n):  # the independent reference: one tick at a time
            ref_p, ref_c, ref_a = propagate_robot(ref_p, ref_c, ref_a, v[j], w[j], dt[j], Q)
        for backend in ("numba", "numpy"):
            p, c, a = propagate_robot_ticks(pose, cov, phi, v, w, dt, Q, backend=backend)
            np.testing.assert_allclose(p, ref_p, rtol=0, atol=1e-12)
            np.testing.assert_allclose(c, ref_c, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(a, ref_a, rtol=1e-12, atol=1e-12)
            assert -np.pi < p[2] <= np.pi


def test_inputs_are_not_modified_and_bad_ticks_are_refused():
    rng = np.random.default_rng(7)
    pose, cov, phi, Q = _random_block(rng)
    before = [a.copy() for a in (pose, cov, phi, Q)]
    propagate_robot_ticks(pose, cov, phi, [1.0, 0.5], [0.1, -0.2], [0.1, 0.1], Q)
    for a, b in zip((pose, cov, phi, Q), before, strict=True):
        assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="dt >= 0"):
        propagate_robot_ticks(pose, cov, phi, [1.0], [0.0], [-0.1], Q)
    with pytest.raises(ValueError, match="finite"):
        propagate_robot_ticks(pose, cov, phi, [np.nan], [0.0], [0.1], Q)
    with pytest.raises(ValueError, match="shapes"):
        propagate_robot_ticks(pose, cov, phi, [1.0, 2.0], [0.0], [0.1], Q)
    with pytest.raises(ValueError, match="backend"):
        propagate_robot_ticks(pose, cov, phi, [1.0], [0.0], [0.1], Q, backend="fortran")
