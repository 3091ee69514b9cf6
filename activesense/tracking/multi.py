"""Multi-sensor one-step motion: GSR (Algorithm 2) and the baselines of Section 3.7.

GSR's sweeps run in the compiled kernel of :mod:`activesense.tracking._kernel` (numba,
``backend="numba"``) or in :func:`_gsr_ring_numpy`, the numpy reference ring
(``backend="numpy"``, and any input with obstacles, which the kernel has not).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal, overload

import numpy as np
import numpy.typing as npt

from activesense._compile import Backend, check_backend
from activesense.estimation.measurement import Sensor
from activesense.tracking.geometry import project_feasible, theta_grid, theta_random
from activesense.tracking.information import (
    _gradient,
    _information,
    _inv2,
    check_prior_cov,
    sensor_weights,
)
from activesense.tracking.single import (
    _nearest,
    _solve_single_numpy,
    _validate_obstacles,
)


def gsr_converged(prev_obj: float, obj: float, rtol: float) -> bool:
    """The stopping rule of Algorithm 2: the objective changed by less than ``rtol``.

    Parameters
    ----------
    prev_obj : float
        Objective (trace of Eq. (3.33)) after the previous sweep (or at the start, s_i = c_i).
    obj : float
        Objective after this sweep.
    rtol : float
        Relative change that counts as converged (0.01: "less than 1%").

    Returns
    -------
    bool
        |prev_obj - obj| < rtol |prev_obj| (or no change at all).

    References
    ----------
    Chapter 3, Section 3.6 and Algorithm 2 (line 7).
    """
    d = abs(prev_obj - obj)
    return d == 0.0 or d < rtol * abs(prev_obj)


def _check_team(
    prior_cov: npt.ArrayLike,
    cs: npt.ArrayLike,
    rs: npt.ArrayLike,
    rhos: npt.ArrayLike,
    sensors: Sequence[Sensor | None],
) -> tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
]:
    P = check_prior_cov(prior_cov)
    cs = np.asarray(cs, dtype=float)
    if cs.ndim != 2 or cs.shape[1] != 2:
        raise ValueError(f"cs must have shape (M, 2), got {cs.shape}")
    M = cs.shape[0]
    # array methods (.all(), .any()) rather than np.all / np.any: the same checks, with less
    # per-call overhead on these small arrays
    if not np.isfinite(cs).all():
        raise ValueError(f"cs must be finite, got {cs.tolist()}")
    rs = np.broadcast_to(np.asarray(rs, dtype=float), (M,)).copy()
    rhos = np.broadcast_to(np.asarray(rhos, dtype=float), (M,)).copy()
    if not np.isfinite(rs).all() or (rs < 0).any():
        raise ValueError(f"rs must be finite and non-negative, got {rs.tolist()}")
    if not np.isfinite(rhos).all() or (rhos < 0).any():
        raise ValueError(f"rhos must be finite and non-negative, got {rhos.tolist()}")
    if len(sensors) != M:
        raise ValueError(f"sensors has {len(sensors)} entries, cs has {M} rows")
    a, b = sensor_weights(sensors)
    cn = np.hypot(cs[:, 0], cs[:, 1])
    # a new name: np.minimum's result is untyped, and rs is declared array_like
    rs_clipped: npt.NDArray[np.float64] = np.minimum(rs, cn)  # Eq. (3.27)
    return P, cs, rs_clipped, rhos, a, b


@overload
def gsr(
    prior_cov: npt.ArrayLike,
    cs: npt.ArrayLike,
    rs: npt.ArrayLike,
    rhos: npt.ArrayLike,
    sensors: Sequence[Sensor | None],
    max_sweeps: int = 4,
    rtol: float = 0.01,
    obstacles: Sequence[tuple[npt.ArrayLike, float]] = (),
    return_info: Literal[False] = False,
    backend: Backend = "numba",
) -> npt.NDArray[np.float64]: ...


@overload
def gsr(
    prior_cov: npt.ArrayLike,
    cs: npt.ArrayLike,
    rs: npt.ArrayLike,
    rhos: npt.ArrayLike,
    sensors: Sequence[Sensor | None],
    max_sweeps: int = 4,
    rtol: float = 0.01,
    obstacles: Sequence[tuple[npt.ArrayLike, float]] = (),
    *,
    return_info: Literal[True],
    backend: Backend = "numba",
) -> tuple[npt.NDArray[np.float64], dict[str, Any]]: ...


@overload
def gsr(
    prior_cov: npt.ArrayLike,
    cs: npt.ArrayLike,
    rs: npt.ArrayLike,
    rhos: npt.ArrayLike,
    sensors: Sequence[Sensor | None],
    max_sweeps: int = 4,
    rtol: float = 0.01,
    obstacles: Sequence[tuple[npt.ArrayLike, float]] = (),
    return_info: bool = False,
    backend: Backend = "numba",
) -> npt.NDArray[np.float64] | tuple[npt.NDArray[np.float64], dict[str, Any]]: ...


def gsr(
    prior_cov: npt.ArrayLike,
    cs: npt.ArrayLike,
    rs: npt.ArrayLike,
    rhos: npt.ArrayLike,
    sensors: Sequence[Sensor | None],
    max_sweeps: int = 4,
    rtol: float = 0.01,
    obstacles: Sequence[tuple[npt.ArrayLike, float]] = (),
    return_info: bool = False,
    backend: Backend = "numba",
) -> npt.NDArray[np.float64] | tuple[npt.NDArray[np.float64], dict[str, Any]]:
    """Gauss-Seidel relaxation (GSR), Algorithm 2 with Eqs. (3.81)-(3.82).

    Starting from s_i = c_i, robots take turns i = 1..M; robot i minimizes the trace given the
    others' latest positions (:func:`conditional_prior`, then :func:`optimal_single`). Sweeps
    repeat until ``max_sweeps`` or :func:`gsr_converged`. The objective never increases across
    sweeps (each turn is a global minimization over a set holding the previous point).

    ``backend="numba"``: the whole ring runs compiled (:mod:`activesense.tracking._kernel`,
    the same Algorithm 1 that :func:`optimal_single` runs); ``backend="numpy"``, and any
    input with obstacles (the kernel has none): the numpy reference ring, which the tests
    hold the kernel to. ``return_info`` reports which ran.

    Parameters
    ----------
    prior_cov : (2, 2) ndarray
        P_{k+1|k,11}.
    cs : (M, 2) ndarray
        c_i = p_Si(k) - p_T(k+1|k) [m].
    rs : float or (M,) ndarray
        v_max,i dt [m] (clipped to ||c_i|| as Eq. (3.27) does).
    rhos : float or (M,) ndarray
        Minimum distances [m].
    sensors : sequence of Sensor or None, length M
        None: the sensor sees nothing (Remark 6) and moves to the feasible point nearest the
        target.
    max_sweeps : int
        At most this many sweeps (4 in the dissertation).
    rtol : float
        Relative change of the objective that stops the sweeps (0.01).
    obstacles : sequence of (center (2,), radius)
        Circular obstacles in the relative frame, shared by all robots (Section 3.5.6).
    return_info : bool
        Also return ``{"sweeps", "objective_start", "objectives", "converged", "backend"}``.
    backend : {"numba", "numpy"}
        The compiled ring or the numpy reference (above); ValueError for another value.

    Returns
    -------
    ps : (M, 2) ndarray
        p_i = p_Si(k+1) - p_T(k+1|k).
    info : dict, only if return_info

    References
    ----------
    Chapter 3, Section 3.6, Eqs. (3.81)-(3.82), Algorithm 2.
    """
    return _gsr(prior_cov, cs, rs, rhos, sensors, max_sweeps, rtol, obstacles, return_info, backend)


def _gsr(
    prior_cov: npt.ArrayLike,
    cs: npt.ArrayLike,
    rs: npt.ArrayLike,
    rhos: npt.ArrayLike,
    sensors: Sequence[Sensor | None],
    max_sweeps: int,
    rtol: float,
    obstacles: Sequence[tuple[npt.ArrayLike, float]],
    return_info: bool,
    backend: Backend,
) -> npt.NDArray[np.float64] | tuple[npt.NDArray[np.float64], dict[str, Any]]:
    backend = check_backend(backend)
    P, cs, rs, rhos, a, b = _check_team(prior_cov, cs, rs, rhos, sensors)
    if int(max_sweeps) < 1:
        raise ValueError(f"max_sweeps must be >= 1, got {max_sweeps!r}")
    max_sweeps = int(max_sweeps)
    rtol = float(rtol)
    if not math.isfinite(rtol) or rtol < 0:
        raise ValueError(f"rtol must be finite and non-negative, got {rtol!r}")
    obs = _validate_obstacles(obstacles)
    y11, y12, y22 = _inv2(float(P[0, 0]), float(P[0, 1]), float(P[1, 1]))
    ps = cs.copy()
    blind = (a == 0.0) & (b == 0.0)
    for i in np.nonzero(blind)[0]:
        ps[i] = _nearest(cs[i, 0], cs[i, 1], rs[i], rhos[i], obs)
    if obs:  # the kernel has no obstacles
        backend = "numpy"
    if backend == "numpy":
        out, start, history, converged = _gsr_ring_numpy(
            (y11, y12, y22), cs, rs, rhos, a, b, ps, blind, max_sweeps, rtol, obs
        )
    else:
        out, start, history, converged = _gsr_ring_compiled(
            (y11, y12, y22), cs, rs, rhos, a, b, ps, max_sweeps, rtol
        )
    if return_info:
        return out, {
            "sweeps": len(history),
            "objective_start": start,
            "objectives": history,
            "converged": converged,
            "backend": backend,
        }
    return out


def _gsr_ring_compiled(
    Y0: tuple[float, float, float],
    cs: npt.NDArray[np.float64],
    rs: npt.NDArray[np.float64],
    rhos: npt.NDArray[np.float64],
    a: npt.NDArray[np.float64],
    b: npt.NDArray[np.float64],
    ps: npt.NDArray[np.float64],
    max_sweeps: int,
    rtol: float,
    chunk: int = 64,
) -> tuple[npt.NDArray[np.float64], float, list[float], bool]:
    """The sweeps of Algorithm 2 in the compiled kernel, from the positions ps (no obstacles).

    The kernel runs at most ``chunk`` sweeps per call and restarts from where it stopped:
    its state is the positions alone (information and sums are recomputed from them, as
    every sweep's re-summation does), so the chunks change no result.
    """
    from activesense.tracking import _kernel  # numba: imported on first use

    cs = np.ascontiguousarray(cs)
    ps = np.ascontiguousarray(ps)
    # CPython's hypot, as the reference's: the case split compares ||c_i|| exactly
    cns = np.array(list(map(math.hypot, cs[:, 0].tolist(), cs[:, 1].tolist())), dtype=float)
    chunk = min(max_sweeps, chunk)
    hist = np.empty(chunk)
    start = None
    history: list[float] = []
    left = max_sweeps
    while True:
        nsw, obj0, converged = _kernel.gsr_ring(
            *Y0, cs, cns, rs, rhos, a, b, ps, min(left, chunk), rtol, hist
        )
        if start is None:
            start = obj0
        history += hist[:nsw].tolist()
        left -= nsw
        if converged or left <= 0:
            break
    return ps, start, history, converged


def _gsr_ring_numpy(
    Y0: tuple[float, float, float],
    cs: npt.NDArray[np.float64],
    rs: npt.NDArray[np.float64],
    rhos: npt.NDArray[np.float64],
    a: npt.NDArray[np.float64],
    b: npt.NDArray[np.float64],
    ps: npt.NDArray[np.float64],
    blind: npt.NDArray[np.bool_],
    max_sweeps: int,
    rtol: float,
    obs: tuple[tuple[float, float, float], ...],
) -> tuple[npt.NDArray[np.float64], float, list[float], bool]:
    """The sweeps of Algorithm 2 in Python floats and numpy (the reference; obstacles)."""
    y11, y12, y22 = Y0
    M = cs.shape[0]
    info = _information(ps, a, b) if M else np.zeros((0, 2, 2))
    # Python floats in the loop: each turn is a handful of scalar operations.
    I11 = info[:, 0, 0].tolist()
    I12 = info[:, 0, 1].tolist()
    I22 = info[:, 1, 1].tolist()
    S11 = y11 + math.fsum(I11)
    S12 = y12 + math.fsum(I12)
    S22 = y22 + math.fsum(I22)
    c1s, c2s = cs[:, 0].tolist(), cs[:, 1].tolist()
    rl, rhol, al, bl = rs.tolist(), rhos.tolist(), a.tolist(), b.tolist()
    active = [i for i in range(M) if not blind[i]]
    xs, ys = ps[:, 0].tolist(), ps[:, 1].tolist()
    prev = (S11 + S22) / (S11 * S22 - S12 * S12)
    start = prev
    history: list[float] = []
    converged = False
    for _sweep in range(max_sweeps):
        for i in active:
            # Eq. (3.82): the others' information; P_i is its inverse
            o11, o12, o22 = S11 - I11[i], S12 - I12[i], S22 - I22[i]
            p11, p12, p22 = _inv2(o11, o12, o22)
            x, y, _, _, _ = _solve_single_numpy(
                p11, p12, p22, c1s[i], c2s[i], rl[i], rhol[i], al[i], bl[i], obs
            )
            xs[i], ys[i] = x, y
            d = x * x + y * y
            w = bl[i] / d
            e = (al[i] - w) / d
            I11[i], I12[i], I22[i] = e * x * x + w, e * x * y, e * y * y + w
            S11, S12, S22 = o11 + I11[i], o12 + I12[i], o22 + I22[i]
        # re-sum once per sweep so that the running sums do not drift
        S11 = y11 + math.fsum(I11)
        S12 = y12 + math.fsum(I12)
        S22 = y22 + math.fsum(I22)
        obj = (S11 + S22) / (S11 * S22 - S12 * S12)
        history.append(obj)
        if gsr_converged(prev, obj, rtol):
            converged = True
            break
        prev = obj
    out = np.column_stack([xs, ys]) if M else np.zeros((0, 2))
    return out, start, history, converged


def _objective_rows(
    Y0: npt.NDArray[np.floating[Any]], I: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Trace of (Y0 + sum of info) for stacked sums I (..., 3) -> (...)."""
    s11 = Y0[0, 0] + I[..., 0]
    s12 = Y0[0, 1] + I[..., 1]
    s22 = Y0[1, 1] + I[..., 2]
    return (s11 + s22) / (s11 * s22 - s12 * s12)


def gbes(
    prior_cov: npt.ArrayLike,
    cs: npt.ArrayLike,
    rs: npt.ArrayLike,
    rhos: npt.ArrayLike,
    sensors: Sequence[Sensor | None],
    cells: int = 24,
    max_combinations: int = 2_000_000,
) -> npt.NDArray[np.float64]:
    """Grid-based exhaustive search (GBES), the benchmark of Section 3.7.

    Each robot's curve Theta (Figure 3.6) is cut into ``cells`` arcs of equal length; every
    combination of the cell ends (cells + 1 per robot) is evaluated.

    Parameters
    ----------
    prior_cov, cs, rs, rhos, sensors
        As :func:`gsr`.
    cells : int
        Cells per robot (24 in the dissertation).
    max_combinations : int
        Refuse (ValueError) beyond this many combinations: the cost is exponential in M.

    Returns
    -------
    (M, 2) ndarray

    References
    ----------
    Chapter 3, Section 3.7 (GBES).
    """
    P, cs, rs, rhos, a, b = _check_team(prior_cov, cs, rs, rhos, sensors)
    if int(cells) < 1:
        raise ValueError(f"cells must be >= 1, got {cells!r}")
    M = cs.shape[0]
    grids: list[npt.NDArray[np.float64]] = []
    for i in range(M):
        if a[i] == 0.0 and b[i] == 0.0:
            grids.append(np.array([_nearest(cs[i, 0], cs[i, 1], rs[i], rhos[i])]))
        else:
            grids.append(theta_grid(cs[i], rs[i], rhos[i], cells))
    total = math.prod(g.shape[0] for g in grids)
    if total > max_combinations:
        raise ValueError(
            f"GBES would evaluate {total} combinations (M = {M}, cells = {cells}), more than "
            f"max_combinations = {max_combinations}"
        )
    Y0 = np.linalg.inv(P)
    acc = np.zeros((1, 3))
    for i, g in enumerate(grids):
        I = _information(g, np.full(g.shape[0], a[i]), np.full(g.shape[0], b[i]))
        Ii = np.stack([I[:, 0, 0], I[:, 0, 1], I[:, 1, 1]], axis=1)
        acc = (acc[:, None, :] + Ii[None, :, :]).reshape(-1, 3)
    f = _objective_rows(Y0, acc)
    k = int(np.argmin(f))
    idx = np.unravel_index(k, [g.shape[0] for g in grids])
    return np.array([grids[i][j] for i, j in enumerate(idx)]).reshape(M, 2)


def gdc(
    prior_cov: npt.ArrayLike,
    cs: npt.ArrayLike,
    rs: npt.ArrayLike,
    rhos: npt.ArrayLike,
    sensors: Sequence[Sensor | None],
    step: float = 50.0,
    max_iter: int = 100,
    rtol: float = 0.01,
) -> npt.NDArray[np.float64]:
    """Projected gradient descent with constant step (GDC), the baseline of Section 3.7.

    s <- Proj(s - step * grad tr(Eq. (3.33))), all robots at once, from s_i = c_i, stopping
    as GSR does: a relative change of the objective under ``rtol`` (1%), or ``max_iter``
    iterations (100).

    Parameters
    ----------
    prior_cov, cs, rs, rhos, sensors
        As :func:`gsr` (blind sensors go to the feasible point nearest the target).
    step : float
        Constant step alpha (50, as in the dissertation's reference [55]).
    max_iter : int
    rtol : float

    Returns
    -------
    (M, 2) ndarray

    References
    ----------
    Chapter 3, Section 3.7 (GDC).
    """
    P, cs, rs, rhos, a, b = _check_team(prior_cov, cs, rs, rhos, sensors)
    Y0 = np.linalg.inv(P)
    ps = cs.copy()
    blind = (a == 0.0) & (b == 0.0)
    fixed = None
    if np.any(blind):
        fixed = np.array([_nearest(cs[i, 0], cs[i, 1], rs[i], rhos[i]) for i in range(len(a))])
    prev = None
    for _ in range(int(max_iter)):
        g = _gradient(Y0, ps, a, b)
        ps = project_feasible(ps - step * g, cs, rs, rhos)
        if fixed is not None:
            ps[blind] = fixed[blind]
        I = _information(ps, a, b).sum(axis=0)
        obj = float(_objective_rows(Y0, np.array([I[0, 0], I[0, 1], I[1, 1]])))  # 0-d array
        if prev is not None and gsr_converged(prev, obj, rtol):
            break
        prev = obj
    return ps


def random_motion(
    prior_cov: npt.ArrayLike,
    cs: npt.ArrayLike,
    rs: npt.ArrayLike,
    rhos: npt.ArrayLike,
    sensors: Sequence[Sensor | None],
    rng: np.random.Generator,
) -> npt.NDArray[np.float64]:
    """Random motion (RM): each robot heads to a point drawn uniformly on its curve Theta.

    Parameters
    ----------
    prior_cov, cs, rs, rhos, sensors
        As :func:`gsr` (prior_cov is validated but not used).
    rng : numpy.random.Generator

    Returns
    -------
    (M, 2) ndarray

    References
    ----------
    Chapter 3, Section 3.7 (RM).
    """
    _, cs, rs, rhos, a, b = _check_team(prior_cov, cs, rs, rhos, sensors)
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")
    out = np.empty_like(cs)
    for i in range(cs.shape[0]):
        if a[i] == 0.0 and b[i] == 0.0:
            out[i] = _nearest(cs[i, 0], cs[i, 1], rs[i], rhos[i])
        else:
            out[i] = theta_random(cs[i], rs[i], rhos[i], rng)
    return out
