"""Single-sensor optimal motion, Section 3.5 and Algorithm 1 of Chapter 3.

The problem (Pi_8 in the frame of Lemma 7; Pi_3 with M = 1 in the relative frame):

    minimize tr((P^{-1} + kappa_d/sigma_d^2 p p^T/p^T p + kappa_theta/sigma_theta^2
                 J p p^T J^T/(p^T p)^2)^{-1})
    subject to ||p - c|| <= r, ||p|| >= rho  (and ||p - o_j|| >= R_j for circular obstacles).

By Lemma 13 the optimum lies on the part Theta of the feasible set's boundary that faces the
target; on each boundary circle it is a critical point of the objective along that circle
(companion-matrix roots, see :mod:`activesense.tracking.stationary`, or the closed forms the
dissertation gives), or an end of an arc (an intersection of two circles). Algorithm 1 splits
the cases by the geometry of c, r and rho; every case is solved here.

Backends: ``backend="numba"`` (the default) runs the compiled Algorithm 1 of
:mod:`activesense.tracking._kernel`, the same code GSR's compiled ring calls on each turn;
``backend="numpy"`` runs :func:`_solve_single_numpy` below, the numpy reference the kernel is
tested against. The kernel has no obstacles: with obstacles the numpy path runs whatever the
backend, and ``return_info`` reports ``backend="numpy"``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from activesense._compile import Backend, check_backend
from activesense.estimation.measurement import Sensor
from activesense.tracking.information import check_prior_cov
from activesense.tracking.stationary import critical_points_on_circle, objective_at

#: Case labels of Algorithm 1 (Figure 3.6) and of the extensions.
CASES = ("I", "II", "III", "IV", "r=0", "obstacles", "infeasible")

#: A point (x, y) and the circular obstacles (ox, oy, R) of the scalar path.
_Point = tuple[float, float]
_Obstacles = tuple[tuple[float, float, float], ...]

_TIE = 1e-9  # relative tolerance of objective ties (Remark 15, Appendix A.11 tie-breaks)


def case_of(c_norm: float, r: float, rho: float) -> str:
    """The case of Algorithm 1 for ||c||, r, rho (Figure 3.6).

    Returns
    -------
    str
        "I" (rho <= ||c|| - r), "II" (sqrt(||c||^2 - r^2) <= rho < ||c|| + r),
        "III" (||c|| - r < rho < sqrt(||c||^2 - r^2)), "IV" (||c|| + r <= rho, empty set), or
        "r=0" (the robot cannot move).

    References
    ----------
    Chapter 3, Sections 3.5.1-3.5.4, Algorithm 1.
    """
    if r <= 0.0:
        return "r=0"
    if rho <= c_norm - r:
        return "I"
    if rho >= c_norm + r:
        return "IV"
    if rho * rho >= c_norm * c_norm - r * r:
        return "II"
    return "III"


def _validate_single(
    c: npt.ArrayLike, r: float, rho: float, name_c: str = "c"
) -> tuple[npt.NDArray[np.float64], float, float]:
    c = np.asarray(c, dtype=float)
    if c.shape != (2,):
        raise ValueError(f"{name_c} must have shape (2,), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError(f"{name_c} must be finite, got {c.tolist()}")
    r = float(r)
    rho = float(rho)
    if not math.isfinite(r) or r < 0.0:
        raise ValueError(f"r must be finite and non-negative, got {r!r}")
    if not math.isfinite(rho) or rho < 0.0:
        raise ValueError(f"rho must be finite and non-negative, got {rho!r}")
    return c, r, rho


def _validate_obstacles(obstacles: Iterable[tuple[npt.ArrayLike, float]]) -> _Obstacles:
    out: list[tuple[float, float, float]] = []
    for j, ob in enumerate(obstacles):
        try:
            center, radius = ob
        except (TypeError, ValueError):
            raise ValueError(f"obstacles[{j}] must be (center (2,), radius), got {ob!r}") from None
        center = np.asarray(center, dtype=float)
        radius = float(radius)
        if center.shape != (2,) or not np.all(np.isfinite(center)):
            raise ValueError(f"obstacles[{j}] center must be a finite (2,) array, got {center!r}")
        if not math.isfinite(radius) or radius <= 0.0:
            raise ValueError(f"obstacles[{j}] radius must be positive and finite, got {radius!r}")
        out.append((float(center[0]), float(center[1]), radius))
    return tuple(out)


def optimal_single(
    prior_cov: npt.ArrayLike,
    c: npt.ArrayLike,
    r: float,
    rho: float,
    sensor: Sensor,
    obstacles: Sequence[tuple[npt.ArrayLike, float]] = (),
    return_info: bool = False,
    backend: Backend = "numba",
) -> npt.NDArray[np.float64] | tuple[npt.NDArray[np.float64], dict[str, Any]]:
    """Globally optimal next relative position of one sensor, Algorithm 1.

    Parameters
    ----------
    prior_cov : (2, 2) ndarray
        The (conditional) prior position covariance, any symmetric positive-definite matrix
        (Lemma 7's rotation is applied inside) [m^2].
    c : (2,) ndarray
        Center of the reachable disk relative to the predicted target,
        c = p_S(k) - p_T(k+1|k) [m].
    r : float
        Reach v_max dt [m], non-negative; as Eq. (3.27) defines it, values above ||c|| are
        taken as ||c||. r = 0 leaves the sensor at c.
    rho : float
        Minimum distance to the predicted target [m], non-negative.
    sensor : Sensor
        Its modalities and noise (kappa_d, kappa_theta, sigma_d, sigma_theta).
    obstacles : sequence of (center (2,), radius)
        Circular obstacles in the same relative frame (Section 3.5.6); the sensor must stay
        outside each.
    return_info : bool
        Also return a dict: ``case`` (see :data:`CASES`), ``objective`` (the minimum),
        ``fallback`` (True when the feasible set is empty and the Case IV rule was applied),
        ``backend`` (the one that ran: "numpy" with obstacles, see the module docstring).
    backend : {"numba", "numpy"}
        The compiled kernel or the numpy reference (module docstring).

    Returns
    -------
    p : (2,) ndarray
        p = p_S(k+1) - p_T(k+1|k) minimizing tr(Eq. (3.26)) subject to ||p - c|| <= r,
        ||p|| >= rho (and the obstacles). Ties (Remark 15, Appendix A.11, lambda1 = lambda2)
        go to the point nearest the target, then nearest c (points D and G of Figure 3.6).
        Empty feasible set (Case IV): D' = c (||c|| + r) / ||c||, the farthest reachable
        point from the target.
    info : dict, only if return_info

    Raises
    ------
    ValueError
        prior_cov not symmetric positive definite or not finite; c not a finite (2,) vector;
        r or rho negative or not finite; sensor not a Sensor; a malformed obstacle; backend
        not "numba" or "numpy".

    References
    ----------
    Chapter 3, Section 3.5 (Lemmas 7 and 13, Cases I-IV, Remark 15), Section 3.5.6,
    Algorithm 1, Appendix A.1-A.11.
    """
    backend = check_backend(backend)
    P = check_prior_cov(prior_cov)
    cv, r, rho = _validate_single(c, r, rho)
    if not isinstance(sensor, Sensor):
        raise ValueError(f"sensor must be a Sensor with at least one modality, got {sensor!r}")
    obs = _validate_obstacles(obstacles)
    x, y, case, fval, fallback = solve_single(
        float(P[0, 0]),
        float(P[0, 1]),
        float(P[1, 1]),
        float(cv[0]),
        float(cv[1]),
        r,
        rho,
        sensor.info_d,
        sensor.info_theta,
        obs,
        backend,
    )
    p = np.array([x, y])
    if return_info:
        ran = "numpy" if obs else backend
        return p, {"case": case, "objective": fval, "fallback": fallback, "backend": ran}
    return p


def _eig_info(p11: float, p12: float, p22: float) -> tuple[float, float, float, float, bool]:
    """Lemma 7: P^{-1} = C(phi0) diag(l1, l2) C(-phi0), l1 <= l2 (lambda1 >= lambda2)."""
    tr = p11 + p22
    half_diff = 0.5 * (p11 - p22)
    rad = math.hypot(half_diff, p12)
    lam1 = 0.5 * tr + rad  # largest covariance eigenvalue
    det = p11 * p22 - p12 * p12
    lam2 = det / lam1  # accurate for the smaller one
    phi0 = 0.5 * math.atan2(p12, half_diff) if rad > 0.0 else 0.0
    return 1.0 / lam1, 1.0 / lam2, math.cos(phi0), math.sin(phi0), rad <= 1e-12 * tr


@functools.cache
def _kernel_module() -> Any:
    """The compiled kernels' module, imported on first use (numba) and kept: an import
    statement per call costs a Python frame of importlib's every turn of the ring
    (docs/cpu.md)."""
    from activesense.tracking import _kernel

    return _kernel


def solve_single(
    p11: float,
    p12: float,
    p22: float,
    c1: float,
    c2: float,
    r: float,
    rho: float,
    a: float,
    b: float,
    obstacles: tuple[tuple[float, float, float], ...] = (),
    backend: Backend = "numba",
) -> tuple[float, float, str, float, bool]:
    """Algorithm 1 on validated scalars (the fast path of :func:`optimal_single`).

    ``backend="numba"`` without obstacles: the compiled kernel
    (:func:`activesense.tracking._kernel.single`); ``backend="numpy"``, or any obstacles:
    the numpy reference :func:`_solve_single_numpy`. Arguments and returns as
    :func:`_solve_single_numpy`; ValueError for another backend.
    """
    if check_backend(backend) == "numpy" or obstacles:
        return _solve_single_numpy(p11, p12, p22, c1, c2, r, rho, a, b, obstacles)
    _kernel = _kernel_module()
    # floats: another argument type would compile (and cache) another specialization
    c1 = float(c1)
    c2 = float(c2)
    x, y, case, fval = _kernel.single(
        float(p11),
        float(p12),
        float(p22),
        c1,
        c2,
        math.hypot(c1, c2),
        float(r),
        float(rho),
        float(a),
        float(b),
    )
    return x, y, _kernel.CASE_NAMES[case], fval, False


def _solve_single_numpy(
    p11: float,
    p12: float,
    p22: float,
    c1: float,
    c2: float,
    r: float,
    rho: float,
    a: float,
    b: float,
    obstacles: _Obstacles = (),
) -> tuple[float, float, str, float, bool]:
    """Algorithm 1 on validated scalars, in Python and numpy (the reference implementation).

    Parameters
    ----------
    p11, p12, p22 : float
        Entries of the symmetric positive-definite prior covariance.
    c1, c2 : float
        Disk center relative to the predicted target.
    r, rho : float
        Reach and minimum distance (non-negative).
    a, b : float
        kappa_d/sigma_d^2 and kappa_theta/sigma_theta^2 (not both zero).
    obstacles : tuple of (ox, oy, R)

    Returns
    -------
    x, y : float
        The optimal relative position p.
    case : str
    objective : float
    fallback : bool

    References
    ----------
    Chapter 3, Algorithm 1.
    """
    l1, l2, co, si, equal = _eig_info(p11, p12, p22)
    # s = C(-phi0) p (Lemma 7)
    sc1 = co * c1 + si * c2
    sc2 = -si * c1 + co * c2
    cn = math.hypot(c1, c2)
    if r > cn:
        r = cn  # Eq. (3.27): r = min(v_max dt, ||p_S(k) - p_T(k+1|k)||)
    fallback = False
    if obstacles:
        ob = tuple((co * ox + si * oy, -si * ox + co * oy, R) for ox, oy, R in obstacles)
        case = "obstacles"
        res = _solve_generic(sc1, sc2, r, rho, l1, l2, a, b, equal, ob)
        if res is None:
            case, fallback = "infeasible", True
            sx, sy = _d_prime(sc1, sc2, cn, r)
        else:
            sx, sy = res
    else:
        case = case_of(cn, r, rho)
        if case in ("r=0", "IV"):  # rotation-free points: computed in the p frame, exactly
            x, y = _d_prime(c1, c2, cn, r)
            return x, y, case, objective_at(co * x + si * y, -si * x + co * y, l1, l2, a, b), False
        sx, sy = _solve_cases(case, sc1, sc2, cn, r, rho, l1, l2, a, b, equal)
    fval = objective_at(sx, sy, l1, l2, a, b)
    return co * sx - si * sy, si * sx + co * sy, case, fval, fallback


def _d_prime(c1: float, c2: float, cn: float, r: float) -> _Point:
    if cn == 0.0:
        return c1, c2
    k = (cn + r) / cn
    return c1 * k, c2 * k


def _pick(
    cands: Sequence[_Point], c1: float, c2: float, l1: float, l2: float, a: float, b: float
) -> _Point | None:
    """The candidate of least objective; ties to the one nearest the target, then to c."""
    best = math.inf
    fs: list[float] = []
    for x, y in cands:
        f = objective_at(x, y, l1, l2, a, b)
        if f != f:  # nan
            f = math.inf
        fs.append(f)
        if f < best:
            best = f
    if best == math.inf:
        return None
    lim = best + _TIE * abs(best)
    tie = [q for q, f in zip(cands, fs, strict=True) if f <= lim]
    if len(tie) == 1:
        return tie[0]
    ns = [math.hypot(x, y) for x, y in tie]
    nmin = min(ns)
    lim = nmin + _TIE * (1.0 + max(ns))
    near = [q for q, n in zip(tie, ns, strict=True) if n <= lim]
    return min(near, key=lambda q: math.hypot(q[0] - c1, q[1] - c2))


def _tangent_points(c1: float, c2: float, cn: float, r: float) -> list[_Point]:
    """A and B of Eq. (3.70) (tangent points from the origin to ||s - c|| = r)."""
    tau = math.sqrt(max(cn * cn - r * r, 0.0))
    phic = math.atan2(c2, c1)
    om = math.asin(min(1.0, r / cn))
    return [
        (tau * math.cos(phic - om), tau * math.sin(phic - om)),
        (tau * math.cos(phic + om), tau * math.sin(phic + om)),
    ]


def _disk_circle_points(
    c1: float,
    c2: float,
    cn: float,
    r: float,
    l1: float,
    l2: float,
    a: float,
    b: float,
    equal: bool,
    tmax: float = math.inf,
) -> list[_Point]:
    """Critical points of f0 on the circle ||s - c|| = r (Case I, Section 3.5.1), as a list.

    Always contains D (nearest the target) and D' (farthest), the tie-break points.
    """
    ux, uy = c1 / cn, c2 / cn
    D = (c1 - r * ux, c2 - r * uy)
    Dp = (c1 + r * ux, c2 + r * uy)
    if equal:  # Appendix A.7: c2 x - c1 y = 0, the points D and D'
        return [D, Dp]
    if b == 0.0:  # distance-only, Eqs. (3.67)-(3.70): A, B, I, I', J, J'
        pts = [D, Dp] + (_tangent_points(c1, c2, cn, r) if cn > r else [])
        if abs(c2) <= r:  # I, I'
            q = math.sqrt(r * r - c2 * c2)
            pts += [(c1 - q, 0.0), (c1 + q, 0.0)]
        if abs(c1) <= r:  # J, J'
            q = math.sqrt(r * r - c1 * c1)
            pts += [(0.0, c2 - q), (0.0, c2 + q)]
        return pts
    pts, _ = critical_points_on_circle(c1, c2, r, l1, l2, a, b, tmax)  # Eqs. (3.59)-(3.66)
    return pts


def _rho_circle_points(c1: float, c2: float, cn: float, rho: float) -> list[_Point]:
    """Critical points on ||s|| = rho (Case II, Eq. (3.75)) and G (Remark 15)."""
    g = rho / cn
    return [(rho, 0.0), (-rho, 0.0), (0.0, rho), (0.0, -rho), (c1 * g, c2 * g)]


def _e_f(c1: float, c2: float, cn: float, r: float, rho: float) -> list[_Point]:
    """Intersections E, F of ||s - c|| = r and ||s|| = rho, Eq. (3.78)."""
    cw = (rho * rho + cn * cn - r * r) / (2.0 * rho * cn)
    w = math.acos(max(-1.0, min(1.0, cw)))
    phic = math.atan2(c2, c1)
    return [
        (rho * math.cos(phic - w), rho * math.sin(phic - w)),
        (rho * math.cos(phic + w), rho * math.sin(phic + w)),
    ]


def _arc_tmax(r: float, cn: float) -> float:
    """tan(beta / 2) (slightly widened) for the arc ADB, cos(beta) = r / ||c||."""
    beta = math.acos(min(1.0, r / cn))
    return math.tan(0.5 * min(beta + 1e-6, math.pi - 1e-9)) * (1.0 + 1e-9) + 1e-12


def _solve_cases(
    case: str,
    c1: float,
    c2: float,
    cn: float,
    r: float,
    rho: float,
    l1: float,
    l2: float,
    a: float,
    b: float,
    equal: bool,
) -> _Point:
    tol = 1e-10 * (cn + r + rho)
    if case == "I":
        if equal:  # Section 3.5.1, lambda1 = lambda2: s = D
            k = (cn - r) / cn
            return c1 * k, c2 * k
        # Theta is the arc ADB: |phi| <= beta about D, cos(beta) = r / ||c|| (Figure 3.6(a))
        tmax = _arc_tmax(r, cn)
        cands = _disk_circle_points(c1, c2, cn, r, l1, l2, a, b, equal, tmax)
        res = _pick(cands, c1, c2, l1, l2, a, b)
        if res is None:  # only when rho = 0 and the disk touches the target
            k = (cn - r) / cn
            return c1 * k, c2 * k
        return res
    # Cases II and III: the collision circle's critical points (Eq. (3.75)) inside the disk,
    # E and F (Eq. (3.78)), G for the ties of Remark 15 / Appendix A.11.
    r_tol = r + tol
    cands = [
        q for q in _rho_circle_points(c1, c2, cn, rho) if math.hypot(q[0] - c1, q[1] - c2) <= r_tol
    ]
    cands += _e_f(c1, c2, cn, r, rho)
    if case == "III":  # Section 3.5.3: the disk circle's critical points on Theta_1, Theta_2
        rho_tol = rho - tol
        disk = _disk_circle_points(c1, c2, cn, r, l1, l2, a, b, equal, _arc_tmax(r, cn))
        disk += _tangent_points(c1, c2, cn, r)
        cands += [q for q in disk if math.hypot(q[0], q[1]) >= rho_tol]
    res = _pick(cands, c1, c2, l1, l2, a, b)
    return res if res is not None else cands[-1]


def _circle_intersections(
    x1: float, y1: float, r1: float, x2: float, y2: float, r2: float
) -> list[_Point]:
    dx, dy = x2 - x1, y2 - y1
    d = math.hypot(dx, dy)
    if d == 0.0 or d > r1 + r2 or d < abs(r1 - r2):
        return []
    aa = (r1 * r1 - r2 * r2 + d * d) / (2.0 * d)
    h2 = r1 * r1 - aa * aa
    h = math.sqrt(max(h2, 0.0))
    mx, my = x1 + aa * dx / d, y1 + aa * dy / d
    return [(mx - h * dy / d, my + h * dx / d), (mx + h * dy / d, my - h * dx / d)]


def _generic_circle_points(
    m1: float, m2: float, R: float, l1: float, l2: float, a: float, b: float, equal: bool
) -> list[_Point]:
    """Critical points on any circle (obstacles, Section 3.5.6), as a list."""
    mn = math.hypot(m1, m2)
    if mn == 0.0:
        return _rho_circle_points(1.0, 0.0, 1.0, R)
    if (equal or b == 0.0) and R < mn:
        return _disk_circle_points(m1, m2, mn, R, l1, l2, a, b, equal)
    pts, _ = critical_points_on_circle(m1, m2, R, l1, l2, a, b)
    return pts


def _feasible_mask(
    X: npt.NDArray[np.float64],
    Y: npt.NDArray[np.float64],
    c1: float,
    c2: float,
    r: float,
    rho: float,
    obstacles: _Obstacles,
    tol: float,
) -> npt.NDArray[np.bool_]:
    ok = (np.hypot(X - c1, Y - c2) <= r + tol) & (np.hypot(X, Y) >= rho - tol)
    for ox, oy, R in obstacles:
        ok &= np.hypot(X - ox, Y - oy) >= R - tol
    return ok


def _boundary_candidates(
    c1: float, c2: float, r: float, rho: float, obstacles: _Obstacles, extra: Iterable[_Point]
) -> list[_Point]:
    """Candidate set of Section 3.5.6: critical points on every circle and all intersections."""
    circles = [(c1, c2, r)]
    if rho > 0.0:
        circles.append((0.0, 0.0, rho))
    circles += list(obstacles)
    pts = list(extra)
    for i in range(len(circles)):
        for j in range(i + 1, len(circles)):
            pts += _circle_intersections(*circles[i], *circles[j])
    return pts


def _solve_generic(
    c1: float,
    c2: float,
    r: float,
    rho: float,
    l1: float,
    l2: float,
    a: float,
    b: float,
    equal: bool,
    obstacles: _Obstacles,
) -> _Point | None:
    cn = math.hypot(c1, c2)
    if r == 0.0:
        ok = _feasible_mask(np.array([c1]), np.array([c2]), c1, c2, 0.0, rho, obstacles, 0.0)
        return (c1, c2) if ok[0] else None
    extra = _generic_circle_points(c1, c2, r, l1, l2, a, b, equal)
    if rho > 0.0:
        extra += _rho_circle_points(c1, c2, cn, rho)
    for ox, oy, R in obstacles:
        extra += _generic_circle_points(ox, oy, R, l1, l2, a, b, equal)
        # nearest to c on the obstacle (least motion, for ties)
        on = math.hypot(c1 - ox, c2 - oy)
        if on > 0.0:
            extra.append((ox + R * (c1 - ox) / on, oy + R * (c2 - oy) / on))
    pts = _boundary_candidates(c1, c2, r, rho, obstacles, extra)
    P = np.array(pts)
    tol = 1e-9 * (cn + r + rho + 1.0)
    ok = _feasible_mask(P[:, 0], P[:, 1], c1, c2, r, rho, obstacles, tol)
    if not np.any(ok):
        return None
    return _pick([pts[i] for i in np.nonzero(ok)[0]], c1, c2, l1, l2, a, b)


def nearest_feasible(
    c: npt.ArrayLike,
    r: float,
    rho: float,
    obstacles: Sequence[tuple[npt.ArrayLike, float]] = (),
) -> npt.NDArray[np.float64]:
    """The feasible point nearest the predicted target (Remark 6: a sensor that sees nothing).

    Parameters
    ----------
    c : (2,) ndarray
        Disk center relative to the predicted target [m].
    r, rho : float
        Reach (clipped to ||c||, Eq. (3.27)) and minimum distance [m].
    obstacles : sequence of (center (2,), radius)

    Returns
    -------
    (2,) ndarray
        argmin ||p|| over ||p - c|| <= r, ||p|| >= rho (and the obstacles); ties to the point
        nearest c (G of Figure 3.6); empty set: D' (Case IV).

    References
    ----------
    Chapter 3, Remark 6, Section 3.5.4.
    """
    c, r, rho = _validate_single(c, r, rho)
    obs = _validate_obstacles(obstacles)
    return np.array(_nearest(c[0], c[1], r, rho, obs))


def _nearest(c1: float, c2: float, r: float, rho: float, obstacles: _Obstacles = ()) -> _Point:
    cn = math.hypot(c1, c2)
    r = min(r, cn)
    if cn == 0.0 or r == 0.0:
        return c1, c2
    if not obstacles:
        if cn - r >= rho:
            k = (cn - r) / cn
        elif rho < cn + r:
            k = rho / cn
        else:
            k = (cn + r) / cn
        return c1 * k, c2 * k
    ux, uy = c1 / cn, c2 / cn
    extra = [(c1 - r * ux, c2 - r * uy), (c1 + r * ux, c2 + r * uy), (rho * ux, rho * uy)]
    for ox, oy, R in obstacles:
        on = math.hypot(ox, oy)
        if on > 0.0:
            extra += [(ox - R * ox / on, oy - R * oy / on), (ox + R * ox / on, oy + R * oy / on)]
    pts = np.array(_boundary_candidates(c1, c2, r, rho, obstacles, extra))
    tol = 1e-9 * (cn + r + rho + 1.0)
    ok = _feasible_mask(pts[:, 0], pts[:, 1], c1, c2, r, rho, obstacles, tol)
    if not np.any(ok):
        return _d_prime(c1, c2, cn, r)
    P = pts[ok]
    n = np.hypot(P[:, 0], P[:, 1])
    near = n <= n.min() + 1e-9 * (1.0 + n.min())
    P = P[near]
    i = np.argmin(np.hypot(P[:, 0] - c1, P[:, 1] - c2))
    return float(P[i, 0]), float(P[i, 1])
