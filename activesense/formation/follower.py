"""Follower relative-pose EKF: kinematics (2.6)-(2.10), bearing update (2.11)-(2.12).

State x = [x, y, phi]: the follower's position and heading in the leader's frame {L}. Inputs are
the leader's (v_L, omega_L) and the follower's odometry (v_F, omega_F). The dissertation's
leader moves straight (omega_L = 0, Eq. 2.6); a turning leader adds the frame-rotation term
-omega_L J p to p_dot and -omega_L to phi_dot (Eqs. 2.3-2.5 without the omega_L = 0 step), which
reduces exactly to Eq. (2.7) when omega_L = 0.

The functions are pure: arrays in, new arrays out. They are the per-step API of the runtime's
"formation follower" role: :func:`predict`, :func:`update`, :func:`bearing`, and
:func:`rotate_then_translate` (the command that drives the follower to a chosen next position).

References
----------
Dissertation (shared/seed), Chapter 2, Sections 2.3.1-2.3.3, Eqs. (2.6)-(2.12).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from activesense.estimation.angles import wrap_angle


@dataclass(frozen=True)
class FollowerNoise:
    """Odometry noise of the follower, Q_k = diag(sigma_v^2, sigma_w^2) of Eq. (2.10).

    Attributes
    ----------
    sigma_v : float
        Standard deviation of the linear-velocity noise w_vF, m/s (>= 0).
    sigma_w : float
        Standard deviation of the rotational-velocity noise w_wF, rad/s (>= 0).
    """

    sigma_v: float = 0.2
    sigma_w: float = 0.1

    def __post_init__(self) -> None:
        for name in ("sigma_v", "sigma_w"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0.0:
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")

    @property
    def Q(self) -> np.ndarray:
        """(2, 2) ndarray: diag(sigma_v^2, sigma_w^2)."""
        return np.diag([self.sigma_v**2, self.sigma_w**2])


def _vec3(x: npt.ArrayLike, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be a finite array of shape (3,), got {x!r}")
    return x


def _cov3(P: npt.ArrayLike, name: str = "P") -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.shape != (3, 3) or not np.all(np.isfinite(P)):
        raise ValueError(f"{name} must be a finite array of shape (3, 3), got {P!r}")
    return P


def _inputs(u: npt.ArrayLike, name: str) -> tuple[float, float]:
    u = np.asarray(u, dtype=float).reshape(-1)
    if u.shape == (1,):
        u = np.array([u[0], 0.0])
    if u.shape != (2,) or not np.all(np.isfinite(u)):
        raise ValueError(f"{name} must be finite (v, omega), got {u!r}")
    return float(u[0]), float(u[1])


def motion(
    x: npt.ArrayLike, u_leader: npt.ArrayLike, u_follower: npt.ArrayLike, dt: float
) -> npt.NDArray[np.float64]:
    """Euler step of the relative kinematics, Eq. (2.7) (plus -omega_L J p when omega_L != 0).

    Parameters
    ----------
    x : (3,) ndarray
        [x, y, phi] at k, metres and rad.
    u_leader : (2,) array_like
        (v_L, omega_L), m/s and rad/s (a scalar v_L is read as (v_L, 0)).
    u_follower : (2,) array_like
        (v_F, omega_F), m/s and rad/s.
    dt : float
        Step length, s.

    Returns
    -------
    (3,) ndarray
        [x, y, phi] at k+1 (phi wrapped to (-pi, pi]).

    References
    ----------
    Dissertation, Chapter 2, Eqs. (2.6)-(2.8).
    """
    x = np.asarray(x, dtype=float)
    vL, wL = _inputs(u_leader, "u_leader")
    vF, wF = _inputs(u_follower, "u_follower")
    px, py, phi = x
    out = np.array(
        [
            px + (np.cos(phi) * vF - vL + wL * py) * dt,
            py + (np.sin(phi) * vF - wL * px) * dt,
            phi + (wF - wL) * dt,
        ]
    )
    out[2] = wrap_angle(out[2])
    return out


def motion_jacobians(
    x: npt.ArrayLike, u_leader: npt.ArrayLike, u_follower: npt.ArrayLike, dt: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Phi_k and G_k of the error propagation, Eq. (2.9).

    Returns
    -------
    Phi : (3, 3) ndarray
        d x_{k+1} / d x_k.
    G : (3, 2) ndarray
        d x_{k+1} / d [w_vF, w_wF].

    References
    ----------
    Dissertation, Chapter 2, Eq. (2.9).
    """
    vL, wL = _inputs(u_leader, "u_leader")
    vF, _ = _inputs(u_follower, "u_follower")
    phi = float(np.asarray(x, dtype=float)[2])
    c, s = np.cos(phi), np.sin(phi)
    Phi = np.array(
        [
            [1.0, wL * dt, -s * vF * dt],
            [-wL * dt, 1.0, c * vF * dt],
            [0.0, 0.0, 1.0],
        ]
    )
    G = np.array([[c * dt, 0.0], [s * dt, 0.0], [0.0, dt]])
    return Phi, G


def predict(
    x: npt.ArrayLike,
    P: npt.ArrayLike,
    u_leader: npt.ArrayLike,
    u_follower: npt.ArrayLike,
    dt: float,
    noise: FollowerNoise,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """EKF propagation of the follower's relative pose, Eqs. (2.8)-(2.10).

    Parameters
    ----------
    x : (3,) ndarray
        x_hat_{k|k} = [x, y, phi].
    P : (3, 3) ndarray
        P_{k|k}.
    u_leader : (2,) array_like
        (v_L, omega_L) of the leader, m/s and rad/s.
    u_follower : (2,) array_like
        Measured odometry (v_Fm, omega_Fm), m/s and rad/s.
    dt : float
        Step length, s (> 0).
    noise : FollowerNoise
        Odometry noise (Q_k).

    Returns
    -------
    x_pred : (3,) ndarray
        x_hat_{k+1|k}.
    P_pred : (3, 3) ndarray
        P_{k+1|k} = Phi P Phi^T + G Q G^T.

    References
    ----------
    Dissertation, Chapter 2, Eqs. (2.8)-(2.10).
    """
    x = _vec3(x, "x")
    P = _cov3(P)
    if not np.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    Phi, G = motion_jacobians(x, u_leader, u_follower, dt)
    x_new = motion(x, u_leader, u_follower, dt)
    P_new = Phi @ P @ Phi.T + G @ noise.Q @ G.T
    return x_new, 0.5 * (P_new + P_new.T)


def bearing(x: npt.ArrayLike) -> float:
    """Expected bearing to the leader, beta = atan2(y, x) - phi + pi, wrapped (Section 2.3.3).

    References
    ----------
    Dissertation, Chapter 2, Section 2.3.3 (measurement model above Eq. 2.11).
    """
    x = np.asarray(x, dtype=float)
    return float(wrap_angle(np.arctan2(x[1], x[0]) - x[2] + np.pi))


def bearing_jacobian(p: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """h_beta of Eq. (2.11) at the relative position p (the heading enters only as -1).

    Parameters
    ----------
    p : (..., 2) ndarray
        Relative positions [x, y], none at the origin. A (..., 3) state is also accepted
        (its heading is ignored).

    Returns
    -------
    (..., 3) ndarray
        [-sin(theta), cos(theta), -d] / d.

    References
    ----------
    Dissertation, Chapter 2, Eq. (2.11).
    """
    p = np.asarray(p, dtype=float)
    x, y = p[..., 0], p[..., 1]
    d2 = x * x + y * y
    return np.stack([-y / d2, x / d2, -np.ones_like(x)], axis=-1)


def update(
    x: npt.ArrayLike, P: npt.ArrayLike, z_bearing: float, sigma_beta: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """EKF update with one bearing to the leader, Eq. (2.12).

    Parameters
    ----------
    x : (3,) ndarray
        x_hat_{k+1|k}.
    P : (3, 3) ndarray
        P_{k+1|k}.
    z_bearing : float
        Measured bearing z_{k+1}, rad.
    sigma_beta : float
        Bearing noise standard deviation, rad (> 0).

    Returns
    -------
    x_post : (3,) ndarray
        x_hat_{k+1|k+1} (heading wrapped).
    P_post : (3, 3) ndarray
        P_{k+1|k+1}.

    References
    ----------
    Dissertation, Chapter 2, Eqs. (2.11)-(2.12).
    """
    x = _vec3(x, "x")
    P = _cov3(P)
    if not np.isfinite(sigma_beta) or sigma_beta <= 0.0:
        raise ValueError(f"sigma_beta must be finite and > 0, got {sigma_beta!r}")
    if not np.isfinite(z_bearing):
        raise ValueError(f"z_bearing must be finite, got {z_bearing!r}")
    if x[0] == 0.0 and x[1] == 0.0:
        raise ValueError("x must not place the follower on the leader (bearing undefined)")
    h = bearing_jacobian(x[:2])
    Ph = P @ h
    S = h @ Ph + sigma_beta**2
    K = Ph / S
    innov = float(wrap_angle(z_bearing - bearing(x)))
    x_new = x + K * innov
    x_new[2] = wrap_angle(x_new[2])
    P_new = P - np.outer(Ph, Ph) / S
    return x_new, 0.5 * (P_new + P_new.T)


@dataclass(frozen=True)
class MotionCommand:
    """A rotate-then-translate command over one step of length dt.

    The step is split into two halves of dt / 2: first pure rotation (v_F = 0, omega_F = omega),
    then pure translation (v_F = v, omega_F = 0); the leader keeps moving during both.

    Attributes
    ----------
    omega : float
        Rotational velocity of the first half, rad/s.
    v : float
        Linear velocity of the second half, m/s (>= 0).
    dt : float
        Full step length, s.
    """

    omega: float
    v: float
    dt: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.omega) and np.isfinite(self.v)):
            raise ValueError(f"omega and v must be finite, got {self.omega!r}, {self.v!r}")
        if not np.isfinite(self.dt) or self.dt <= 0.0:
            raise ValueError(f"dt must be finite and > 0, got {self.dt!r}")

    def phases(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((v, omega) of the rotation half, (v, omega) of the translation half)."""
        return (0.0, self.omega), (self.v, 0.0)


def rotate_then_translate(
    x: npt.ArrayLike, p_next: npt.ArrayLike, u_leader: npt.ArrayLike, dt: float
) -> MotionCommand:
    """Command that takes the (estimated) follower from x to p_next in the leader frame.

    Inverts the two half-steps of :class:`MotionCommand` through the kinematics of Eq. (2.7):
    after the rotation half the follower heads along the required displacement, and the
    translation half covers it while the leader advances.

    Parameters
    ----------
    x : (3,) ndarray
        Current estimate [x, y, phi] in the leader frame.
    p_next : (2,) ndarray
        Relative position to reach at the end of the step (e.g. the RAM solution).
    u_leader : (2,) array_like
        (v_L, omega_L) of the leader, m/s and rad/s.
    dt : float
        Step length, s.

    Returns
    -------
    MotionCommand

    References
    ----------
    Dissertation, Chapter 2, Section 2.5 (rotate, then translate) and Eq. (2.7).
    """
    x = _vec3(x, "x")
    p_next = np.asarray(p_next, dtype=float)
    if p_next.shape != (2,) or not np.all(np.isfinite(p_next)):
        raise ValueError(f"p_next must be a finite array of shape (2,), got {p_next!r}")
    if not np.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    h = 0.5 * dt
    mid = motion(x, u_leader, (0.0, 0.0), h)  # where the rotation half leaves the follower
    vL, wL = _inputs(u_leader, "u_leader")
    # translation half: p_next = mid_p + ([cos, sin] v - [vL - wL y, wL x]) h
    drift = np.array([-vL + wL * mid[1], -wL * mid[0]])
    need = (p_next - mid[:2]) / h - drift  # = [cos, sin] * v
    v = float(np.hypot(need[0], need[1]))
    # heading of the translation half, reached by the rotation half from phi (heading rel. {L};
    # the leader's own turn during the rotation half is already in mid[2])
    heading = float(np.arctan2(need[1], need[0])) if v > 0.0 else float(mid[2])
    # the rotation half's phi_dot = omega - omega_L; heading at its end must be `heading` - the
    # frame turn of the translation half does not change phi before the move (Euler, Eq. 2.7).
    dphi = float(wrap_angle(heading - x[2]))
    omega = dphi / h + wL
    return MotionCommand(omega=omega, v=v, dt=dt)


def apply_command(
    x: npt.ArrayLike,
    P: npt.ArrayLike,
    command: MotionCommand,
    u_leader: npt.ArrayLike,
    noise: FollowerNoise,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """EKF propagation through both halves of a rotate-then-translate command, Eqs. (2.8)-(2.10).

    Returns
    -------
    x_pred : (3,) ndarray
    P_pred : (3, 3) ndarray
    """
    h = 0.5 * command.dt
    # the two halves spelled out (not a loop over phases()): the names stay arrays for mypy
    rotation, translation = command.phases()
    x_mid, P_mid = predict(x, P, u_leader, rotation, h, noise)
    return predict(x_mid, P_mid, u_leader, translation, h, noise)
