"""Multi-step-ahead single-sensor active target tracking, distance-only (Chapter 4).

A sensor that measures its distance to a target plans its positions p_S(1..K) over the next K
steps so as to minimise the trace of the target's predicted posterior position covariance at
step K (problem Pi_10, Eq. 4.15), subject to a maximum travel r per step and a minimum distance
rho to the predicted target (Eqs. 4.13-4.14)::

    f(p_1..p_K) = tr( W_K^T (A + sum_k sigma_bar_k^-2 W_k u_k u_k^T W_k^T)^-1 W_K ),

with u_k = p_k / ||p_k||, p_k = p_S(k) - p_hat_T(k) (Eq. 4.3), A the banded information matrix
of the prior and the motion model (Eq. 4.8) and sigma_bar_k^2 the inflated measurement variance
of Eq. (4.12). The planner is the Gauss-Seidel relaxation (GSR, Algorithm 4): each step k is
solved in closed form (Algorithm 3, Eqs. 4.28-4.38) with B_-k from a banded Cholesky solve
(Eq. 4.42), so that one sweep costs O(K^2) time and O(K) memory.

Also here, as the baselines of Section 4.5: :func:`grid_search` (GBES, exhaustive search over
a polar grid of moves, K <= 3 in practice) and :func:`one_step` (OSA: Chapter 3's exact
one-step solver applied every step).

References
----------
Dissertation (shared/seed/), Chapter 4: Sections 4.3-4.5, Eqs. (4.1)-(4.43), Algorithms 3-4.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.linalg import lapack

from activesense.estimation.angles import wrap_scalar

__all__ = [
    "PlanReport",
    "grid_search",
    "inflated_variances",
    "min_distances",
    "objective",
    "one_step",
    "plan",
    "plan_report",
    "predict_horizon",
    "shift_plan",
    "single_step",
]

#: Largest number of leaves :func:`grid_search` accepts (memory guard, about 0.6 GB at N = 2).
GRID_MAX_LEAVES = 5_000_000


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------


def _finite(
    name: str, value: npt.ArrayLike, shape: tuple[int | None, ...] | None = None
) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if shape is not None:
        ok = a.ndim == len(shape) and all(
            s is None or s == d for s, d in zip(shape, a.shape, strict=True)
        )
        if not ok:
            want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
            raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a!r}")
    return a


def _positive(name: str, value: float, strict: bool = True) -> float:
    v = float(value)
    if not math.isfinite(v) or (v <= 0 if strict else v < 0):
        raise ValueError(f"{name} must be {'>' if strict else '>='} 0 and finite, got {value!r}")
    return v


def _model_sequence(name: str, M: npt.ArrayLike, K: int, n: int) -> np.ndarray:
    """Phi or Q as a (K, n, n) sequence: a constant (n, n) matrix is repeated K times."""
    a = np.asarray(M, dtype=float)
    if a.shape == (n, n):
        return np.broadcast_to(a, (K, n, n))
    if a.shape != (K, n, n):
        raise ValueError(f"{name} must have shape ({n}, {n}) or ({K}, {n}, {n}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def _prior(x0: npt.ArrayLike, P0: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    x0 = _finite("x0", x0, (None,))
    n = x0.shape[0]
    if n < 2 or n % 2:
        raise ValueError(f"x0 must have an even length 2N >= 2 ([position, ...]), got {n}")
    P0 = _finite("P0", P0, (n, n))
    if not np.allclose(P0, P0.T, rtol=1e-9, atol=1e-12):
        raise ValueError("P0 must be symmetric")
    return x0, P0


# --------------------------------------------------------------------------------------------
# prediction, inflation and the banded Hessian
# --------------------------------------------------------------------------------------------


def predict_horizon(
    x0: npt.ArrayLike, P0: npt.ArrayLike, Phi: npt.ArrayLike, Q: npt.ArrayLike, K: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Predicted target states and prior covariances over the horizon, Eqs. (4.1)-(4.2).

    Parameters
    ----------
    x0 : (2N,) ndarray
        x_hat_T(0), the current target estimate ([px, py, ...]).
    P0 : (2N, 2N) ndarray
        Its covariance.
    Phi, Q : (2N, 2N) or (K, 2N, 2N) ndarray
        State transition Phi_k and process-noise covariance Q_k, k = 0..K-1.
    K : int
        Horizon length, >= 1.

    Returns
    -------
    x_pred : (K + 1, 2N) ndarray
        x_hat_T(k|0), k = 0..K (row 0 is x0).
    P_pred : (K + 1, 2N, 2N) ndarray
        P_k^- = P_{k|0}, k = 0..K (row 0 is P0).

    References
    ----------
    Dissertation, Chapter 4, Section 4.3.1, Eqs. (4.1)-(4.2).
    """
    K = _horizon(K)
    x0, P0 = _prior(x0, P0)
    n = x0.shape[0]
    Phis = _model_sequence("Phi", Phi, K, n)
    Qs = _model_sequence("Q", Q, K, n)
    x_pred = np.empty((K + 1, n))
    P_pred = np.empty((K + 1, n, n))
    x_pred[0], P_pred[0] = x0, P0
    for k in range(K):
        x_pred[k + 1] = Phis[k] @ x_pred[k]
        P = Phis[k] @ P_pred[k] @ Phis[k].T + Qs[k]
        P_pred[k + 1] = 0.5 * (P + P.T)
    return x_pred, P_pred


def inflated_variances(
    P_pred: npt.ArrayLike, sigma: float, inflate: bool = True
) -> npt.NDArray[np.float64]:
    """Measurement variances sigma_bar_k^2 of the future distance measurements, Eq. (4.12).

    Parameters
    ----------
    P_pred : (K + 1, 2N, 2N) ndarray
        Predicted prior covariances from :func:`predict_horizon` (row 0 is not used).
    sigma : float
        Distance-noise standard deviation sigma_k (m), the same at every step.
    inflate : bool
        If true, sigma_bar_k^2 = sigma^2 + lambda_max(P_k^-(1:2, 1:2)) (Eq. 4.12); if false,
        sigma_bar_k^2 = sigma^2 (Eq. 4.10, as for Figures 4.3-4.4).

    Returns
    -------
    (K,) ndarray
        sigma_bar_k^2, k = 1..K (m^2).

    References
    ----------
    Dissertation, Chapter 4, Section 4.3.3, Eqs. (4.10)-(4.12).
    """
    sigma = _positive("sigma", sigma)
    P_pred = np.asarray(P_pred, dtype=float)
    K = P_pred.shape[0] - 1
    s2 = np.full(K, sigma * sigma)
    if inflate:
        s2 = s2 + np.linalg.eigvalsh(P_pred[1:, :2, :2])[:, -1]
    return s2


def min_distances(
    P_pred: npt.ArrayLike, rho: float, rho_sigmas: float = 0.0
) -> npt.NDArray[np.float64]:
    """Minimum distances rho_k to the predicted target, Eq. (4.14) with an uncertainty margin.

    rho_k = rho + rho_sigmas * sqrt(lambda_max(P_k^-(1:2, 1:2))), k = 1..K.

    Parameters
    ----------
    P_pred : (K + 1, 2N, 2N) ndarray
        Predicted prior covariances from :func:`predict_horizon` (row 0 is not used).
    rho : float
        The dissertation's minimum distance rho_k (m), > 0.
    rho_sigmas : float
        Margin in standard deviations of the predicted position along its worst axis, >= 0;
        0 is Eq. (4.14) as written.

    Returns
    -------
    (K,) ndarray
        rho_k, k = 1..K (m).

    Notes
    -----
    A deviation from Eq. (4.14), which measures rho from the predicted estimate p_hat_T(k):
    the collision-avoidance constraint is about the true target, and the estimate is off by up
    to ``rho_sigmas`` standard deviations of lambda_max(P_k^-) (the same eigenvalue the
    inflation of Eq. (4.12) adds), so the margin keeps ||p_S(k) - p_T(k)|| >= rho with that
    confidence. Without it the planners (which place the sensor on the constraint, Section
    4.4.1) sit within 0-0.3 m of the true target for tens of steps, where the distance's
    Jacobian (Eq. 4.4) is meaningless, and the EKF diverges. The objective of Eq. (4.15) does
    not depend on the distance (only on the direction u_k), so the margin costs the planner
    nothing but feasible directions.

    References
    ----------
    Dissertation, Chapter 4, Eqs. (4.12), (4.14) and (4.17).
    """
    rho = _positive("rho", rho)
    rho_sigmas = _positive("rho_sigmas", rho_sigmas, strict=False)
    P_pred = np.asarray(P_pred, dtype=float)
    if rho_sigmas == 0.0:
        return np.full(P_pred.shape[0] - 1, rho)
    lam = np.linalg.eigvalsh(P_pred[1:, :2, :2])[:, -1]
    return rho + rho_sigmas * np.sqrt(np.maximum(lam, 0.0))


def _horizon(K: int) -> int:
    if isinstance(K, bool) or int(K) != K or int(K) < 1:
        raise ValueError(f"K must be an integer >= 1, got {K!r}")
    return int(K)


def _qinv(Qs: np.ndarray) -> np.ndarray:
    try:
        L = np.linalg.cholesky(Qs)
    except np.linalg.LinAlgError as exc:
        raise ValueError(
            "Q must be positive definite at every step (the information form of Eq. 4.8 needs "
            "Q_k^-1)"
        ) from exc
    eye = np.broadcast_to(np.eye(Qs.shape[-1]), Qs.shape)
    Linv = np.linalg.solve(L, eye)
    return np.swapaxes(Linv, -1, -2) @ Linv


@dataclass(frozen=True)
class _Banded:
    """The information matrix A of Eq. (4.8) in LAPACK upper band storage, and its indices.

    ``ab[u + i - j, j] = A[i, j]`` for ``max(0, j - u) <= i <= j``; u = 2n - 1 is the upper
    bandwidth of a block-tridiagonal matrix with n x n blocks.
    """

    ab: np.ndarray  # (u + 1, n (K + 1))
    n: int
    K: int

    @property
    def u(self) -> int:
        return 2 * self.n - 1


def _banded_prior(P0: np.ndarray, Phis: np.ndarray, Qs: np.ndarray) -> _Banded:
    """A of Eq. (4.8): the information of the prior and of the K motion steps, banded."""
    K, n, _ = Phis.shape
    u = 2 * n - 1
    Qi = _qinv(Qs)  # (K, n, n)
    try:
        L0 = np.linalg.cholesky(P0)
    except np.linalg.LinAlgError as exc:
        raise ValueError("P0 must be positive definite") from exc
    L0i = np.linalg.solve(L0, np.eye(n))
    P0i = L0i.T @ L0i
    PtQP = np.swapaxes(Phis, -1, -2) @ Qi @ Phis  # Phi_k^T Q_k^-1 Phi_k
    diag = np.zeros((K + 1, n, n))
    diag[0] = P0i
    diag[:K] += PtQP
    diag[1:] += Qi
    upper = -np.swapaxes(Phis, -1, -2) @ Qi  # A_{k,k+1} = -Phi_k^T Q_k^-1
    ab = np.zeros((u + 1, n * (K + 1)))
    base = n * np.arange(K + 1)
    for a in range(n):
        for b in range(a, n):
            ab[u + a - b, base + b] = 0.5 * (diag[:, a, b] + diag[:, b, a])
        for b in range(n):
            ab[u + a - b - n, base[1:] + b] = upper[:, a, b]
    return _Banded(ab=ab, n=n, K=K)


def _directions(rel: np.ndarray) -> np.ndarray:
    """Unit vectors u_k = p_k / ||p_k|| of (K, 2) relative positions; ValueError on zeros."""
    norm = np.linalg.norm(rel, axis=1)
    bad = np.flatnonzero(norm <= 1e-12 * (1.0 + np.abs(rel).max()))
    if bad.size:
        raise ValueError(
            f"sensor on the predicted target at step(s) {(bad + 1).tolist()}: the distance "
            "measurement has no direction there"
        )
    return rel / norm[:, None]


def _with_info(band: _Banded, infos: np.ndarray, skip: int | None = None) -> np.ndarray:
    """A + sum_k info_k (Eq. 4.7), info_k = [xx, xy, yy] of step k+1; ``skip`` leaves one out.

    Built from A each time (rather than adding and subtracting in place) so that no rounding
    accumulates over the sweeps.
    """
    ab = band.ab.copy()
    n, u = band.n, 2 * band.n - 1
    ab[u, n::n] += infos[:, 0]
    ab[u, n + 1 :: n] += infos[:, 2]
    ab[u - 1, n + 1 :: n] += infos[:, 1]
    if skip is not None:  # put back A's own entries rather than subtract (no cancellation)
        i = n * (skip + 1)
        ab[u, i], ab[u, i + 1], ab[u - 1, i + 1] = (
            band.ab[u, i],
            band.ab[u, i + 1],
            band.ab[u - 1, i + 1],
        )
    return ab


def _infos(dirs: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """sigma_bar_k^-2 u_k u_k^T as rows [xx, xy, yy], shape (K, 3)."""
    return (
        np.column_stack([dirs[:, 0] * dirs[:, 0], dirs[:, 0] * dirs[:, 1], dirs[:, 1] * dirs[:, 1]])
        / s2[:, None]
    )


def _rhs(band: _Banded, k: int | None) -> np.ndarray:
    """Right-hand sides [W_k, W_K] (or only W_K when k is None) of Eq. (4.42)."""
    size = band.n * (band.K + 1)
    m = 2 if k is None else 4
    rhs = np.zeros((size, m))
    iK = band.n * band.K
    rhs[iK, m - 2] = rhs[iK + 1, m - 1] = 1.0
    if k is not None:
        ik = band.n * k
        rhs[ik, 0] = rhs[ik + 1, 1] = 1.0
    return rhs


def _solve_banded(ab: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    c, info = lapack.dpbtrf(ab, lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"banded Cholesky failed (dpbtrf info={info})")
    x, info = lapack.dpbtrs(c, rhs, lower=0)
    if info != 0:  # pragma: no cover - only on invalid arguments
        raise np.linalg.LinAlgError(f"banded solve failed (dpbtrs info={info})")
    return x


def _dense_from_band(ab: np.ndarray) -> np.ndarray:
    """The full symmetric matrix of an upper band storage (for the dense solver)."""
    u1, size = ab.shape
    u = u1 - 1
    H = np.zeros((size, size))
    for d in range(u + 1):
        vals = ab[u - d, d:]
        idx = np.arange(size - d)
        H[idx, idx + d] = vals
        H[idx + d, idx] = vals
    return H


def _solve_dense(ab: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """The same solve with the full matrix (LAPACK dpotrf/dpotrs): the benchmark's baseline."""
    c, info = lapack.dpotrf(_dense_from_band(ab), lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"dense Cholesky failed (dpotrf info={info})")
    x, info = lapack.dpotrs(c, rhs, lower=0)
    if info != 0:  # pragma: no cover - only on invalid arguments
        raise np.linalg.LinAlgError(f"dense solve failed (dpotrs info={info})")
    return x


_SOLVERS = {"banded": _solve_banded, "dense": _solve_dense}


def objective(
    x0: npt.ArrayLike,
    P0: npt.ArrayLike,
    Phi: npt.ArrayLike,
    Q: npt.ArrayLike,
    sensor_positions: npt.ArrayLike,
    sigma: float,
    inflate: bool = True,
) -> float:
    """Trace of the predicted posterior position covariance at step K, Eq. (4.15).

    The position block of the inverse of the Hessian H = A + sum_k sigma_bar_k^-2 W_k u_k u_k^T
    W_k^T (Eqs. 4.7-4.8), by a banded Cholesky factorisation (O(K) time and memory).

    Parameters
    ----------
    x0 : (2N,) ndarray
        Current target estimate x_hat_T(0) ([px, py, ...], m and m/s).
    P0 : (2N, 2N) ndarray
        Its covariance (positive definite).
    Phi, Q : (2N, 2N) or (K, 2N, 2N) ndarray
        Motion model Phi_k and process-noise covariance Q_k (positive definite), k = 0..K-1.
    sensor_positions : (K, 2) ndarray
        Absolute sensor positions p_S(1..K) (m).
    sigma : float
        Distance-noise standard deviation (m).
    inflate : bool
        Use the inflated variances of Eq. (4.12) (default) or sigma^2 (Eq. 4.10).

    Returns
    -------
    float
        tr(P_K^+(1:2, 1:2)) (m^2).

    References
    ----------
    Dissertation, Chapter 4, Eqs. (4.3)-(4.9), (4.12) and (4.15).
    """
    ps = _finite("sensor_positions", sensor_positions, (None, 2))
    K = ps.shape[0]
    if K < 1:
        raise ValueError("sensor_positions must hold at least one step, got shape (0, 2)")
    return _objective(x0, P0, Phi, Q, ps, sigma, inflate, "banded")


def _objective(
    x0: npt.ArrayLike,
    P0: npt.ArrayLike,
    Phi: npt.ArrayLike,
    Q: npt.ArrayLike,
    ps: np.ndarray,
    sigma: float,
    inflate: bool,
    solver: str,
) -> float:
    K = ps.shape[0]
    x_pred, P_pred = predict_horizon(x0, P0, Phi, Q, K)
    s2 = inflated_variances(P_pred, sigma, inflate)
    n = x_pred.shape[1]
    # P_pred[0] is P0 validated (a float array, row 0 of predict_horizon), the same numbers
    band = _banded_prior(
        P_pred[0], _model_sequence("Phi", Phi, K, n), _model_sequence("Q", Q, K, n)
    )
    dirs = _directions(ps - x_pred[1:, :2])
    ab = _with_info(band, _infos(dirs, s2))
    X = _SOLVERS[solver](ab, _rhs(band, None))
    iK = n * K
    return float(X[iK, 0] + X[iK + 1, 1])


# --------------------------------------------------------------------------------------------
# the single-step problem (Algorithm 3)
# --------------------------------------------------------------------------------------------


def _top_generalized_eigvec(C: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Unit maximiser v of v^T C v / v^T D v (D positive definite), closed form in 2-D."""
    # D = L L^T; the quotient is w^T M w / w^T w with M = L^-1 C L^-T and v = L^-T w.
    l11 = math.sqrt(D[0, 0])
    l21 = D[1, 0] / l11
    l22 = math.sqrt(D[1, 1] - l21 * l21)
    # M = L^-1 C L^-T for a lower-triangular 2 x 2 L
    a, b, c = C[0, 0], 0.5 * (C[0, 1] + C[1, 0]), C[1, 1]
    m11 = a / (l11 * l11)
    m12 = (b - l21 * a / l11) / (l11 * l22)
    m22 = (c - 2.0 * l21 * b / l11 + l21 * l21 * a / (l11 * l11)) / (l22 * l22)
    # top eigenvector of [[m11, m12], [m12, m22]]
    half = 0.5 * (m11 - m22)
    lam = 0.5 * (m11 + m22) + math.hypot(half, m12)
    if abs(m12) > 1e-300 or abs(lam - m11) > 1e-300:
        w1, w2 = (m12, lam - m11) if abs(m11 - lam) < abs(m22 - lam) else (lam - m22, m12)
        if w1 == 0.0 and w2 == 0.0:
            w1, w2 = 1.0, 0.0
    else:
        w1, w2 = 1.0, 0.0
    # v = L^-T w
    v2 = w2 / l22
    v1 = (w1 - l21 * v2) / l11
    nv = math.hypot(v1, v2)
    return np.array([v1 / nv, v2 / nv])


def _quotient(C: np.ndarray, D: np.ndarray, phi: float) -> float:
    """v^T C v / v^T D v at v = [cos phi, sin phi] (C, D symmetric)."""
    c, s = math.cos(phi), math.sin(phi)
    num = C[0, 0] * c * c + 2.0 * C[0, 1] * c * s + C[1, 1] * s * s
    return float(num / (D[0, 0] * c * c + 2.0 * D[0, 1] * c * s + D[1, 1] * s * s))


def feasible_arc(
    cbar: Sequence[float] | npt.NDArray[np.float64], r: float, rho: float
) -> tuple[float, float]:
    """The polar angles reachable by ||p - cbar|| <= r, ||p|| >= rho: centre and half-width.

    Parameters
    ----------
    cbar : (2,) ndarray
        Centre of the maximum-speed disk, relative to the predicted target (m).
    r : float
        Radius of that disk (m), > 0.
    rho : float
        Minimum distance to the predicted target (m), > 0.

    Returns
    -------
    phi_c : float
        Polar angle of cbar (rad); 0 when cbar = 0.
    half_width : float
        omega of Eqs. (4.32)-(4.33) (Cases I, III), varpi of Eqs. (4.34)-(4.35) (Case II), pi
        when every direction is feasible (the disk holds the whole circle ||p|| = rho, which
        the dissertation's cases leave out), or -1 when the set is empty (Case IV).

    References
    ----------
    Dissertation, Chapter 4, Section 4.4.1, Eqs. (4.32)-(4.35); Chapter 3, Figure 3.6.
    """
    cx, cy = float(cbar[0]), float(cbar[1])
    c = math.hypot(cx, cy)
    phi_c = math.atan2(cy, cx) if c > 0 else 0.0
    if c + r <= rho:  # Case IV: empty
        return phi_c, -1.0
    if c <= r:  # the disk holds the predicted target
        if rho <= r - c:
            return phi_c, math.pi
    elif rho * rho <= c * c - r * r:  # Cases I and III: tangent points A, B
        return phi_c, math.asin(r / c)
    # Case II (or the disk-holds-the-target case): intersections E, F of the two circles
    cosw = (rho * rho + c * c - r * r) / (2.0 * rho * c)
    return phi_c, math.acos(min(1.0, max(-1.0, cosw)))


def single_step(
    C: npt.ArrayLike, D: npt.ArrayLike, cbar: npt.ArrayLike, r: float, rho: float
) -> npt.NDArray[np.float64]:
    """Global optimum of the single-step problem Pi_11 / Pi_12, Eqs. (4.28)-(4.38).

    Maximises the generalised Rayleigh quotient p^T C p / p^T D p over
    ||p - cbar|| <= r, ||p|| >= rho. The quotient depends only on the polar angle of p; the
    feasible angles form an interval around the angle of cbar (:func:`feasible_arc`, all four
    cases of Figure 3.6); the optimum is the unconstrained maximiser (the top generalised
    eigenvector, either sign) if it lies in the interval, else the better end (Eq. 4.38). The
    returned point is the feasible point closest to the origin on that ray.

    Parameters
    ----------
    C : (2, 2) ndarray
        C_-k of Eq. (4.26), symmetric positive semi-definite.
    D : (2, 2) ndarray
        D_-k of Eq. (4.27), symmetric positive definite.
    cbar : (2,) ndarray
        c_bar_{k-1}: the previous sensor position relative to the predicted target at k (m).
    r : float
        Largest distance the sensor can travel in one step, r_{k-1} (m), > 0.
    rho : float
        Minimum distance to the predicted target, rho_k (m), > 0.

    Returns
    -------
    (2,) ndarray
        p_k^*, relative to the predicted target (m). When the feasible set is empty (Case IV,
        ||cbar|| + r <= rho) this is D' = cbar / ||cbar|| (||cbar|| + r), the reachable point
        farthest from the target (the dissertation's rule); if moreover cbar = 0 it is the
        point at distance r in the direction of the top eigenvector.

    References
    ----------
    Dissertation, Chapter 4, Section 4.4.1, Eqs. (4.28)-(4.38), Algorithm 3; Chapter 3,
    Section 3.5.4 (Case IV).
    """
    C = _finite("C", C, (2, 2))
    D = _finite("D", D, (2, 2))
    cbar = _finite("cbar", cbar, (2,))
    r = _positive("r", r)
    rho = _positive("rho", rho)
    if D[0, 0] <= 0 or D[0, 0] * D[1, 1] - D[0, 1] * D[1, 0] <= 0:
        raise ValueError(f"D must be symmetric positive definite, got {D.tolist()}")
    return _single_step(C, D, cbar, r, rho)


def _single_step(
    C: np.ndarray,
    D: np.ndarray,
    cbar: Sequence[float] | np.ndarray,
    r: float,
    rho: float,
    toward: Sequence[float] | np.ndarray | None = None,
) -> np.ndarray:
    """:func:`single_step` without validation; ``toward`` picks the point on the ray."""
    cx, cy = float(cbar[0]), float(cbar[1])
    phi_c, w = feasible_arc((cx, cy), r, rho)
    c = math.hypot(cx, cy)
    if w < 0:  # Case IV
        if c > 0:
            return np.array([cx, cy]) * ((c + r) / c)
        return r * _top_generalized_eigvec(C, D)
    v = _top_generalized_eigvec(C, D)
    phi0 = math.atan2(v[1], v[0])
    best = None
    for phi in (phi0, phi0 + math.pi):
        d = abs(wrap_scalar(phi - phi_c))
        if d <= w and (best is None or d < best[0]):
            best = (d, phi)
    if best is not None:
        phi = best[1]
    else:
        lo, hi = phi_c - w, phi_c + w
        phi = lo if _quotient(C, D, lo) >= _quotient(C, D, hi) else hi
    ux, uy = math.cos(phi), math.sin(phi)
    b = ux * cx + uy * cy
    sq = math.sqrt(max(0.0, b * b - c * c + r * r))
    hi = b + sq
    lo = min(max(b - sq, rho), hi)  # the ray's feasible segment is [lo, hi]
    if toward is None:
        t = lo  # the point closest to the target (the dissertation's choice)
    else:  # the point closest to ``toward`` (same objective: it depends on the angle only)
        t = min(max(ux * float(toward[0]) + uy * float(toward[1]), lo), hi)
    return np.array([t * ux, t * uy])


# --------------------------------------------------------------------------------------------
# the multi-step planner (Algorithm 4)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlanReport:
    """What :func:`plan_report` found, with how it got there.

    Attributes
    ----------
    positions : (K, 2) ndarray
        Planned absolute sensor positions p_S(1..K) (m).
    objectives : tuple of float
        Eq. (4.15) at the initial guess (index 0) and after each sweep that was run (m^2);
        the accepted ones never increase.
    sweeps : int
        Number of sweeps accepted.
    converged : bool
        True if the last accepted sweep changed the objective by less than ``rtol``.
    rejected_sweep : bool
        True if a sweep ended with a larger objective than the previous one (the coupling
        of the speed constraints through the trajectory can do that, since Pi_13 holds only
        the constraint to the previous step); that sweep was discarded and the planner
        stopped. A documented fallback, reported here.
    infeasible_steps : tuple of int
        Steps k (1-based) whose feasible set was empty (Case IV) in the returned plan; there
        the sensor goes to D', the reachable point farthest from the predicted target.
    start : int
        Which initial guess the plan came from (0: the given ``init``, or Algorithm 4's
        p_k = c_bar_0; i >= 1: c_bar_0 turned by 2 pi i / starts).
    sweeps_run : int
        Sweeps run over all starts, rejected ones included (the work done: each costs K
        banded factorisations).
    min_distances : tuple of float
        rho_k, k = 1..K, the minimum distances the plan was held to (:func:`min_distances`;
        all rho when ``rho_sigmas`` = 0).
    """

    positions: np.ndarray
    objectives: tuple[float, ...]
    sweeps: int
    converged: bool
    rejected_sweep: bool
    infeasible_steps: tuple[int, ...]
    start: int = 0
    sweeps_run: int = 0
    min_distances: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2:
            raise ValueError(f"positions must have shape (K, 2), got {pos.shape}")
        if self.sweeps < 0:
            raise ValueError(f"sweeps must be >= 0, got {self.sweeps}")


def plan(
    x0: npt.ArrayLike,
    P0: npt.ArrayLike,
    Phi: npt.ArrayLike,
    Q: npt.ArrayLike,
    sensor_pos: npt.ArrayLike,
    K: int,
    r: float,
    rho: float,
    sigma: float,
    inflate: bool = True,
    max_sweeps: int = 4,
    rtol: float = 0.01,
    *,
    init: npt.ArrayLike | None = None,
    rho_sigmas: float = 0.0,
    starts: int = 1,
) -> npt.NDArray[np.float64]:
    """Sensor positions over the next K steps by Gauss-Seidel relaxation, Algorithm 4.

    Parameters
    ----------
    x0 : (2N,) ndarray
        Current target estimate x_hat_T(0) ([px, py, ...]).
    P0 : (2N, 2N) ndarray
        Its covariance.
    Phi, Q : (2N, 2N) or (K, 2N, 2N) ndarray
        Motion model and process-noise covariance (positive definite), k = 0..K-1.
    sensor_pos : (2,) ndarray
        Current sensor position p_S(0) (m).
    K : int
        Horizon length (>= 1).
    r : float
        Largest distance the sensor can travel in one step (m), > 0.
    rho : float
        Minimum distance to the predicted target (m), > 0.
    sigma : float
        Distance-noise standard deviation (m), > 0.
    inflate : bool
        Inflate the future measurement variances by Eq. (4.12) (default) or not (Eq. 4.10).
    max_sweeps : int
        Largest number of Gauss-Seidel sweeps (4 in the dissertation).
    rtol : float
        Stop when a sweep changes the objective by less than this fraction (1 %).
    init : (K, 2) ndarray, optional
        Initial guess of the absolute positions p_S(1..K) (m), e.g. the previous time step's
        plan shifted by one step (:func:`shift_plan`); default Algorithm 4's p_k = c_bar_0
        (the sensor keeps its current offset from the predicted target).
    rho_sigmas : float
        Margin of the minimum distance in predicted position standard deviations
        (:func:`min_distances`, a documented deviation from Eq. 4.14); 0 (default) is the
        dissertation's constraint.
    starts : int
        Number of initial guesses (>= 1). 1 (default) is Algorithm 4: one run from ``init``.
        More is the named variant "GSR-multistart": start i >= 1 is c_bar_0 turned by
        2 pi i / starts (same distance), and the plan with the smallest objective is kept.

    Returns
    -------
    (K, 2) ndarray
        Absolute sensor positions p_S(1..K) (m); every step is within r of the previous one.

    Notes
    -----
    Each step k of a sweep solves Pi_13 in closed form (:func:`single_step`) with C_-k, D_-k
    from B_-k = A_-k^-1 W_k (Eq. 4.42) by one banded Cholesky factorisation of A_-k (upper
    bandwidth 4N - 1, O(K)), so a sweep costs O(K^2) time and O(K) memory.

    One choice beyond the dissertation, documented in :func:`plan_report`: the point on the
    optimal ray is the one closest to the previous plan's next position (the objective
    depends only on the ray's angle; this keeps the next step's old position reachable).
    Gauss-Seidel is a local method: over random K = 2 set-ups 1-3 m from the target one start
    ended up to 27 % above the grid optimum, eight up to 2 % (``starts``); the extra starts
    are a named variant ("GSR-multistart"), not the dissertation's algorithm. In the closed
    loop of Section 4.5 (K = 8, q = 1e-6, docs/results.md) they gave 7.3 m RMS against 0.89 m
    from one start without a distance margin, and 0.32 m against 0.37 m (10 trials) with the
    3-sigma margin of :func:`min_distances`.
    :func:`plan_report` returns the same plan with the objective history and the fallbacks.

    References
    ----------
    Dissertation, Chapter 4, Section 4.4.2, Algorithm 4, Eqs. (4.39)-(4.43).
    """
    return plan_report(
        x0,
        P0,
        Phi,
        Q,
        sensor_pos,
        K,
        r,
        rho,
        sigma,
        inflate,
        max_sweeps,
        rtol,
        init=init,
        rho_sigmas=rho_sigmas,
        starts=starts,
    ).positions


def shift_plan(positions: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The warm start of the next time step: p_S(2..K) of this plan, then one more move.

    Parameters
    ----------
    positions : (K, 2) ndarray
        The plan p_S(1..K) of this time step (m); the sensor moves to p_S(1).

    Returns
    -------
    (K, 2) ndarray
        p_S(2), ..., p_S(K), p_S(K) + (p_S(K) - p_S(K-1)) (for K = 1: p_S(1) again) (m).

    Notes
    -----
    Receding-horizon use of Algorithm 4: each step's Gauss-Seidel relaxation starts from the
    previous solution rather than from scratch, so one start follows one local minimum over
    time; its last step repeats the plan's last move (the target moves at constant velocity).

    References
    ----------
    Dissertation, Chapter 4, Section 4.4.2, Algorithm 4.
    """
    ps = _finite("positions", positions, (None, 2))
    if ps.shape[0] < 1:
        raise ValueError("positions must hold at least one step, got shape (0, 2)")
    if ps.shape[0] == 1:
        return ps.copy()
    return np.vstack([ps[1:], 2.0 * ps[-1] - ps[-2]])


def plan_report(
    x0: npt.ArrayLike,
    P0: npt.ArrayLike,
    Phi: npt.ArrayLike,
    Q: npt.ArrayLike,
    sensor_pos: npt.ArrayLike,
    K: int,
    r: float,
    rho: float,
    sigma: float,
    inflate: bool = True,
    max_sweeps: int = 4,
    rtol: float = 0.01,
    *,
    solver: str = "banded",
    starts: int = 1,
    init: npt.ArrayLike | None = None,
    rho_sigmas: float = 0.0,
) -> PlanReport:
    """:func:`plan` with its objective history and fallbacks (see :class:`PlanReport`).

    Parameters
    ----------
    x0, P0, Phi, Q, sensor_pos, K, r, rho, sigma, inflate, max_sweeps, rtol
        As for :func:`plan`.
    solver : {"banded", "dense"}
        "dense" factorises the full (non-banded) A_-k instead, O(K^3) per step: the baseline
        of the benchmark; the plan is the same up to rounding.
    starts, init, rho_sigmas
        As for :func:`plan`.

    Returns
    -------
    PlanReport

    References
    ----------
    Dissertation, Chapter 4, Section 4.4.2, Algorithm 4.
    """
    K = _horizon(K)
    x0, P0 = _prior(x0, P0)
    sensor_pos = _finite("sensor_pos", sensor_pos, (2,))
    r = _positive("r", r)
    rho = _positive("rho", rho)
    sigma = _positive("sigma", sigma)
    if isinstance(max_sweeps, bool) or int(max_sweeps) != max_sweeps or max_sweeps < 1:
        raise ValueError(f"max_sweeps must be an integer >= 1, got {max_sweeps!r}")
    rtol = _positive("rtol", rtol, strict=False)
    if solver not in _SOLVERS:
        raise ValueError(f"solver must be one of {sorted(_SOLVERS)}, got {solver!r}")
    if isinstance(starts, bool) or int(starts) != starts or starts < 1:
        raise ValueError(f"starts must be an integer >= 1, got {starts!r}")
    guess = None if init is None else _finite("init", init, (K, 2))
    solve = _SOLVERS[solver]
    n = x0.shape[0]
    Phis = _model_sequence("Phi", Phi, K, n)
    Qs = _model_sequence("Q", Q, K, n)
    x_pred, P_pred = predict_horizon(x0, P0, Phis, Qs, K)
    pT = x_pred[:, :2]  # predicted target positions, k = 0..K
    s2 = inflated_variances(P_pred, sigma, inflate)
    rhos = min_distances(P_pred, rho, rho_sigmas)
    band = _banded_prior(P0, Phis, Qs)
    rhs = [_rhs(band, k) for k in range(1, K + 1)]

    ctx = _Context(band, rhs, pT, s2, sensor_pos, r, rhos, solve)
    # Algorithm 4's initial guess: p_k = c_bar_0 for every k (the current offset kept); the
    # extra starts keep the same distance at headings turned by 2 pi i / starts.
    c0 = sensor_pos - pT[1]
    d0 = math.hypot(c0[0], c0[1])
    if d0 <= 1e-12:
        c0, d0 = np.array([rhos[0], 0.0]), float(rhos[0])  # on the target: any direction
    phi0 = math.atan2(c0[1], c0[0])
    best: tuple | None = None
    total = 0
    for i in range(int(starts)):
        phi = phi0 + 2.0 * math.pi * i / int(starts)
        if i == 0:
            init_rel = np.tile(c0, (K, 1))
            if guess is not None:
                rel0 = guess - pT[1:]
                ok = np.hypot(rel0[:, 0], rel0[:, 1]) > 1e-9  # a direction to start from
                init_rel[ok] = rel0[ok]
        else:
            init_rel = np.tile([d0 * math.cos(phi), d0 * math.sin(phi)], (K, 1))
        run: list[Any]  # (rel, history, sweeps, converged, rejected) of this start
        *run, n_run = _gsr(ctx, init_rel, int(max_sweeps), rtol)
        total += n_run
        if best is None or run[1][run[2]] < best[1][best[2]]:
            best = (*run, i)
    if best is None:  # pragma: no cover - starts >= 1 runs at least one
        raise RuntimeError(f"no start was run (starts = {starts!r})")
    rel, history, sweeps, converged, rejected, chosen = best
    positions = rel + pT[1:]
    dist = np.hypot(rel[:, 0], rel[:, 1])
    infeasible = tuple(int(k) + 1 for k in np.flatnonzero(dist < rhos * (1 - 1e-9)))
    return PlanReport(
        positions=positions,
        objectives=tuple(history),
        sweeps=sweeps,
        converged=converged,
        rejected_sweep=rejected,
        infeasible_steps=infeasible,
        start=chosen,
        sweeps_run=total,
        min_distances=tuple(float(v) for v in rhos),
    )


@dataclass(frozen=True)
class _Context:
    """What every sweep of one plan shares (the banded A, right-hand sides, predictions)."""

    band: _Banded
    rhs: list
    pT: np.ndarray  # (K + 1, 2) predicted target positions
    s2: np.ndarray  # (K,) sigma_bar_k^2
    sensor_pos: np.ndarray
    r: float
    rho: np.ndarray  # (K,) rho_k
    solve: Callable[[np.ndarray, np.ndarray], np.ndarray]


def _gsr(
    ctx: _Context, rel: np.ndarray, max_sweeps: int, rtol: float
) -> tuple[np.ndarray, list[float], int, bool, bool, int]:
    """Gauss-Seidel sweeps of Algorithm 4 from the relative positions ``rel`` (K, 2).

    Returns (rel, history, sweeps, converged, rejected, run); history[0] is the objective of the
    initial guess, history[sweeps] that of the returned plan. The first sweep is always
    accepted (an initial guess need not be feasible).
    """
    band, pT, s2 = ctx.band, ctx.pT, ctx.s2
    n, K = band.n, band.K
    iK = n * K
    infos = _infos(_directions(rel), s2)
    X = ctx.solve(_with_info(band, infos), _rhs(band, None))
    history = [float(X[iK, 0] + X[iK + 1, 1])]
    best_rel, best_f = rel, math.inf
    sweeps, converged, rejected = 0, False, False
    eye = np.eye(2)
    for _ in range(max_sweeps):
        new = rel.copy()
        new_infos = infos.copy()
        f = history[-1]
        for k in range(1, K + 1):
            B = ctx.solve(_with_info(band, new_infos, skip=k - 1), ctx.rhs[k - 1])  # (4.42)
            ik = n * k
            Y = B[ik : ik + 2, :2]  # W_k^T B_-k
            Xk = B[iK : iK + 2, :2]  # W_K^T B_-k
            kappa = B[iK, 2] + B[iK + 1, 3]  # Eq. (4.25)
            Cm = Xk.T @ Xk  # Eq. (4.39)
            Dm = 0.5 * (Y + Y.T) + s2[k - 1] * eye  # Eq. (4.40)
            prev_abs = ctx.sensor_pos if k == 1 else new[k - 2] + pT[k - 1]
            cbar = prev_abs - pT[k]
            toward = new[k] + pT[k + 1] - pT[k] if k < K else None  # old p_S(k+1)
            p = _single_step(Cm, Dm, cbar, ctx.r, float(ctx.rho[k - 1]), toward)
            new[k - 1] = p
            phi = math.atan2(p[1], p[0])
            ux, uy = math.cos(phi), math.sin(phi)
            w = 1.0 / s2[k - 1]
            new_infos[k - 1] = (w * ux * ux, w * ux * uy, w * uy * uy)
            f = kappa - _quotient(Cm, Dm, phi)  # Eq. (4.24)
        history.append(float(f))
        if f > best_f * (1.0 + 1e-12):
            rejected = True
            break
        prev_f = history[-2]
        rel, infos = new, new_infos
        best_rel, best_f = new, f
        sweeps += 1
        if abs(prev_f - f) <= rtol * abs(prev_f):
            converged = True
            break
    run = len(history) - 1
    if rejected:
        history = history[: sweeps + 1]  # keep the history of the returned plan
    return best_rel, history, sweeps, converged, rejected, run


# --------------------------------------------------------------------------------------------
# baselines of Section 4.5
# --------------------------------------------------------------------------------------------


def grid_search(
    x0: npt.ArrayLike,
    P0: npt.ArrayLike,
    Phi: npt.ArrayLike,
    Q: npt.ArrayLike,
    sensor_pos: npt.ArrayLike,
    K: int,
    r: float,
    rho: float,
    sigma: float,
    inflate: bool = True,
    n_angles: int = 16,
    n_radii: int = 2,
    *,
    rho_sigmas: float = 0.0,
) -> npt.NDArray[np.float64]:
    """Grid-based exhaustive search (GBES) of Section 4.5 over the K steps.

    Each step moves the sensor by one of ``1 + n_angles * n_radii`` moves: stay, or
    r * j / n_radii (j = 1..n_radii) at n_angles headings. All (1 + n_angles n_radii)^K
    sequences are evaluated at once, by the covariance form of the same objective (the Kalman
    filter over the horizon, equal to Eq. 4.15: the posterior at K of the MAP problem), in a
    tree so that common prefixes are shared. Sequences that come closer than rho to a
    predicted target position are dropped; if none is left, the one that violates the
    distance constraint least (summed shortfall) is returned.

    Parameters
    ----------
    x0, P0, Phi, Q, sensor_pos, K, r, rho, sigma, inflate
        As for :func:`plan`.
    n_angles, n_radii : int
        Grid resolution of one step.
    rho_sigmas : float
        Margin of the minimum distance, as for :func:`plan` (:func:`min_distances`).

    Returns
    -------
    (K, 2) ndarray
        The best absolute sensor positions p_S(1..K) on the grid (m).

    References
    ----------
    Dissertation, Chapter 4, Section 4.5 (GBES).
    """
    K = _horizon(K)
    x0, P0 = _prior(x0, P0)
    sensor_pos = _finite("sensor_pos", sensor_pos, (2,))
    r, rho, sigma = _positive("r", r), _positive("rho", rho), _positive("sigma", sigma)
    for name, v in (("n_angles", n_angles), ("n_radii", n_radii)):
        if isinstance(v, bool) or int(v) != v or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    m = 1 + int(n_angles) * int(n_radii)
    if m**K > GRID_MAX_LEAVES:
        raise ValueError(
            f"grid_search would evaluate {m}^{K} = {m**K} sequences (> {GRID_MAX_LEAVES}); "
            "lower K, n_angles or n_radii"
        )
    n = x0.shape[0]
    Phis = _model_sequence("Phi", Phi, K, n)
    Qs = _model_sequence("Q", Q, K, n)
    x_pred, P_pred = predict_horizon(x0, P0, Phis, Qs, K)
    s2 = inflated_variances(P_pred, sigma, inflate)
    rhos = min_distances(P_pred, rho, rho_sigmas)
    th = 2.0 * np.pi * np.arange(int(n_angles)) / int(n_angles)
    rad = r * np.arange(1, int(n_radii) + 1) / int(n_radii)
    moves = np.vstack(
        [
            np.zeros((1, 2)),
            (rad[:, None, None] * np.stack([np.cos(th), np.sin(th)], 1)).reshape(-1, 2),
        ]
    )
    pos = sensor_pos[None, :]  # (M, 2) current positions of the branches
    P = P_pred[0][None]  # (M, n, n) posterior of the branches at the previous step
    short = np.zeros(1)  # summed shortfall below rho
    for k in range(1, K + 1):
        pos = (pos[:, None, :] + moves[None, :, :]).reshape(-1, 2)
        short = np.repeat(short, m)
        # predict once per parent, then branch (the m children share the prediction)
        P = np.repeat(Phis[k - 1] @ P @ Phis[k - 1].T + Qs[k - 1], m, axis=0)
        rel = pos - x_pred[k, :2]
        dist = np.hypot(rel[:, 0], rel[:, 1])
        short = short + np.maximum(0.0, rhos[k - 1] - dist)
        u = rel / np.maximum(dist, 1e-300)[:, None]
        if k < K:
            Ph = np.einsum("mij,mj->mi", P[:, :, :2], u)  # P h, h = W_p u
            S = np.einsum("mi,mi->m", Ph[:, :2], u) + s2[k - 1]
            P = P - Ph[:, :, None] * Ph[:, None, :] / S[:, None, None]
        else:  # the leaves: only tr P(1:2, 1:2) after the update is needed
            Pu = np.einsum("mij,mj->mi", P[:, :2, :2], u)
            S = np.einsum("mi,mi->m", Pu, u) + s2[k - 1]
            cost = P[:, 0, 0] + P[:, 1, 1] - np.einsum("mi,mi->m", Pu, Pu) / S
    ok = short <= 0.0
    best = int(np.argmin(np.where(ok, cost, np.inf))) if ok.any() else int(np.argmin(short))
    idx = np.unravel_index(best, (m,) * K)
    out = np.empty((K, 2))
    cur = sensor_pos.copy()
    for k in range(K):
        cur = cur + moves[idx[k]]
        out[k] = cur
    return out


def one_step(
    x0: npt.ArrayLike,
    P0: npt.ArrayLike,
    Phi: npt.ArrayLike,
    Q: npt.ArrayLike,
    sensor_pos: npt.ArrayLike,
    r: float,
    rho: float,
    sigma: float,
    *,
    rho_sigmas: float = 0.0,
) -> npt.NDArray[np.float64]:
    """One-step-ahead strategy (OSA) of Section 4.5: Chapter 3's exact solver, distance-only.

    Parameters
    ----------
    x0, P0 : (2N,), (2N, 2N) ndarray
        Current target estimate and covariance.
    Phi, Q : (2N, 2N) ndarray
        Motion model and process noise of the next step.
    sensor_pos : (2,) ndarray
        Current sensor position (m).
    r, rho, sigma : float
        As for :func:`plan`.
    rho_sigmas : float
        Margin of the minimum distance, as for :func:`plan` (:func:`min_distances`).

    Returns
    -------
    (2,) ndarray
        The next absolute sensor position p_S(1) (m).

    References
    ----------
    Dissertation, Chapter 4, Section 4.5 (OSA); Chapter 3, Section 3.5, Algorithm 1.
    """
    from activesense.tracking import Sensor, optimal_single  # Chapter 3 (kept lazy: no cycle)

    x_pred, P_pred = predict_horizon(x0, P0, Phi, Q, 1)
    sensor_pos = _finite("sensor_pos", sensor_pos, (2,))
    c = sensor_pos - x_pred[1, :2]
    rho1 = float(min_distances(P_pred, rho, rho_sigmas)[0])
    p = optimal_single(P_pred[1, :2, :2], c, float(r), rho1, Sensor(sigma_d=float(sigma)))
    return np.asarray(p, dtype=float) + x_pred[1, :2]
