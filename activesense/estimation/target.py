"""Target motion models: the linear Gauss-Markov model of Eqs. (3.1)-(3.4) and Eq. (3.83)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm


def discretize(
    F: npt.ArrayLike, G: npt.ArrayLike, Qc: npt.ArrayLike, dt: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Exact discretization of dx/dt = F x + G w, E[w(t) w(t')^T] = Qc delta(t - t').

    Van Loan's method: one matrix exponential of the block matrix [[-F, G Qc G^T], [0, F^T]]
    dt gives Phi = exp(F dt) and Q = int_0^dt exp(F s) G Qc G^T exp(F^T s) ds.

    Parameters
    ----------
    F : (n, n) ndarray
        Continuous-time system matrix (n = 2N for a target of order N, Eq. (3.1)).
    G : (n, p) ndarray
        Noise input matrix.
    Qc : (p, p) ndarray
        Power spectral density of the white noise w (symmetric positive semi-definite).
    dt : float
        Time step [s], positive.

    Returns
    -------
    Phi : (n, n) ndarray
        State transition matrix Phi_k of Eq. (3.2).
    Q : (n, n) ndarray
        Discrete process-noise covariance Q_k of Eq. (3.2) (exactly symmetric).

    References
    ----------
    Chapter 3, Eqs. (3.2) and (3.83); C. F. Van Loan, "Computing integrals involving the
    matrix exponential", IEEE TAC 23(3), 1978.
    """
    F = np.asarray(F, dtype=float)
    G = np.asarray(G, dtype=float)
    Qc = np.asarray(Qc, dtype=float)
    if F.ndim != 2 or F.shape[0] != F.shape[1]:
        raise ValueError(f"F must be square (n, n), got shape {F.shape}")
    n = F.shape[0]
    if G.ndim != 2 or G.shape[0] != n:
        raise ValueError(f"G must be ({n}, p), got shape {G.shape}")
    p = G.shape[1]
    if Qc.shape != (p, p):
        raise ValueError(f"Qc must be ({p}, {p}), got shape {Qc.shape}")
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be positive and finite, got {dt!r}")
    for name, arr in (("F", F), ("G", G), ("Qc", Qc)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got {arr!r}")
    B = np.zeros((2 * n, 2 * n))
    B[:n, :n] = -F
    B[:n, n:] = G @ Qc @ G.T
    B[n:, n:] = F.T
    E = expm(B * dt)
    Phi = E[n:, n:].T
    Q = Phi @ E[:n, n:]
    return Phi, 0.5 * (Q + Q.T)


def nth_order_model(
    order: int, dt: float, q: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Continuous white-noise model of order N: the N-th derivative of position is white noise.

    Parameters
    ----------
    order : int
        N >= 1; the state has dimension 2N, [p, p', ..., p^(N-1)] as Eq. (3.1) orders it.
        N = 2 is the zero-acceleration (constant-velocity) model of Eq. (3.83).
    dt : float
        Time step [s].
    q : float
        Noise intensity, E[w w^T] = q I_2 delta (units [m^2 / s^(2N-1)]).

    Returns
    -------
    Phi, Q : (2N, 2N) ndarray
        The exact discretization (see :func:`discretize`).

    References
    ----------
    Chapter 3, Eqs. (3.1)-(3.2), (3.83).
    """
    if int(order) != order or order < 1:
        raise ValueError(f"order must be an integer >= 1, got {order!r}")
    if not np.isfinite(q) or q < 0:
        raise ValueError(f"q must be non-negative and finite, got {q!r}")
    order = int(order)
    n = 2 * order
    F = np.zeros((n, n))
    for j in range(order - 1):
        F[2 * j : 2 * j + 2, 2 * j + 2 : 2 * j + 4] = np.eye(2)
    G = np.zeros((n, 2))
    G[n - 2 :, :] = np.eye(2)
    return discretize(F, G, q * np.eye(2), dt)


def cv_model(dt: float, q: float) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The zero-acceleration (constant-velocity) model of Eq. (3.83), discretized exactly.

    State [px, py, vx, vy] (position first). Closed form:
    Phi = [[I, dt I], [0, I]], Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]].

    Parameters
    ----------
    dt : float
        Time step [s], positive.
    q : float
        Noise intensity of w(t), E[w(t) w(t')^T] = q I_2 delta(t - t') [m^2/s^3].

    Returns
    -------
    Phi : (4, 4) ndarray
    Q : (4, 4) ndarray

    References
    ----------
    Chapter 3, Eq. (3.83) and Section 3.7.1 (q = 1, dt = 0.1 s in the simulations).
    """
    return nth_order_model(2, dt, q)
