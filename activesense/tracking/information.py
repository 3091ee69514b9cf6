"""The objective of Chapter 3: target-position posterior covariance after one step, Eq. (3.26)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from activesense.estimation.measurement import Sensor


def sensor_weights(
    sensors: Sequence[Sensor | None],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """kappa_d / sigma_d^2 and kappa_theta / sigma_theta^2 per sensor.

    Parameters
    ----------
    sensors : sequence of Sensor or None, length M
        None is a sensor that sees nothing at this step (Remark 6: kappa_d = kappa_theta = 0).

    Returns
    -------
    a, b : (M,) ndarray
        Distance and bearing information weights.
    """
    # Teams repeat sensor objects ([s] * M): each distinct object is read once per call.
    seen: dict[int, tuple[float, float]] = {}
    a: list[float] = []
    b: list[float] = []
    for i, s in enumerate(sensors):
        if s is None:
            a.append(0.0)
            b.append(0.0)
            continue
        w = seen.get(id(s))
        if w is None:
            if not isinstance(s, Sensor):
                raise ValueError(f"sensors[{i}] must be a Sensor or None, got {s!r}")
            w = seen[id(s)] = (float(s.info_d), float(s.info_theta))
        a.append(w[0])
        b.append(w[1])
    return np.array(a, dtype=float), np.array(b, dtype=float)


def _as_ps(ps: npt.ArrayLike, name: str = "ps") -> npt.NDArray[np.float64]:
    p = np.asarray(ps, dtype=float)
    if p.ndim == 1 and p.size == 0:
        p = p.reshape(0, 2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name} must have shape (M, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite, got {p!r}")
    return p


def check_prior_cov(prior_cov: npt.ArrayLike, name: str = "prior_cov") -> npt.NDArray[np.float64]:
    """Validate a (2, 2) symmetric positive-definite covariance; return it as an ndarray."""
    P = np.asarray(prior_cov, dtype=float)
    if P.shape != (2, 2):
        raise ValueError(f"{name} must have shape (2, 2), got {P.shape}")
    (p11, p12, p21, p22) = vals = P.ravel().tolist()  # Python floats: cheap scalar checks
    if not all(map(math.isfinite, vals)):
        raise ValueError(f"{name} must be finite, got {P.tolist()}")
    scale = abs(p11) + abs(p22) + abs(p12) + abs(p21)
    if abs(p12 - p21) > 1e-9 * scale:
        raise ValueError(f"{name} must be symmetric, got {P.tolist()}")
    p12 = 0.5 * (p12 + p21)
    if not (p11 > 0.0 and p22 > 0.0 and p11 * p22 - p12 * p12 > 0.0):
        raise ValueError(f"{name} must be positive definite, got {P.tolist()}")
    return np.array([[p11, p12], [p12, p22]])


def information(ps: npt.ArrayLike, sensors: Sequence[Sensor | None]) -> npt.NDArray[np.float64]:
    """Per-sensor information about the target position, the summands of Eq. (3.26).

    Parameters
    ----------
    ps : (M, 2) ndarray
        Sensor positions relative to the predicted target, p_i of Eq. (3.5) [m].
    sensors : sequence of Sensor or None, length M

    Returns
    -------
    (M, 2, 2) ndarray
        kappa_d/sigma_d^2 p p^T / (p^T p) + kappa_theta/sigma_theta^2 J p p^T J^T / (p^T p)^2.

    References
    ----------
    Chapter 3, Eqs. (3.25)-(3.26).
    """
    p = _as_ps(ps)
    if len(sensors) != p.shape[0]:
        raise ValueError(f"sensors has {len(sensors)} entries, ps has {p.shape[0]} rows")
    a, b = sensor_weights(sensors)
    return _information(p, a, b)


def _information(
    p: npt.NDArray[np.float64], a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    x = p[:, 0]
    y = p[:, 1]
    d = x * x + y * y
    # J p p^T J^T / (p^T p)^2 = (I - u u^T) / |p|^2, u = p / |p|
    w = b / d
    e = (a - w) / d
    out = np.empty((p.shape[0], 2, 2))
    out[:, 0, 0] = e * x * x + w
    out[:, 1, 1] = e * y * y + w
    out[:, 0, 1] = out[:, 1, 0] = e * x * y
    return out


def _inv2(m11: float, m12: float, m22: float) -> tuple[float, float, float]:
    det = m11 * m22 - m12 * m12
    return m22 / det, -m12 / det, m11 / det


def posterior_cov(
    prior_cov: npt.ArrayLike, ps: npt.ArrayLike, sensors: Sequence[Sensor | None]
) -> npt.NDArray[np.float64]:
    """Target-position posterior covariance after one step, Eq. (3.26).

    Parameters
    ----------
    prior_cov : (2, 2) ndarray
        P_{k+1|k,11}, the predicted position covariance [m^2] (symmetric positive definite).
    ps : (M, 2) ndarray
        Sensor positions relative to the predicted target, p_i = p_Si(k+1) - p_T(k+1|k) [m].
    sensors : sequence of Sensor or None, length M
        None: that sensor sees nothing (Remark 6) and adds no information.

    Returns
    -------
    (2, 2) ndarray
        P_{k+1|k+1,11}.

    References
    ----------
    Chapter 3, Lemma 4 and Eq. (3.26).
    """
    P = check_prior_cov(prior_cov)
    Y = np.linalg.inv(P) + information(ps, sensors).sum(axis=0)
    out = np.linalg.inv(Y)
    return 0.5 * (out + out.T)


def objective(
    prior_cov: npt.ArrayLike, ps: npt.ArrayLike, sensors: Sequence[Sensor | None]
) -> float:
    """tr of Eq. (3.26): the cost minimized by every strategy of Chapter 3 (Eq. (3.31)).

    Parameters
    ----------
    prior_cov : (2, 2) ndarray
    ps : (M, 2) ndarray
    sensors : sequence of Sensor or None

    Returns
    -------
    float
        tr(P_{k+1|k+1,11}) [m^2].

    References
    ----------
    Chapter 3, Eqs. (3.26), (3.31).
    """
    return float(np.trace(posterior_cov(prior_cov, ps, sensors)))


def conditional_prior(
    prior_cov: npt.ArrayLike,
    ps_others: npt.ArrayLike,
    sensors_others: Sequence[Sensor | None],
) -> npt.NDArray[np.float64]:
    """The prior P_i of robot i's Gauss-Seidel turn: the others' information folded in.

    Parameters
    ----------
    prior_cov : (2, 2) ndarray
        P_{k+1|k,11}.
    ps_others : (M-1, 2) ndarray
        The other robots' latest relative positions (new ones for j < i, previous for j > i).
    sensors_others : sequence of Sensor or None, length M-1

    Returns
    -------
    (2, 2) ndarray
        P_i^{(l+1)} with (P_i)^{-1} = P_{k+1|k,11}^{-1} + sum_{j != i} info_j, Eq. (3.82)
        (Eq. (3.82) in the frame of Lemma 7; rotated back, it is this matrix).

    References
    ----------
    Chapter 3, Eqs. (3.81)-(3.82), Algorithm 2.
    """
    return posterior_cov(prior_cov, ps_others, sensors_others)


def objective_gradient(
    prior_cov: npt.ArrayLike, ps: npt.ArrayLike, sensors: Sequence[Sensor | None]
) -> npt.NDArray[np.float64]:
    """Gradient of :func:`objective` w.r.t. each relative sensor position.

    Parameters
    ----------
    prior_cov : (2, 2) ndarray
    ps : (M, 2) ndarray
    sensors : sequence of Sensor or None

    Returns
    -------
    (M, 2) ndarray
        d tr(P_{k+1|k+1,11}) / d p_i = -d tr(A I_i(p_i)) / d p_i with A = P_{k+1|k+1,11}^2.

    References
    ----------
    Chapter 3, Eq. (3.26); used by the GDC baseline of Section 3.7.
    """
    P = check_prior_cov(prior_cov)
    p = _as_ps(ps)
    a, b = sensor_weights(sensors)
    Y0 = np.linalg.inv(P)
    return _gradient(Y0, p, a, b)


def _gradient(
    Y0: npt.NDArray[np.floating[Any]],
    p: npt.NDArray[np.float64],
    a: npt.NDArray[np.float64],
    b: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    Y = Y0 + _information(p, a, b).sum(axis=0)
    Pp = np.linalg.inv(Y)
    A = Pp @ Pp
    x = p[:, 0]
    y = p[:, 1]
    d = x * x + y * y
    Ax = A[0, 0] * x + A[0, 1] * y
    Ay = A[0, 1] * x + A[1, 1] * y
    q = x * Ax + y * Ay
    trA = A[0, 0] + A[1, 1]
    # tr(A I(p)) = (a - b/d) q/d + b trA / d
    c_lin = 2.0 * (a / d - b / (d * d))
    c_p = -2.0 * a * q / (d * d) + 4.0 * b * q / (d * d * d) - 2.0 * b * trA / (d * d)
    g = np.empty_like(p)
    g[:, 0] = -(c_lin * Ax + c_p * x)
    g[:, 1] = -(c_lin * Ay + c_p * y)
    return g


def _trace_posterior(y11: float, y12: float, y22: float) -> float:
    det = y11 * y22 - y12 * y12
    return (y11 + y22) / det


__all__ = [
    "check_prior_cov",
    "conditional_prior",
    "information",
    "objective",
    "objective_gradient",
    "posterior_cov",
    "sensor_weights",
]
