"""Target motion models: the linear Gauss-Markov model of Eqs. (3.1)-(3.4) and Eq. (3.83).

The constant-velocity model of Eq. (3.83) (:func:`cv_model`) is the dissertation's; its
velocity is a random walk, unbounded in time. :func:`ou_model` is Eq. (3.83) with a mean-
reverting velocity (Ornstein-Uhlenbeck), whose speed stays bounded in distribution: the model of
a target that robots with a speed limit can follow for as long as a session runs.
"""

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


def ou_model(
    dt: float, q: float, tau: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Ornstein-Uhlenbeck velocity model, discretized exactly in closed form.

    Eq. (3.83) with a mean-reverting velocity: per axis dp = v dt, dv = -v / tau dt + sqrt(q)
    dW, i.e. F = [[0, I], [0, -I / tau]], G = [0; I], E[w w^T] = q I_2 delta. With
    a = 1 / tau and e = exp(-a dt),

    Phi = [[I, (1 - e) / a I], [0, e I]],
    Q_vv = q (1 - e^2) / (2 a),
    Q_pv = q (1 - e)^2 / (2 a^2),
    Q_pp = q / a^2 (dt - 2 (1 - e) / a + (1 - e^2) / (2 a)),

    each block times I_2. The velocity is stationary with variance sigma_v^2 = q tau / 2 per
    axis (the speed is Rayleigh-distributed with that sigma_v); as tau -> inf the model tends to
    :func:`cv_model` with the same q.

    Parameters
    ----------
    dt : float
        Time step [s], positive.
    q : float
        Noise intensity of w(t) [m^2/s^3], non-negative.
    tau : float
        Velocity correlation time [s], positive.

    Returns
    -------
    Phi : (4, 4) ndarray
        State transition of Eq. (3.2), state [px, py, vx, vy].
    Q : (4, 4) ndarray
        Process-noise covariance of Eq. (3.2) (symmetric).

    References
    ----------
    Chapter 3, Eqs. (3.2) and (3.83) (Phi_k "an arbitrary, but known, matrix"); the
    Ornstein-Uhlenbeck / Singer-type velocity model, Bar-Shalom, Li and Kirubarajan,
    *Estimation with Applications to Tracking and Navigation*, Section 8.2.
    """
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be positive and finite, got {dt!r}")
    if not np.isfinite(q) or q < 0:
        raise ValueError(f"q must be non-negative and finite, got {q!r}")
    if not np.isfinite(tau) or tau <= 0:
        raise ValueError(f"tau must be positive and finite, got {tau!r}")
    a = 1.0 / tau
    one_m_e = -np.expm1(-a * dt)  # 1 - e, accurate for a dt << 1
    one_m_e2 = -np.expm1(-2.0 * a * dt)  # 1 - e^2
    e = 1.0 - one_m_e
    q_vv = q * one_m_e2 / (2.0 * a)
    q_pv = q * one_m_e**2 / (2.0 * a**2)
    q_pp = q / a**3 * _ou_pp(a * dt)
    I2 = np.eye(2)
    Phi = np.block([[I2, one_m_e / a * I2], [0.0 * I2, e * I2]])
    Q = np.block([[q_pp * I2, q_pv * I2], [q_pv * I2, q_vv * I2]])
    return Phi, Q


def _ou_pp(x: float) -> float:
    """f(x) = x - 2 (1 - e^-x) + (1 - e^-2x) / 2, so that Q_pp = q tau^3 f(dt / tau).

    f(x) ~ x^3 / 3 for small x, where the three terms cancel: there its power series
    sum_{n >= 3} (-1)^n (2 - 2^(n-1)) / n! x^n (24 terms reach double precision for x < 0.5).
    """
    if x >= 0.5:
        return float(x + 2.0 * np.expm1(-x) - 0.5 * np.expm1(-2.0 * x))
    total, term = 0.0, x * x / 2.0  # term = x^n / n!
    for n in range(3, 27):
        term *= x / n
        total += (-1) ** n * (2.0 - 2.0 ** (n - 1)) * term
    return total


def ou_speed_sigma(q: float, tau: float) -> float:
    """The stationary velocity std per axis of :func:`ou_model`, sigma_v = sqrt(q tau / 2) [m/s].

    References
    ----------
    Chapter 3, Eq. (3.83) with F's velocity block -I / tau (see :func:`ou_model`).
    """
    return float(np.sqrt(q * tau / 2.0))
