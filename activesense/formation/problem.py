"""The follower's one-step sensing problem: weighted-trace objective, Eqs. (2.13)-(2.15).

The follower measures the bearing to the leader at its predicted relative position p. With the
prior P = P_{k+1|k} held constant (approximated at the slot p0, Section 2.3.4), the posterior
weighted trace is

    tr(W P_{k+1|k+1} W) = tr(W P W) + f_beta(p),
    f_beta(p) = - h^T P W^2 P h / (h^T P h + sigma_beta^2),        W = diag(1, 1, d0),

with h the bearing Jacobian of Eq. (2.11) and d0 = ||p0||. In polar form p = d [cos, sin]:

    f_beta(d, theta) = - (c_u d^2 + 2 b_u^T alpha d + alpha^T A_u alpha)
                         / (c_v d^2 + 2 b_v^T alpha d + alpha^T A_v alpha),   alpha = [-sin, cos].

References
----------
Dissertation (shared/seed), Chapter 2, Section 2.3.4 and Eqs. (2.11)-(2.15).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from activesense.formation.follower import bearing_jacobian


def _check_cov(P: npt.ArrayLike, name: str = "P") -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{name} must be finite, got {P.tolist()}")
    if np.abs(P - P.T).max() > 1e-9 * max(1e-3, np.abs(P).max()):
        raise ValueError(f"{name} must be symmetric, got {P.tolist()}")
    w = np.linalg.eigvalsh(0.5 * (P + P.T))
    if w[0] < -1e-12 * max(1.0, w[-1]):
        raise ValueError(f"{name} must be positive semi-definite, eigenvalues {w.tolist()}")
    return 0.5 * (P + P.T)


def _check_slot(p0: npt.ArrayLike, r: float | None = None) -> tuple[np.ndarray, float]:
    p0 = np.asarray(p0, dtype=float)
    if p0.shape != (2,):
        raise ValueError(f"p0 must have shape (2,), got {p0.shape}")
    if not np.all(np.isfinite(p0)):
        raise ValueError(f"p0 must be finite, got {p0.tolist()}")
    d0 = float(np.hypot(p0[0], p0[1]))
    if d0 == 0.0:
        raise ValueError(
            "p0 must not be the leader's position (the origin): the bearing is undefined"
        )
    if r is not None:
        r = float(r)
        if not np.isfinite(r) or r <= 0.0:
            raise ValueError(f"r must be finite and > 0, got {r}")
        if r >= d0:
            raise ValueError(
                f"r must be < ||p0|| = {d0} so that the disk excludes the leader, got {r}"
            )
    return p0, d0


def _check_sigma(sigma_beta: float) -> float:
    sigma_beta = float(sigma_beta)
    if not np.isfinite(sigma_beta) or sigma_beta <= 0.0:
        raise ValueError(f"sigma_beta must be finite and > 0, got {sigma_beta}")
    return sigma_beta


def weight_matrix(d0: float) -> np.ndarray:
    """W = diag(1, 1, d0) of Eq. (2.13): puts the heading error in metres at the slot distance.

    References
    ----------
    Dissertation, Chapter 2, Section 2.3.4.
    """
    return np.diag([1.0, 1.0, float(d0)])


def weighted_trace(P: npt.ArrayLike, d0: float) -> float:
    """tr(W P W) with W = diag(1, 1, d0), the cost of Section 2.3.4 and Figure 2.4.

    Parameters
    ----------
    P : (3, 3) ndarray
        A covariance of [x, y, phi].
    d0 : float
        ||p0|| in metres.
    """
    P = np.asarray(P, dtype=float)
    return float(P[0, 0] + P[1, 1] + d0 * d0 * P[2, 2])


def objective(
    P: npt.ArrayLike, p: npt.ArrayLike, sigma_beta: float, d0: float
) -> npt.NDArray[np.float64]:
    """f_beta(p) of Eq. (2.13), evaluated directly from h of Eq. (2.11) (no polar form).

    Parameters
    ----------
    P : (3, 3) ndarray
        Prior covariance P_{k+1|k} (held constant, Section 2.3.4).
    p : (..., 2) ndarray
        Candidate relative positions of the follower, metres, none at the origin.
    sigma_beta : float
        Bearing noise standard deviation, rad.
    d0 : float
        ||p0||, metres (weights of W).

    Returns
    -------
    (...) ndarray
        f_beta; tr(W P_{k+1|k+1} W) = tr(W P W) + f_beta.

    References
    ----------
    Dissertation, Chapter 2, Eqs. (2.12)-(2.13).
    """
    P = np.asarray(P, dtype=float)
    h = bearing_jacobian(p)  # (..., 3)
    Ph = h @ P  # P symmetric
    num = Ph[..., 0] ** 2 + Ph[..., 1] ** 2 + (d0 * d0) * Ph[..., 2] ** 2  # h^T P W^2 P h
    den = (h * Ph).sum(axis=-1) + sigma_beta * sigma_beta
    return -num / den


def posterior_weighted_trace(
    P: npt.ArrayLike, p: npt.ArrayLike, sigma_beta: float, d0: float
) -> npt.NDArray[np.float64]:
    """tr(W P_{k+1|k+1} W) after a bearing taken at p, Eqs. (2.12)-(2.13); shape of p[..., 0]."""
    return weighted_trace(P, d0) + objective(P, p, sigma_beta, d0)


@dataclass(frozen=True)
class PolarCoefficients:
    """The known parameters of Eq. (2.14), from P = [[P11, P12], [P12^T, P22]], d0, sigma_beta.

    Attributes
    ----------
    Au : (2, 2) ndarray
        P11^2 + d0^2 P12 P12^T.
    bu : (2,) ndarray
        -(P11 + d0^2 P22 I2) P12.
    cu : float
        P12^T P12 + d0^2 P22^2.
    Av : (2, 2) ndarray
        P11.
    bv : (2,) ndarray
        -P12.
    cv : float
        P22 + sigma_beta^2.
    """

    Au: np.ndarray
    bu: np.ndarray
    cu: float
    Av: np.ndarray
    bv: np.ndarray
    cv: float

    def __post_init__(self) -> None:
        for name, shape in (("Au", (2, 2)), ("bu", (2,)), ("Av", (2, 2)), ("bv", (2,))):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be a finite array of shape {shape}, got {a!r}")
            object.__setattr__(self, name, a)
        for name in ("cu", "cv"):
            v = float(getattr(self, name))
            if not np.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
            object.__setattr__(self, name, v)

    def flat(self) -> tuple[float, ...]:
        """(Au11, Au12, Au22, bu1, bu2, cu, Av11, Av12, Av22, bv1, bv2, cv)."""
        return (
            self.Au[0, 0], self.Au[0, 1], self.Au[1, 1], self.bu[0], self.bu[1], self.cu,
            self.Av[0, 0], self.Av[0, 1], self.Av[1, 1], self.bv[0], self.bv[1], self.cv,
        )  # fmt: skip


def polar_coefficients(P: npt.ArrayLike, d0: float, sigma_beta: float) -> PolarCoefficients:
    """A_u, b_u, c_u, A_v, b_v, c_v of Eq. (2.14).

    Parameters
    ----------
    P : (3, 3) ndarray
        Prior covariance of [x, y, phi].
    d0 : float
        ||p0||, metres.
    sigma_beta : float
        Bearing noise standard deviation, rad.

    References
    ----------
    Dissertation, Chapter 2, Eq. (2.14) and the parameter list below it.
    """
    P = np.asarray(P, dtype=float)
    P11, P12, P22 = P[:2, :2], P[:2, 2], P[2, 2]
    d02 = d0 * d0
    return PolarCoefficients(
        Au=P11 @ P11 + d02 * np.outer(P12, P12),
        bu=-(P11 + d02 * P22 * np.eye(2)) @ P12,
        cu=P12 @ P12 + d02 * P22 * P22,
        Av=P11.copy(),
        bv=-P12,
        cv=P22 + sigma_beta * sigma_beta,
    )


def objective_polar(
    coeffs: PolarCoefficients, d: npt.ArrayLike, theta: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """f_beta(d, theta) of Eq. (2.14), broadcasting d and theta.

    References
    ----------
    Dissertation, Chapter 2, Eq. (2.14).
    """
    d = np.asarray(d, dtype=float)
    theta = np.asarray(theta, dtype=float)
    a = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
    au = np.einsum("...i,ij,...j->...", a, coeffs.Au, a)
    av = np.einsum("...i,ij,...j->...", a, coeffs.Av, a)
    num = coeffs.cu * d * d + 2.0 * (a @ coeffs.bu) * d + au
    den = coeffs.cv * d * d + 2.0 * (a @ coeffs.bv) * d + av
    return -num / den
