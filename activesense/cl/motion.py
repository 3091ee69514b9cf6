"""Unicycle propagation of each robot and of the joint covariance, Eq. (5.1).

Robot i's pose ``x^i = [x, y, phi]`` moves with its odometry ``u^i = [v, omega]`` (linear and
rotational velocity, corrupted by white noise ``w^i`` of covariance ``C_w^i``) over ``dt``::

    x_{k} = x_{k-1} + v dt cos(phi_{k-1})
    y_{k} = y_{k-1} + v dt sin(phi_{k-1})
    phi_{k} = phi_{k-1} + omega dt

The joint transition ``Phi = diag(Phi^1, ..., Phi^N)`` and noise gain ``G = diag(G^1, ..., G^N)``
are block diagonal, so each robot can propagate its own block and keep the product of its
transitions since the last fusion update; the fusion center then propagates the cross
covariances exactly as ``P_ij <- Phi^i_acc P_ij (Phi^j_acc)^T`` (Roumeliotis and Bekey).

References
----------
Dissertation (shared/seed), Chapter 5, Section 5.3.1, Eq. (5.1).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from activesense._compile import Backend, check_backend
from activesense.estimation.angles import wrap_scalar


def _check_pose(pose: npt.ArrayLike, name: str = "pose") -> npt.NDArray[np.float64]:
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (3,) or not math.isfinite(pose[0] + pose[1] + pose[2]):
        raise ValueError(f"{name} must be a finite (3,) array [x, y, phi], got {pose!r}")
    return pose


def _check_scalar(value: float, name: str, positive: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or (positive and value < 0.0):
        kind = "a finite number >= 0" if positive else "a finite number"
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    return value


def propagate_pose(
    pose: npt.ArrayLike, v: float, omega: float, dt: float
) -> npt.NDArray[np.float64]:
    """One unicycle step of a pose, the mean of Eq. (5.1) (noise set to zero).

    Parameters
    ----------
    pose : (3,) array_like
        ``[x, y, phi]`` (m, m, rad).
    v, omega : float
        Measured linear (m/s) and rotational (rad/s) velocity.
    dt : float
        Time step (s), >= 0.

    Returns
    -------
    (3,) ndarray
        The propagated pose, heading wrapped to (-pi, pi].

    References
    ----------
    Dissertation, Chapter 5, Section 5.3.1.
    """
    pose = _check_pose(pose)
    v = _check_scalar(v, "v")
    omega = _check_scalar(omega, "omega")
    dt = _check_scalar(dt, "dt", positive=True)
    x, y, phi = pose
    return np.array(
        [x + v * dt * math.cos(phi), y + v * dt * math.sin(phi), wrap_scalar(phi + omega * dt)]
    )


def pose_jacobians(
    pose: npt.ArrayLike, v: float, omega: float, dt: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Jacobians of one unicycle step, ``Phi^i`` and ``G^i`` of Eq. (5.1).

    Parameters
    ----------
    pose : (3,) array_like
        The pose the step starts from (the linearization point).
    v, omega, dt : float
        Odometry and time step, as in :func:`propagate_pose`.

    Returns
    -------
    Phi : (3, 3) ndarray
        ``d f / d x``.
    G : (3, 2) ndarray
        ``d f / d w`` for the noise ``w = [w_v, w_omega]`` added to ``[v, omega]``.

    References
    ----------
    Dissertation, Chapter 5, Eq. (5.1).
    """
    pose = _check_pose(pose)
    v = _check_scalar(v, "v")
    _check_scalar(omega, "omega")
    dt = _check_scalar(dt, "dt", positive=True)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    Phi = np.array([[1.0, 0.0, -v * dt * s], [0.0, 1.0, v * dt * c], [0.0, 0.0, 1.0]])
    G = np.array([[dt * c, 0.0], [dt * s, 0.0], [0.0, dt]])
    return Phi, G


def _check_cov(cov: npt.ArrayLike, dim: int, name: str) -> npt.NDArray[np.float64]:
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (dim, dim) or not math.isfinite(cov.sum()):
        raise ValueError(f"{name} must be a finite ({dim}, {dim}) array, got shape {cov.shape}")
    return cov


def propagate_robot(
    pose: npt.ArrayLike,
    cov: npt.ArrayLike,
    Phi_acc: npt.ArrayLike,
    v: float,
    omega: float,
    dt: float,
    odo_cov: npt.ArrayLike,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """One odometry tick of one robot's own block (distributed propagation, Eq. 5.1).

    Parameters
    ----------
    pose : (3,) array_like
        Current pose estimate.
    cov : (3, 3) array_like
        Its covariance ``P_ii``.
    Phi_acc : (3, 3) array_like
        Product of the transitions since the last fusion update (``eye(3)`` right after one).
    v, omega, dt : float
        Odometry of this tick and its duration; ticks may be faster than fusion steps.
    odo_cov : (2, 2) array_like
        ``C_w^i``, covariance of the noise on ``[v, omega]``.

    Returns
    -------
    pose : (3,) ndarray
    cov : (3, 3) ndarray
        ``Phi P_ii Phi^T + G C_w G^T``.
    Phi_acc : (3, 3) ndarray
        ``Phi @ Phi_acc``.

    References
    ----------
    Dissertation, Chapter 5, Eq. (5.1); Roumeliotis and Bekey [106].
    """
    cov = _check_cov(cov, 3, "cov")
    Phi_acc = _check_cov(Phi_acc, 3, "Phi_acc")
    odo_cov = _check_cov(odo_cov, 2, "odo_cov")
    Phi, G = pose_jacobians(pose, v, omega, dt)
    new_pose = propagate_pose(pose, v, omega, dt)
    new_cov = Phi @ cov @ Phi.T + G @ odo_cov @ G.T
    new_cov = 0.5 * (new_cov + new_cov.T)
    return new_pose, new_cov, Phi @ Phi_acc


def propagate_joint(
    P: npt.ArrayLike, Phis: npt.ArrayLike, own_covs: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Joint covariance after every robot propagated its own block, Eq. (5.1).

    Parameters
    ----------
    P : (3N, 3N) array_like
        Joint covariance at the last fusion update.
    Phis : (N, 3, 3) array_like
        Each robot's accumulated transition since then.
    own_covs : (N, 3, 3) array_like
        Each robot's own propagated covariance ``P_ii``.

    Returns
    -------
    (3N, 3N) ndarray
        ``P_ij <- Phi_i P_ij Phi_j^T`` for ``i != j``; diagonal blocks replaced by
        ``own_covs``. Equals the centralized ``Phi P Phi^T + G C_w G^T`` applied tick by tick,
        because ``Phi`` and ``G C_w G^T`` are block diagonal.

    References
    ----------
    Dissertation, Chapter 5, Eq. (5.1) and the remark after it.
    """
    P = np.asarray(P, dtype=float)
    Phis = np.asarray(Phis, dtype=float)
    own_covs = np.asarray(own_covs, dtype=float)
    if Phis.ndim != 3 or Phis.shape[1:] != (3, 3):
        raise ValueError(f"Phis must have shape (N, 3, 3), got {Phis.shape}")
    N = Phis.shape[0]
    if P.shape != (3 * N, 3 * N):
        raise ValueError(f"P must have shape ({3 * N}, {3 * N}) for N={N}, got {P.shape}")
    if own_covs.shape != (N, 3, 3):
        raise ValueError(f"own_covs must have shape ({N}, 3, 3), got {own_covs.shape}")
    blocks = P.reshape(N, 3, N, 3).transpose(0, 2, 1, 3)  # (i, j) -> P_ij
    out = Phis[:, None] @ blocks @ np.swapaxes(Phis, 1, 2)[None]
    idx = np.arange(N)
    out[idx, idx] = own_covs
    out = out.transpose(0, 2, 1, 3).reshape(3 * N, 3 * N)
    return 0.5 * (out + out.T)


def propagate_robot_ticks(
    pose: npt.ArrayLike,
    cov: npt.ArrayLike,
    Phi_acc: npt.ArrayLike,
    v: npt.ArrayLike,
    omega: npt.ArrayLike,
    dt: npt.ArrayLike,
    odo_cov: npt.ArrayLike,
    backend: Backend = "numba",
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Every odometry tick of one robot's own block since the last fusion step, Eq. (5.1).

    :func:`propagate_robot` applied tick by tick (``backend="numpy"``, the reference), or the
    same loop compiled (``backend="numba"``, :func:`activesense.cl._kernel.propagate_ticks`;
    equal to round-off). The inputs are checked once here, not per tick.

    Parameters
    ----------
    pose, cov, Phi_acc, odo_cov
        As in :func:`propagate_robot`.
    v, omega, dt : (n,) array_like
        The ticks' odometry (m/s, rad/s) and durations (s, >= 0); n may be 0.
    backend : {"numba", "numpy"}

    Returns
    -------
    pose : (3,) ndarray
    cov : (3, 3) ndarray
    Phi_acc : (3, 3) ndarray

    References
    ----------
    Dissertation, Chapter 5, Eq. (5.1).
    """
    backend = check_backend(backend)
    x = _check_pose(pose)
    C = _check_cov(cov, 3, "cov")
    A = _check_cov(Phi_acc, 3, "Phi_acc")
    Q = _check_cov(odo_cov, 2, "odo_cov")
    vs, ws, dts = (np.ascontiguousarray(a, dtype=float).reshape(-1) for a in (v, omega, dt))
    if not vs.shape == ws.shape == dts.shape:
        raise ValueError(f"v, omega, dt: shapes {vs.shape}, {ws.shape}, {dts.shape} differ")
    if vs.size and not (
        math.isfinite(float(np.sum(vs) + np.sum(ws) + np.sum(dts))) and dts.min() >= 0
    ):
        raise ValueError("v, omega, dt must be finite, with dt >= 0")
    if backend == "numpy":
        for vj, wj, dj in zip(vs, ws, dts, strict=True):
            x, C, A = propagate_robot(x, C, A, vj, wj, dj, Q)
        return x, C, A
    from activesense.cl import _kernel  # numba: imported on first use

    return _kernel.propagate_ticks(x, C, A, vs, ws, dts, Q)
