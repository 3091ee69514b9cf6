"""Eq. (3.82) on plain floats: the Gauss-Seidel ring's fast path.

A turn of the ring (Algorithm 2) is on a session's critical path, so its conditional prior
and objective are computed here with scalar sums, without the per-call array validation and
small-array numpy calls of :func:`activesense.tracking.conditional_prior` /
:func:`activesense.tracking.objective`; round-off apart, the same numbers (tested). Each
function returns None off its domain (a nonpositive prior, a sensor on the target, a
non-finite value): the caller then takes the validated library call, which computes or raises
naming the bad input.

References
----------
Dissertation (shared/seed/), Chapter 3, Eqs. (3.26), (3.81)-(3.82), Algorithm 2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from activesense.tracking.single import solve_single


def conditional_prior_adj(
    prior_cov: npt.ArrayLike,
    ps: npt.ArrayLike,
    info_d: Sequence[float],
    info_theta: Sequence[float],
    skip: int = -1,
) -> tuple[float, float, float, float] | None:
    """The information Y = P^{-1} + sum_{j != skip} I_j as its adjugate and determinant.

    With p_j = (x, y), d = ||p_j||^2, robot j's information is (Eq. 3.82)

        I_j = (a_j - b_j / d) / d p_j p_j^T + (b_j / d) I,

    a_j = 1/sigma_d^2 (0 without range), b_j = 1/sigma_theta^2 (0 without bearing). Then
    P_skip = Y^{-1} = adj(Y) / det(Y) = [[q11, q12], [q12, q22]] / det.

    Parameters
    ----------
    prior_cov : (n, n) ndarray, n >= 2
        P_{k+1|k}; its position block [:2, :2] is used (symmetrized).
    ps : (m, 2) ndarray
        Relative sensor positions p_j, m.
    info_d, info_theta : sequence of float, length m
        a_j and b_j of each sensor.
    skip : int
        The robot whose turn it is (its information left out); -1: none (the posterior of
        Eq. 3.26).

    Returns
    -------
    (q11, q12, q22, det) : tuple of float, or None off the domain.
    """
    prior_cov = np.asarray(prior_cov)
    ps = np.asarray(ps)
    if prior_cov.ndim != 2 or prior_cov.shape[0] < 2 or prior_cov.shape[1] < 2:
        return None
    if ps.ndim != 2 or ps.shape[1] != 2 or len(ps) != len(info_d) or len(ps) != len(info_theta):
        return None
    (p11, p12), (p21, p22) = prior_cov[0, :2].tolist(), prior_cov[1, :2].tolist()
    p12 = 0.5 * (p12 + p21)
    det0 = p11 * p22 - p12 * p12
    if not (p11 > 0.0 and p22 > 0.0 and det0 > 0.0 and math.isfinite(det0)):
        return None
    s11, s12, s22 = p22 / det0, -p12 / det0, p11 / det0
    for j, (x, y) in enumerate(ps.tolist()):
        if j == skip:
            continue
        d = x * x + y * y
        if not (d > 0.0 and math.isfinite(d)):
            return None
        w = info_theta[j] / d
        e = (info_d[j] - w) / d
        s11 += e * x * x + w
        s22 += e * y * y + w
        s12 += e * x * y
    det = s11 * s22 - s12 * s12
    if not (s11 > 0.0 and det > 0.0 and math.isfinite(det)):
        return None
    return s22, -s12, s11, det  # adj(Y): P = adj(Y) / det


def objective_scalar(
    prior_cov: npt.ArrayLike,
    ps: npt.ArrayLike,
    info_d: Sequence[float],
    info_theta: Sequence[float],
) -> float | None:
    """tr(P_{k+1|k+1,11}) of Eq. (3.26), (q11 + q22) / det of :func:`conditional_prior_adj`
    with no robot skipped; None off the domain."""
    adj = conditional_prior_adj(prior_cov, ps, info_d, info_theta, -1)
    if adj is None:
        return None
    q11, _, q22, det = adj
    return (q11 + q22) / det


def best_response_scalar(
    prior_cov: npt.ArrayLike,
    ps: npt.ArrayLike,
    c: Sequence[float] | npt.NDArray[np.float64],
    t: int,
    r: float,
    rho: float,
    info_d: Sequence[float],
    info_theta: Sequence[float],
) -> npt.NDArray[np.float64] | None:
    """Robot t's turn of the ring: Eq. (3.81) (Algorithm 1) on its prior P_t of Eq. (3.82).

    Parameters
    ----------
    prior_cov : (n, n) ndarray
        P_{k+1|k}.
    ps : (m, 2) ndarray
        Every ring robot's latest proposal (robot t's own is skipped).
    c : (2,) array_like
        c_t = p_S_t(k) - p_T(k+1|k), m.
    t : int
        Whose turn (index into ``ps``).
    r, rho : float
        Step radius v_max dt and closest approach, m.
    info_d, info_theta : sequence of float, length m

    Returns
    -------
    (2,) ndarray, or None off the domain.
    """
    if not 0 <= t < len(info_d):
        return None
    adj = conditional_prior_adj(prior_cov, ps, info_d, info_theta, t)
    c1, c2 = float(c[0]), float(c[1])
    if adj is None or not (math.isfinite(c1) and math.isfinite(c2)):
        return None
    q11, q12, q22, det = adj
    x, y, _, _, _ = solve_single(
        q11 / det, q12 / det, q22 / det, c1, c2, float(r), float(rho), info_d[t], info_theta[t]
    )
    return np.array([x, y])
