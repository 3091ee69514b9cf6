"""The ring's scalar fast path (Eq. 3.82) against the validated library calls:
conditional_prior / objective (matrix inverses) and optimal_single."""

import numpy as np
import pytest

from activesense.estimation.measurement import Sensor
from activesense.tracking import conditional_prior, objective, optimal_single
from activesense.tracking.conditional import (
    best_response_scalar,
    conditional_prior_adj,
    objective_scalar,
)

SENSORS = [Sensor(0.3, None), Sensor(None, 0.05), Sensor(0.3, 0.05), Sensor(0.5, 0.1)]


def _case(seed, m):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((4, 4))
    P = A @ A.T + 0.5 * np.eye(4)
    ps = rng.uniform(-4, 4, (m, 2))
    sensors = [SENSORS[j % len(SENSORS)] for j in range(m)]
    a = [float(s.info_d) for s in sensors]
    b = [float(s.info_theta) for s in sensors]
    return rng, P, ps, sensors, a, b


@pytest.mark.parametrize("m", [1, 3, 6])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_adjugate_over_det_is_the_conditional_prior(seed, m):
    _, P, ps, sensors, a, b = _case(seed, m)
    for t in range(m):
        q11, q12, q22, det = conditional_prior_adj(P, ps, a, b, t)
        others = [j for j in range(m) if j != t]
        want = conditional_prior(P[:2, :2], ps[others].reshape(-1, 2), [sensors[j] for j in others])
        np.testing.assert_allclose(np.array([[q11, q12], [q12, q22]]) / det, want, rtol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_objective_scalar_is_the_trace_objective(seed):
    _, P, ps, sensors, a, b = _case(seed, 4)
    np.testing.assert_allclose(objective_scalar(P, ps, a, b), objective(P[:2, :2], ps, sensors))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_best_response_is_optimal_single_on_the_conditional_prior(seed):
    rng, P, ps, sensors, a, b = _case(seed, 3)
    cs = rng.uniform(-4, 4, (3, 2))
    for t in range(3):
        got = best_response_scalar(P, ps, cs[t], t, 1.0, 0.8, a, b)
        others = [j for j in range(3) if j != t]
        P_t = conditional_prior(P[:2, :2], ps[others], [sensors[j] for j in others])
        want = optimal_single(P_t, cs[t], 1.0, 0.8, sensors[t])
        np.testing.assert_allclose(got, want, atol=1e-9)


def test_off_the_domain_is_none():
    _, P, ps, _, a, b = _case(0, 2)
    assert conditional_prior_adj(-P, ps, a, b) is None  # not positive definite
    assert conditional_prior_adj(P, np.zeros((2, 2)), a, b) is None  # a sensor on the target
    assert conditional_prior_adj(P, ps, a[:1], b[:1]) is None  # weights of another ring
    assert objective_scalar(P, ps[:, :1], a, b) is None
    assert best_response_scalar(P, ps, [np.nan, 0.0], 0, 1.0, 0.8, a, b) is None
    assert best_response_scalar(P, ps, [1.0, 0.0], 5, 1.0, 0.8, a, b) is None
