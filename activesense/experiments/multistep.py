"""Section 4.5: multi-step-ahead active target tracking, GSR against GBES and OSA.

The simulation of Section 4.5.1: a constant-velocity target (Eq. 4.44, dt = 0.1 s, q = 1 or
1e-6 m^2/s^3), x_T(0) = [0 0 -8 6], x_hat_T(0|0) = [2 -2 0 0]; one distance-only sensor
(sigma = 0.2 m) placed uniformly at random in a circle of radius 5 m about 20 m from the
target; r = 1.2 m per step (12 m/s), rho = 0.2 m; 150 steps; 50 Monte Carlo trials. Each step:
the strategy plans from the posterior x_hat(k|k), P(k|k) and the sensor moves to its first
planned position; the target moves; the sensor measures its distance; EKF prediction and
update. All strategies of one trial see the same initial sensor position, target trajectory
and noise draws (common random numbers); every (q, K) row of Tables 4.1-4.2 has its own trials,
as the dissertation's OSA column (which does not depend on K) shows its did.

Strategies: ``GSR`` (:func:`activesense.tracking.multistep.plan`, Algorithm 4 from one start:
the previous time step's plan shifted by one step, :func:`~activesense.tracking.multistep.
shift_plan`; at the first step Algorithm 4's p_k = c_bar_0), ``GSR-multistart`` (the same plus
``gsr_starts - 1`` turned starts, the best kept; a named variant, not in the tables by
default), ``GBES`` (:func:`activesense.tracking.multistep.grid_search`) and ``OSA``
(:func:`activesense.tracking.multistep.one_step`, Chapter 3's exact solver, no inflation).

The start circle: "a circle of radius 5 m, at a distance of about 20 m from the target's initial
position" (Section 4.5.1) leaves the direction open; Figure 4.9's axes (GSR: x in [-40, 0],
y in [0, 30]; OSA: x in [-35, 5], y in [-5, 30]) hold the sensor's whole trajectory, start
included, so the centre lies ahead of the target: 20 m along its initial velocity [-8, 6],
(-16, 12) (:func:`start_circle_centre`). The experiment prints and records the check.

Deviation (documented in :func:`activesense.tracking.multistep.min_distances`): every strategy
keeps rho + 3 sigma of the predicted position from the predicted target (``rho_sigmas`` = 3)
instead of rho from the estimate (Eq. 4.14): the same settings for every cell.

Assumptions where the dissertation is silent: P(0|0) = diag(4, 4, 100, 100) (as the Chapter 3
experiment); the sensor's own position is known exactly and it reaches the commanded position;
GBES moves on a polar grid of 1 + 16 x 2 moves per step.

References
----------
Dissertation, Chapter 4, Section 4.5 (Tables 4.1-4.2, Figures 4.3-4.9).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from activesense.estimation.ekf import predict, update
from activesense.estimation.measurement import (
    Sensor,
    full_jacobian,
    measure,
    noise_cov,
    residual,
)
from activesense.estimation.target import cv_model
from activesense.tracking import multistep as ms

METHODS = ("GBES", "GSR", "GSR-multistart", "OSA")

#: Figure 4.9's axis ranges [m]: method -> ((x_min, x_max), (y_min, y_max)).
FIGURE_4_9_AXES = {"GSR": ((-40.0, 0.0), (0.0, 30.0)), "OSA": ((-35.0, 5.0), (-5.0, 30.0))}


def start_circle_centre(x0: ArrayLike, distance: float = 20.0) -> tuple[float, float]:
    """Centre of the sensor's start circle: ``distance`` ahead of the target, Section 4.5.1.

    Parameters
    ----------
    x0 : (4,) array_like
        The target's true initial state [px, py, vx, vy] ([0, 0, -8, 6]).
    distance : float
        Distance from the target's initial position [m] ("about 20 m").

    Returns
    -------
    tuple of 2 float
        p_T(0) + distance v_T(0) / ||v_T(0)||, (-16, 12) for the dissertation's x_T(0) [m].

    Notes
    -----
    The text fixes the distance, Figure 4.9 the side: its axes hold x <= 5 m for the sensor
    (OSA, x <= 0 for GSR) and y >= -5 m, so a circle of radius 5 m anywhere with centre x > 10
    (e.g. [12, 16]) cannot hold the start; ahead along the velocity it can.

    References
    ----------
    Dissertation, Chapter 4, Section 4.5.1 and Figure 4.9.
    """
    x = np.asarray(x0, dtype=float)
    if x.shape != (4,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x0 must be 4 finite numbers, got {x0!r}")
    v = x[2:]
    speed = float(np.hypot(v[0], v[1]))
    if speed <= 0:
        raise ValueError(f"x0 must have a non-zero velocity to place the circle ahead, got {x0!r}")
    d = _pos("distance", distance)
    c = x[:2] + d * v / speed
    return (float(c[0]), float(c[1]))


def _tuple(name: str, value: Any, n: int) -> tuple[float, ...]:
    a = np.asarray(value, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers, got {value!r}")
    return tuple(float(v) for v in a)


def _pos(name: str, value: Any) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be > 0 and finite, got {value!r}")
    return v


@dataclass(frozen=True)
class MultistepSetup:
    """Set-up of the Section 4.5 simulations.

    Attributes
    ----------
    q : float
        Process-noise intensity of Eq. (4.44) [m^2/s^3] (1 for Table 4.1, 1e-6 for 4.2).
    steps : int
        Time steps per trial (150).
    dt : float
        Time step [s] (0.1).
    r : float
        Largest travel per step [m] (1.2, i.e. 12 m/s).
    rho : float
        Minimum distance to the predicted target [m] (0.2).
    sigma : float
        Distance-noise standard deviation [m] (0.2).
    x0 : tuple of 4 float
        True initial target state ([0, 0, -8, 6]).
    x_hat0 : tuple of 4 float
        Initial estimate ([2, -2, 0, 0]).
    P0_diag : tuple of 4 float
        Diagonal of P(0|0) (assumed: [4, 4, 100, 100]).
    sensor_center : tuple of 2 float or None
        Centre of the start circle [m]; None (default): :func:`start_circle_centre` of x0,
        20 m ahead of the target, (-16, 12).
    sensor_radius : float
        Its radius [m] (5).
    grid_angles, grid_radii : int
        GBES grid: moves of r j / grid_radii at grid_angles headings, plus staying (16, 2).
    max_sweeps : int
        Gauss-Seidel sweeps of GSR at most (4).
    rtol : float
        GSR's stopping change of the objective (0.01).
    gsr_starts : int
        Initial guesses of the ``GSR-multistart`` variant (8); ``GSR`` always runs one.
    warm_start : bool
        GSR starts from the previous plan shifted (True, default) or from Algorithm 4's
        p_k = c_bar_0 at every step (False).
    rho_sigmas : float
        Margin of the minimum distance in predicted position standard deviations, for every
        strategy (3; 0 is Eq. 4.14 as written; :func:`activesense.tracking.multistep.
        min_distances`).
    """

    q: float = 1e-6
    steps: int = 150
    dt: float = 0.1
    r: float = 1.2
    rho: float = 0.2
    sigma: float = 0.2
    x0: tuple = (0.0, 0.0, -8.0, 6.0)
    x_hat0: tuple = (2.0, -2.0, 0.0, 0.0)
    P0_diag: tuple = (4.0, 4.0, 100.0, 100.0)
    sensor_center: tuple | None = None
    sensor_radius: float = 5.0
    grid_angles: int = 16
    grid_radii: int = 2
    max_sweeps: int = 4
    rtol: float = 0.01
    gsr_starts: int = 8
    warm_start: bool = True
    rho_sigmas: float = 3.0

    def __post_init__(self) -> None:
        q = float(self.q)
        if not math.isfinite(q) or q <= 0:
            raise ValueError(f"q must be > 0 (Q must be invertible for Eq. 4.8), got {self.q!r}")
        for name in ("steps", "grid_angles", "grid_radii", "max_sweeps", "gsr_starts"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        for name in ("dt", "r", "rho", "sigma", "sensor_radius", "rtol"):
            _pos(name, getattr(self, name))
        object.__setattr__(self, "x0", _tuple("x0", self.x0, 4))
        object.__setattr__(self, "x_hat0", _tuple("x_hat0", self.x_hat0, 4))
        object.__setattr__(self, "P0_diag", _tuple("P0_diag", self.P0_diag, 4))
        if min(self.P0_diag) <= 0:
            raise ValueError(f"P0_diag must be positive, got {self.P0_diag!r}")
        rs = float(self.rho_sigmas)
        if not math.isfinite(rs) or rs < 0:
            raise ValueError(f"rho_sigmas must be >= 0 and finite, got {self.rho_sigmas!r}")
        centre = self.sensor_center
        if centre is None:
            centre = start_circle_centre(self.x0)
        object.__setattr__(self, "sensor_center", _tuple("sensor_center", centre, 2))


@dataclass(frozen=True)
class TrialResult:
    """One trial of one strategy.

    Attributes
    ----------
    errors : (steps,) ndarray
        ||p_T(i) - p_hat_T(i|i)||, i = 1..steps [m].
    traces : (steps,) ndarray
        tr P(i|i)(1:2, 1:2) [m^2].
    sensor : (steps + 1, 2) ndarray
        Sensor positions, from the start [m].
    truth : (steps + 1, 2) ndarray
        True target positions [m].
    estimate : (steps + 1, 2) ndarray
        Posterior target position estimates [m].
    pos_cov : (steps + 1, 2, 2) ndarray
        Their covariances P(i|i)(1:2, 1:2) [m^2].
    nees : (steps,) ndarray
        Position NEES e^T P(i|i)(1:2, 1:2)^-1 e, e = p_T(i) - p_hat_T(i|i) (2 on average if
        the EKF is consistent).
    true_distance : (steps,) ndarray
        ||p_S(i) - p_T(i)|| at each measurement [m] (the per-trial divergence diagnostic).
    plan_time : float
        Total wall time spent planning [s] (process time is not available in a pure function,
        so this is filled by the caller; 0 here).
    """

    errors: np.ndarray
    traces: np.ndarray
    sensor: np.ndarray
    truth: np.ndarray
    estimate: np.ndarray
    pos_cov: np.ndarray
    nees: np.ndarray
    true_distance: np.ndarray
    plan_time: float = 0.0


def trial_seed(base: int, q: float, K: int, trial: int) -> list[int]:
    """Seed of one trial of the (q, K) row: trials of a row are shared by its strategies."""
    return [int(base), int(round(-100 * math.log10(q))) + 10_000, int(K), int(trial)]


def run_trial(
    setup: MultistepSetup, method: str, K: int, inflate: bool, rng: np.random.Generator
) -> TrialResult:
    """One Monte Carlo trial of Section 4.5 with one strategy.

    Parameters
    ----------
    setup : MultistepSetup
    method : {"GSR", "GSR-multistart", "GBES", "OSA"}
    K : int
        Steps ahead (GSR, GBES; OSA ignores it).
    inflate : bool
        Inflate the planners' future measurement variances by Eq. (4.12) (GSR, GBES).
    rng : numpy.random.Generator
        Source of the initial sensor position, process and measurement noise (drawn in a
        fixed order, whatever the method: common random numbers).

    Returns
    -------
    TrialResult

    References
    ----------
    Dissertation, Chapter 4, Section 4.5.1.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    s = setup
    # every draw up front, in a fixed order (common random numbers across methods)
    ang = rng.uniform(0.0, 2.0 * math.pi)
    rad = s.sensor_radius * math.sqrt(rng.uniform())
    w = rng.standard_normal((s.steps, 4))
    v = rng.standard_normal(s.steps)

    Phi, Q = cv_model(s.dt, s.q)
    Lq = np.linalg.cholesky(Q)
    sensor_model = Sensor(sigma_d=s.sigma)
    R = noise_cov(sensor_model)
    x_true = np.array(s.x0)
    x_hat = np.array(s.x_hat0)
    P = np.diag(s.P0_diag)
    sensor = np.array(s.sensor_center) + rad * np.array([math.cos(ang), math.sin(ang)])

    errors = np.empty(s.steps)
    traces = np.empty(s.steps)
    nees = np.empty(s.steps)
    tdist = np.empty(s.steps)
    sensors = np.empty((s.steps + 1, 2))
    truth = np.empty((s.steps + 1, 2))
    est = np.empty((s.steps + 1, 2))
    covs = np.empty((s.steps + 1, 2, 2))
    sensors[0], truth[0], est[0], covs[0] = sensor, x_true[:2], x_hat[:2], P[:2, :2]
    guess = None  # GSR's warm start: the previous plan, shifted
    for i in range(s.steps):
        if method in ("GSR", "GSR-multistart"):
            positions = ms.plan_report(
                x_hat,
                P,
                Phi,
                Q,
                sensor,
                K,
                s.r,
                s.rho,
                s.sigma,
                inflate,
                s.max_sweeps,
                s.rtol,
                starts=1 if method == "GSR" else s.gsr_starts,
                init=guess,
                rho_sigmas=s.rho_sigmas,
            ).positions
            nxt = positions[0]
            guess = ms.shift_plan(positions) if s.warm_start else None
        elif method == "GBES":
            nxt = ms.grid_search(
                x_hat,
                P,
                Phi,
                Q,
                sensor,
                K,
                s.r,
                s.rho,
                s.sigma,
                inflate,
                s.grid_angles,
                s.grid_radii,
                rho_sigmas=s.rho_sigmas,
            )[0]
        else:
            nxt = ms.one_step(
                x_hat, P, Phi, Q, sensor, s.r, s.rho, s.sigma, rho_sigmas=s.rho_sigmas
            )
        sensor = np.asarray(nxt, dtype=float)
        x_true = Phi @ x_true + Lq @ w[i]
        x_pred, P_pred = predict(x_hat, P, Phi, Q)
        z = measure(x_true[:2], sensor, sensor_model) + s.sigma * v[i]
        z_hat = measure(x_pred[:2], sensor, sensor_model)
        H = full_jacobian(x_pred[:2], sensor, sensor_model, 4)
        x_hat, P, _ = update(x_pred, P_pred, residual(z, z_hat, sensor_model), H, R)
        e = x_true[:2] - x_hat[:2]
        errors[i] = math.hypot(e[0], e[1])
        traces[i] = P[0, 0] + P[1, 1]
        nees[i] = float(e @ np.linalg.solve(P[:2, :2], e))
        tdist[i] = math.hypot(*(sensor - x_true[:2]))
        sensors[i + 1], truth[i + 1], est[i + 1] = sensor, x_true[:2], x_hat[:2]
        covs[i + 1] = P[:2, :2]
    return TrialResult(
        errors=errors,
        traces=traces,
        sensor=sensors,
        truth=truth,
        estimate=est,
        pos_cov=covs,
        nees=nees,
        true_distance=tdist,
    )


def rms_error(errors: ArrayLike) -> float:
    """RMS position error of Section 4.5.4: the mean over steps of the RMS over trials.

    Parameters
    ----------
    errors : (n_trials, m_steps) ndarray
        ||p_T^(j)(i) - p_hat_T^(j)(i|i)|| [m].

    Returns
    -------
    float
        (1/m) sum_i sqrt((1/n) sum_j e_ij^2) [m].

    References
    ----------
    Dissertation, Chapter 4, Section 4.5.4.
    """
    e = np.asarray(errors, dtype=float)
    if e.ndim != 2 or e.size == 0:
        raise ValueError(f"errors must be a non-empty (n_trials, m_steps) array, got {e.shape}")
    return float(np.mean(np.sqrt(np.mean(e * e, axis=0))))


def nees_summary(nees: ArrayLike, dof: int = 2, level: float = 0.95) -> dict[str, float]:
    """Consistency of the position estimates over Monte Carlo trials (average NEES test).

    Parameters
    ----------
    nees : (n_trials, m_steps) ndarray
        Position NEES e^T P^-1 e of each trial and step.
    dof : int
        Its degrees of freedom (2: the position).
    level : float
        Two-sided probability of the band, in (0, 1).

    Returns
    -------
    dict
        ``mean`` (over trials and steps; ``dof`` if consistent), ``median`` (of the per-step
        averages), ``lo`` / ``hi`` (the band chi2_{n dof}((1 -/+ level) / 2) / n of the per-step
        average over n trials) and ``in_band`` (fraction of steps whose average lies in it).

    References
    ----------
    Bar-Shalom, Li, Kirubarajan (2001), Section 5.4.2 (the average NEES test); the
    dissertation's consistency claim, Chapter 4, Section 4.5.3.
    """
    from scipy.stats import chi2

    a = np.asarray(nees, dtype=float)
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"nees must be a non-empty (n_trials, m_steps) array, got {a.shape}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    n = a.shape[0]
    avg = a.mean(axis=0)
    lo = float(chi2.ppf(0.5 * (1.0 - level), n * dof) / n)
    hi = float(chi2.ppf(0.5 * (1.0 + level), n * dof) / n)
    return {
        "mean": float(a.mean()),
        "median": float(np.median(avg)),
        "lo": lo,
        "hi": hi,
        "in_band": float(np.mean((avg >= lo) & (avg <= hi))),
    }


def bootstrap_rms(
    errors: dict[str, ArrayLike],
    n_boot: int = 2000,
    level: float = 0.95,
    seed: int = 0,
) -> dict[str, Any]:
    """Monte Carlo uncertainty of one row of Tables 4.1-4.2: percentile bootstrap over trials.

    The trials of a row are shared by its strategies (common random numbers), so every
    resample draws the same trial indices for every strategy: the intervals of the
    differences are paired, and far narrower than the cells' own when the strategies'
    errors are correlated.

    Parameters
    ----------
    errors : dict
        Strategy -> ``(n_trials, m_steps)`` errors, the same ``n_trials`` for all (trial j of
        each is the same draw).
    n_boot : int
        Resamples (>= 100).
    level : float
        Two-sided coverage of the intervals, in (0, 1).
    seed : int
        Seed of the resampling.

    Returns
    -------
    dict
        ``ci``: strategy -> (lo, hi) of its :func:`rms_error`; ``diff``: (a, b) -> (lo, hi) of
        ``rms_error(a) - rms_error(b)`` for every ordered pair of two strategies (both ways
        round); ``resolved``: (a, b) -> whether that interval excludes 0 (the row's order of
        a and b is determined by its trials).

    References
    ----------
    Efron and Tibshirani, An Introduction to the Bootstrap (1993), Ch. 13 (percentile
    intervals); the RMS of Section 4.5.4.
    """
    names = list(errors)
    E = {m: np.asarray(errors[m], dtype=float) for m in names}
    if not names:
        raise ValueError("errors must hold at least one strategy")
    n = None
    for m, e in E.items():
        if e.ndim != 2 or e.size == 0:
            raise ValueError(f"errors[{m!r}] must be a non-empty (n_trials, m_steps) array")
        if n is not None and e.shape[0] != n:
            raise ValueError(f"errors[{m!r}] has {e.shape[0]} trials, the others {n}")
        n = e.shape[0]
    if isinstance(n_boot, bool) or int(n_boot) != n_boot or n_boot < 100:
        raise ValueError(f"n_boot must be an integer >= 100, got {n_boot!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    assert n is not None
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(int(n_boot), n))
    # per strategy: the RMS error (Section 4.5.4) of every resample, (n_boot,)
    boot = {m: np.array([rms_error(e[i]) for i in idx]) for m, e in E.items()}
    a = 0.5 * (1.0 - level)
    ci = {m: (float(np.quantile(b, a)), float(np.quantile(b, 1.0 - a))) for m, b in boot.items()}
    diff: dict[tuple[str, str], tuple[float, float]] = {}
    for x in names:
        for y in names:
            if x != y:
                d = boot[x] - boot[y]
                diff[(x, y)] = (float(np.quantile(d, a)), float(np.quantile(d, 1.0 - a)))
    resolved = {k: bool(lo > 0.0 or hi < 0.0) for k, (lo, hi) in diff.items()}
    return {"ci": ci, "diff": diff, "resolved": resolved}


def row_order(values: dict[str, float | None]) -> list[str]:
    """The strategies of a row from the smallest RMS error to the largest (None left out)."""
    return [
        m
        for m, _ in sorted(((m, v) for m, v in values.items() if v is not None), key=lambda t: t[1])
    ]


#: The dissertation's Tables 4.1 (q = 1) and 4.2 (q = 1e-6): K -> (GBES, GSR, OSA) [m].
DISSERTATION_TABLES = {
    1.0: {
        2: (1.7219, 1.7128, 1.7117),
        3: (1.7929, 1.8173, 1.7845),
        4: (None, 1.8250, 1.8432),
        5: (None, 3.1239, 1.8859),
        6: (None, 1.8014, 1.7665),
        7: (None, 2.0377, 1.9742),
        8: (None, 1.8979, 1.7694),
    },
    1e-6: {
        2: (0.6162, 0.6292, 0.6137),
        3: (0.7201, 0.6980, 0.7694),
        4: (None, 0.5737, 0.6801),
        5: (None, 0.4856, 0.5998),
        6: (None, 0.6096, 0.7584),
        7: (None, 0.5592, 0.6789),
        8: (None, 0.5828, 0.6319),
    },
}
