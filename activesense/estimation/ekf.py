"""EKF pieces of the target tracker: propagation (3.3)-(3.4), update (3.19), Lemma 4 (3.20)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def predict(
    x: npt.ArrayLike, P: npt.ArrayLike, Phi: npt.ArrayLike, Q: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Propagate the estimate and its covariance one step.

    Parameters
    ----------
    x : (n,) ndarray
        x_hat(k|k).
    P : (n, n) ndarray
        P_{k|k}.
    Phi : (n, n) ndarray
        State transition matrix.
    Q : (n, n) ndarray
        Process-noise covariance.

    Returns
    -------
    x : (n,) ndarray
        x_hat(k+1|k) = Phi x_hat(k|k), Eq. (3.3).
    P : (n, n) ndarray
        P_{k+1|k} = Phi P Phi^T + Q, Eq. (3.4) (symmetrized).

    References
    ----------
    Chapter 3, Eqs. (3.3)-(3.4).
    """
    x = np.asarray(x, dtype=float)
    P = np.asarray(P, dtype=float)
    Phi = np.asarray(Phi, dtype=float)
    x_new = Phi @ x
    P_new = Phi @ P @ Phi.T + np.asarray(Q, dtype=float)
    return x_new, 0.5 * (P_new + P_new.T)


def update(
    x: npt.ArrayLike,
    P: npt.ArrayLike,
    innovation: npt.ArrayLike,
    H: npt.ArrayLike,
    R: npt.ArrayLike,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]:
    """EKF update with a stacked measurement, Joseph form.

    Parameters
    ----------
    x : (n,) ndarray
        Prior mean x_hat(k+1|k).
    P : (n, n) ndarray
        Prior covariance P_{k+1|k}.
    innovation : (m,) ndarray
        z - z_hat (bearing components already wrapped, see measurement.residual).
    H : (m, n) ndarray
        Measurement Jacobian w.r.t. the full state.
    R : (m, m) ndarray
        Measurement-noise covariance.

    Returns
    -------
    x : (n,) ndarray
        x_hat(k+1|k+1) = x + K r.
    P : (n, n) ndarray
        P_{k+1|k+1} = (I - K H) P (I - K H)^T + K R K^T, equal to P - K S K^T of Eq. (3.19).
    nis : float
        Normalized innovation squared r^T S^{-1} r.

    References
    ----------
    Chapter 3, Eq. (3.19).
    """
    x = np.asarray(x, dtype=float)
    P = np.asarray(P, dtype=float)
    r = np.atleast_1d(np.asarray(innovation, dtype=float))
    H = np.atleast_2d(np.asarray(H, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    if H.shape != (r.size, x.size):
        raise ValueError(f"H must be ({r.size}, {x.size}), got shape {H.shape}")
    if R.shape != (r.size, r.size):
        raise ValueError(f"R must be ({r.size}, {r.size}), got shape {R.shape}")
    S = H @ P @ H.T + R
    S = 0.5 * (S + S.T)
    K = np.linalg.solve(S, H @ P).T  # P H^T S^{-1} (S, P symmetric)
    x_new = x + K @ r
    IKH = np.eye(x.size) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    nis = float(r @ np.linalg.solve(S, r))
    return x_new, 0.5 * (P_new + P_new.T), nis


def position_posterior_cov(
    prior_pos_cov: npt.ArrayLike, He: npt.ArrayLike, R: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Lemma 4: the posterior position covariance from the prior position block only.

    Parameters
    ----------
    prior_pos_cov : (2, 2) ndarray
        P_{k+1|k,11}.
    He : (m, 2) ndarray
        Measurement Jacobian block for the target position, Eq. (3.18).
    R : (m, m) ndarray
        Measurement-noise covariance.

    Returns
    -------
    (2, 2) ndarray
        P_{k+1|k+1,11} = (P_{k+1|k,11}^{-1} + He^T R^{-1} He)^{-1}, Eq. (3.20).

    References
    ----------
    Chapter 3, Lemma 4, Eqs. (3.20)-(3.24).
    """
    P11 = np.asarray(prior_pos_cov, dtype=float)
    He = np.atleast_2d(np.asarray(He, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    info = np.linalg.inv(P11) + He.T @ np.linalg.solve(R, He)
    out = np.linalg.inv(info)
    return 0.5 * (out + out.T)
