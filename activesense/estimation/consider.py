"""The fusion center's target estimator: a Schmidt-Kalman (consider) filter of the target
with the robots' poses as consider states.

The target is measured from the robots' estimated positions, so its error is correlated with
theirs. The joint covariance of [robots (n_R); target (n_T)] is kept,

    [[P_RR, P_RT],
     [P_TR, P_TT]],

but only the target is updated by the target measurements (the robots are estimated by the
cooperative localization alone): the robots are *considered*, not estimated, by this filter.
Three pieces, each a pure function:

* :func:`second_order_noise` -- the second-order term of a range / bearing innovation
  covariance;
* :func:`schmidt_update` (generic) and :func:`target_update` (the stacked target
  measurements of a team) -- the Schmidt update with the robots-target cross-covariance;
* :func:`correlated_update` -- the target following a robots-only update (the CL update)
  through its correlation with them; :func:`propagate_cross` and :func:`predict` carry the
  cross-covariance through the robots' and the target's propagation.

References
----------
Dissertation (shared/seed/), Chapter 3, Eq. (3.19) (the EKF update), Chapter 5 (the CL
update the target follows). Schmidt-Kalman filter: D. Simon, *Optimal State Estimation*
(2006), Section 7.4; Stone Soup ``stonesoup/updater/kalman.py``, ``SchmidtKalmanUpdater``.
Second-order filter: Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to
Tracking and Navigation* (2001), Section 10.3.3.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from activesense.estimation import ekf
from activesense.estimation import measurement as meas
from activesense.estimation.angles import wrap_angle


def second_order_noise(
    delta: npt.NDArray[np.float64], P_delta: npt.NDArray[np.float64], rows: tuple[str, ...]
) -> npt.NDArray[np.float64]:
    """Second-order term of the innovation covariance of a distance / bearing measurement.

    A measurement h(delta) of the relative position delta = p_target - p_sensor with
    uncertainty P_delta has, to second order, the innovation covariance
    H P H^T + R + R2 with

        R2_ab = 1/2 tr(H''_a P_delta H''_b P_delta)

    (the second-order EKF; exact for a quadratic h and Gaussian delta), H''_a the Hessian of
    component a: of ||delta|| (range) and of atan2(dy, dx) (bearing). The Hessians grow as
    1/d (range) and 1/d^2 (bearing): far away R2 vanishes, at a range comparable to the
    position uncertainty it dominates, which is where the first-order EKF turns
    overconfident.

    Parameters
    ----------
    delta : (2,) array_like
        Predicted relative position (global frame, m), nonzero.
    P_delta : (2, 2) array_like
        Its covariance, m^2.
    rows : tuple of str
        The measurement's components in order, "range" and/or "bearing".

    Returns
    -------
    (len(rows), len(rows)) ndarray
        R2, in the measurement's units (m^2, m rad, rad^2).

    References
    ----------
    Bar-Shalom, Li and Kirubarajan (2001), Section 10.3.3 (second-order filter).
    """
    dx, dy = float(delta[0]), float(delta[1])
    (p11, p12), (p21, p22) = np.asarray(P_delta, dtype=float).tolist()
    r2 = dx * dx + dy * dy
    if not (r2 > 0.0 and math.isfinite(r2)):
        raise ValueError(f"delta must be finite and nonzero, got {delta!r}")
    for name in rows:
        if name not in ("range", "bearing"):
            raise ValueError(f"rows must name 'range' or 'bearing', got {name!r}")
    rr, rb, bb = _second_order_terms(dx, dy, r2, r2 * math.sqrt(r2), (p11, p12, p21, p22))
    terms = {("range", "range"): rr, ("range", "bearing"): rb, ("bearing", "range"): rb}
    terms[("bearing", "bearing")] = bb
    return np.array([[terms[(a, b)] for b in rows] for a in rows], dtype=float)


def _second_order_terms(
    dx: Any, dy: Any, r2: Any, r3: Any, P: tuple[Any, ...]
) -> tuple[Any, Any, Any]:
    """R2's range-range, range-bearing and bearing-bearing entries of a relative position
    (dx, dy), ``r2`` = ||delta||^2 and ``r3`` = ||delta||^3, with covariance ``P`` given
    row-major (p11, p12, p21, p22): 1/2 tr(H''_a P H''_b P). Floats or arrays alike
    (elementwise: every robot at once)."""
    p11, p12, p21, p22 = P
    r4 = r2 * r2
    xy, dd = dx * dy, dy * dy - dx * dx
    HP = []  # H'' P of the range and of the bearing, row-major
    for h11, h12, h22 in (  # the Hessians of ||delta|| and of atan2(dy, dx)
        (dy * dy / r3, -xy / r3, dx * dx / r3),
        (2.0 * xy / r4, dd / r4, -2.0 * xy / r4),
    ):
        HP.append(
            (
                h11 * p11 + h12 * p21,
                h11 * p12 + h12 * p22,
                h12 * p11 + h22 * p21,
                h12 * p12 + h22 * p22,
            )
        )
    (A, B) = HP  # tr(A B) = A11 B11 + A12 B21 + A21 B12 + A22 B22
    return (
        0.5 * (A[0] * A[0] + A[1] * A[2] + A[2] * A[1] + A[3] * A[3]),
        0.5 * (A[0] * B[0] + A[1] * B[2] + A[2] * B[1] + A[3] * B[3]),
        0.5 * (B[0] * B[0] + B[1] * B[2] + B[2] * B[1] + B[3] * B[3]),
    )


def schmidt_update(
    x: npt.NDArray[np.float64],
    P: npt.NDArray[np.float64],
    P_cx: npt.NDArray[np.float64],
    P_cc: npt.NDArray[np.float64],
    r: npt.NDArray[np.float64],
    H_x: npt.NDArray[np.float64],
    H_c: npt.NDArray[np.float64],
    R: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Schmidt-Kalman (consider) update: x is estimated, the consider states c are not.

    With the joint covariance [[P_cc, P_cx], [P_xc, P]] and a measurement whose innovation
    r ~ H_x e_x + H_c e_c + v, v ~ N(0, R):

        S    = H_x P H_x^T + H_x P_xc H_c^T + H_c P_cx H_x^T + H_c P_cc H_c^T + R,
        K    = (P H_x^T + P_xc H_c^T) S^-1,
        x+   = x + K r,
        P+   = P - K S K^T,
        P_cx+ = P_cx - (P_cx H_x^T + P_cc H_c^T) K^T,

    and P_cc unchanged: the optimal gain of x with the gain of c held at zero (the joint
    Joseph-form update with K_c = 0).

    Parameters
    ----------
    x : (n,) ndarray
        Estimated state's prior mean.
    P : (n, n) ndarray
        Its covariance.
    P_cx : (n_c, n) ndarray
        Cross-covariance of the consider states with x.
    P_cc : (n_c, n_c) ndarray
        Consider states' covariance.
    r : (m,) ndarray
        Innovation z - h(x, c) (angles wrapped).
    H_x : (m, n) ndarray
        Jacobian of h with respect to x.
    H_c : (m, n_c) ndarray
        Jacobian of h with respect to c.
    R : (m, m) ndarray
        Measurement-noise covariance.

    Returns
    -------
    x : (n,) ndarray
    P : (n, n) ndarray
        Symmetrized.
    P_cx : (n_c, n) ndarray

    References
    ----------
    D. Simon, *Optimal State Estimation* (2006), Section 7.4; Stone Soup
    ``SchmidtKalmanUpdater``.
    """
    PH_x = P @ H_x.T + P_cx.T @ H_c.T  # cov(e_x, r)
    PH_c = P_cx @ H_x.T + P_cc @ H_c.T  # cov(e_c, r)
    S = H_x @ PH_x + H_c @ PH_c + R
    S = 0.5 * (S + S.T)
    K = np.linalg.solve(S, PH_x.T).T  # K = cov(e_x, r) S^-1
    x = x + K @ r
    P = P - K @ S @ K.T
    P_cx = P_cx - PH_c @ K.T
    return x, 0.5 * (P + P.T), P_cx


def target_update(
    tx: npt.NDArray[np.float64],
    tP: npt.NDArray[np.float64],
    robot_x: npt.NDArray[np.float64],
    robot_P: npt.NDArray[np.float64],
    targets: Sequence[npt.NDArray[np.float64]],
    sensors: Sequence[meas.Sensor],
    cross: npt.ArrayLike | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Schmidt update of the target with every robot's target measurement, stacked.

    Robot i measures z_i = h(p_T - p_i) + v_i from its fused position p_i, so the innovation
    r_i = z_i - h(x_T, p_i) ~ H e_T - H e_Ri + v_i: H_T = [H, 0] on the target, H_R = -H on
    robot i's position (:func:`schmidt_update` with the robots as consider states). Each
    measurement's noise is R_i + R2_i, R2_i the :func:`second_order_noise` of the relative
    position, whose covariance is P_TT,pp + P_ii,pp - P_iT,pp - P_Ti,pp.

    Parameters
    ----------
    tx : (n_T,) ndarray
        Target prior mean (position first).
    tP : (n_T, n_T) ndarray
        Target prior covariance P_TT.
    robot_x : (N, 3) ndarray
        Fused robot poses.
    robot_P : (3N, 3N) ndarray
        Their joint covariance P_RR.
    targets : sequence of (m_i,) ndarray, length N
        Robot i's target measurement (size 0: none).
    sensors : sequence of Sensor, length N
        Robot i's target sensor.
    cross : (3N, n_T) ndarray, optional
        P_RT (None: zero, the target independent of the robots).

    Returns
    -------
    tx : (n_T,) ndarray
    tP : (n_T, n_T) ndarray
    cross : (3N, n_T) ndarray
        The updated P_RT (a new array).

    References
    ----------
    Chapter 3, Eq. (3.19); D. Simon (2006), Section 7.4.
    """
    n_R = robot_P.shape[0]
    C = np.zeros((n_R, tx.size)) if cross is None else np.asarray(cross, dtype=float)
    # All robots at once (at 20 robots a loop of the per-measurement functions took most of
    # the fusion center's step); the same formulas, in the same order, as those functions.
    sel = [i for i, z in enumerate(targets) if z.size]
    if not sel:
        return tx, tP, C
    idx = np.array(sel, dtype=np.int64)
    d = tx[:2] - robot_x[idx, :2]  # p_T - p_S, (k, 2)
    ranges = np.hypot(d[:, 0], d[:, 1])  # the predicted range (meas.measure)
    keep = ~(ranges < 1e-9)  # a robot on the target measures nothing
    if not keep.all():
        idx, d, ranges = idx[keep], d[keep], ranges[keep]
        if not idx.size:
            return tx, tP, C
    if not np.isfinite(d).all():
        raise ValueError(f"positions must be finite, got {tx[:2]!r} and {robot_x[idx, :2]!r}")
    has_r = np.empty(idx.size, dtype=bool)
    has_b = np.empty(idx.size, dtype=bool)
    var = np.zeros((idx.size, 2))  # sigma_d^2, sigma_theta^2 of the present modalities
    z = np.zeros((idx.size, 2))
    for a, i in enumerate(idx.tolist()):
        sensor, zi = sensors[i], targets[i]
        meas._check_sensor(sensor)
        if zi.shape != (sensor.dim,):
            raise ValueError(f"targets[{i}] must have shape ({sensor.dim},), got {zi.shape}")
        has_r[a], has_b[a] = sensor.sigma_d is not None, sensor.sigma_theta is not None
        if has_r[a]:
            var[a, 0] = sensor.sigma_d**2
        if has_b[a]:
            var[a, 1] = sensor.sigma_theta**2
        z[a, : zi.size] = zi
        if not has_r[a]:  # a bearing-only measurement: its one value is the bearing
            z[a, 1] = zi[0]
    dx, dy = d[:, 0], d[:, 1]
    n2 = dx * dx + dy * dy
    n1 = np.sqrt(n2)
    # rows of the Jacobian w.r.t. the target position (meas.jacobian): range, bearing
    Hr = d / n1[:, None]
    Hb = np.column_stack([-dy, dx]) / n2[:, None]
    res_r = z[:, 0] - ranges
    res_b = np.asarray(wrap_angle(z[:, 1] - np.arctan2(dy, dx)))
    # second_order_noise of each relative position, its covariance
    # P_TT,pp + P_ii,pp - P_iT,pp - P_Ti,pp
    rows3 = 3 * idx
    Pii = robot_P[rows3[:, None, None] + np.arange(2)[:, None], rows3[:, None, None] + np.arange(2)]
    Ci = C[rows3[:, None] + np.arange(2), :2]  # (k, 2, 2): C[b, a]
    Pd = tP[:2, :2] + Pii - Ci - Ci.transpose(0, 2, 1)
    P4 = (Pd[:, 0, 0], Pd[:, 0, 1], Pd[:, 1, 0], Pd[:, 1, 1])
    R_rr, R_rb, R_bb = _second_order_terms(dx, dy, n2, n2 * n1, P4)
    # the stacked rows: robot by robot, its range first, then its bearing
    m_i = has_r.astype(np.int64) + has_b
    first = np.cumsum(m_i) - m_i
    m = int(m_i.sum())
    ir, ib = first[has_r], first[has_b] + has_r[has_b]
    H_T = np.zeros((m, tx.size))
    H_T[ir, :2], H_T[ib, :2] = Hr[has_r], Hb[has_b]
    H_R = np.zeros((m, n_R))
    cols = rows3[:, None] + np.arange(2)
    H_R[ir[:, None], cols[has_r]] = -Hr[has_r]
    H_R[ib[:, None], cols[has_b]] = -Hb[has_b]
    r = np.empty(m)
    r[ir], r[ib] = res_r[has_r], res_b[has_b]
    R = np.zeros((m, m))
    R[ir, ir] = var[has_r, 0] + R_rr[has_r]
    R[ib, ib] = var[has_b, 1] + R_bb[has_b]
    both = has_r & has_b
    R[first[both], first[both] + 1] = R[first[both] + 1, first[both]] = R_rb[both]
    return schmidt_update(tx, tP, C, robot_P, r, H_T, H_R, R)


def correlated_update(
    tx: npt.NDArray[np.float64],
    tP: npt.NDArray[np.float64],
    cross: npt.NDArray[np.float64],
    P_prior: npt.NDArray[np.float64],
    P_post: npt.NDArray[np.float64],
    dx: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The target after a robots-only update (the CL update), through its correlation.

    A measurement of the robots alone leaves p(T | R) unchanged, so with
    A = P_TR P_RR^-1 (P_RR the robots' prior covariance):

        x_T += A dx,   P_TT += A (P_RR^+ - P_RR) A^T,   P_TR = A P_RR^+,

    dx = x_R^+ - x_R the robots' update: the target part of the joint Gaussian update.

    Parameters
    ----------
    tx : (n_T,) ndarray
    tP : (n_T, n_T) ndarray
    cross : (n_R, n_T) ndarray
        P_RT before the update.
    P_prior : (n_R, n_R) ndarray
        P_RR before the update.
    P_post : (n_R, n_R) ndarray
        P_RR^+ after it.
    dx : (n_R,) ndarray
        x_R^+ - x_R (angles wrapped).

    Returns
    -------
    tx, tP, cross : the target's mean, covariance (symmetrized) and the new P_RT.

    References
    ----------
    Chapter 5 (the CL update); the conditional Gaussian, e.g. D. Simon (2006), Section 7.4.
    """
    At = np.linalg.solve(P_prior, cross)  # A^T = P_RR^-1 P_RT
    tx = tx + At.T @ dx
    tP = tP - cross.T @ At + At.T @ P_post @ At
    return tx, 0.5 * (tP + tP.T), P_post @ At


def propagate_cross(
    cross: npt.NDArray[np.float64], Phis: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """P_RT through the robots' propagation: P_iT <- Phi_i P_iT for each robot's block.

    Parameters
    ----------
    cross : (3N, n_T) ndarray
    Phis : (N, 3, 3) ndarray
        Each robot's state transition since the last update.

    Returns
    -------
    (3N, n_T) ndarray
    """
    N = len(Phis)
    n_T = cross.shape[1]
    return (Phis @ cross.reshape(N, 3, n_T)).reshape(3 * N, n_T)


def predict(
    tx: npt.ArrayLike,
    tP: npt.ArrayLike,
    cross: npt.NDArray[np.float64],
    Phi: npt.NDArray[np.float64],
    Q: npt.ArrayLike,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The target's prediction with its cross-covariance: x = Phi x, P = Phi P Phi^T + Q
    (Eqs. 3.3-3.4), P_RT <- P_RT Phi^T.

    Returns
    -------
    x_pred : (n_T,) ndarray
    P_pred : (n_T, n_T) ndarray
    cross : (n_R, n_T) ndarray
    """
    x_pred, P_pred = ekf.predict(tx, tP, Phi, Q)
    return x_pred, P_pred, cross @ Phi.T
