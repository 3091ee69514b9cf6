"""Section 3.7: one-step active target tracking by 2 and 3 sensors, GBES / GDC / GSR / RM.

The simulation of Section 3.7.1: a constant-velocity target (Eq. (3.83), q = 1, dt = 0.1 s),
x_T(0) = [0 0 -8 6], x_hat(0|0) = [2 -2 0 0]; sensors placed uniformly at random in a circle of
radius 5 m about 20 m from the target; v_max = 12 m/s, rho = 2 m; 50 steps; 50 Monte Carlo
trials. Each step: EKF prediction, motion by the chosen strategy, measurement of the true
target, EKF update. Every strategy of a trial sees the same initial sensor positions, target
trajectory and measurement-noise draws (common random numbers).

Assumptions where the dissertation is silent: P(0|0) = diag(4, 4, 100, 100) (covering the
initial error of [-2 2 -8 6]); the sensors' circle is centered at [12, 16] (20 m from the
target, the point the multistep study also uses); bearings are global (headings known).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from activesense.estimation.ekf import predict, update
from activesense.estimation.measurement import (
    Sensor,
    full_jacobian,
    measure,
    noise_cov,
    residual,
)
from activesense.estimation.target import cv_model
from activesense.tracking.multi import gbes, gdc, gsr, random_motion

METHODS = ("GBES", "GDC", "GSR", "RM")


def _vec(name: str, v: Any, n: int) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite ({n},) vector, got {v!r}")
    return a


@dataclass(frozen=True)
class TrackingConfig:
    """Set-up of a Section 3.7 study.

    Attributes
    ----------
    sensors : tuple of Sensor
        The team (its length is M).
    steps : int
        Time steps per trial (50).
    trials : int
        Monte Carlo trials (50).
    dt : float
        Time step [s] (0.1).
    q : float
        Process-noise intensity of Eq. (3.83) [m^2/s^3] (1).
    v_max : float
        Maximum sensor speed [m/s] (12).
    rho : float
        Minimum sensor-target distance [m] (2).
    x0 : tuple
        True initial target state [px, py, vx, vy] ([0, 0, -8, 6]).
    x_hat0 : tuple
        Initial estimate ([2, -2, 0, 0]).
    P0_diag : tuple
        Diagonal of P(0|0) (assumed: [4, 4, 100, 100]).
    sensor_center : tuple
        Center of the circle the sensors start in [m] (assumed: [12, 16], 20 m away).
    sensor_radius : float
        Its radius [m] (5).
    sensor_start : tuple
        Fixed initial sensor positions, M pairs [m]; empty (the default): drawn uniformly in
        the circle above (Section 3.7.1). Section 3.8 gives them (``experiments.pioneer``).
    methods : tuple of str
        Subset of GBES, GDC, GSR, RM.
    seed : int
        Seed of every random draw.
    gbes_cells, gdc_step, gsr_sweeps, rtol
        Parameters of the strategies (24, 50, 4, 0.01).
    """

    sensors: tuple = ()
    steps: int = 50
    trials: int = 50
    dt: float = 0.1
    q: float = 1.0
    v_max: float = 12.0
    rho: float = 2.0
    x0: tuple = (0.0, 0.0, -8.0, 6.0)
    x_hat0: tuple = (2.0, -2.0, 0.0, 0.0)
    P0_diag: tuple = (4.0, 4.0, 100.0, 100.0)
    sensor_center: tuple = (12.0, 16.0)
    sensor_radius: float = 5.0
    sensor_start: tuple = ()
    methods: tuple = METHODS
    seed: int = 0
    gbes_cells: int = 24
    gdc_step: float = 50.0
    gsr_sweeps: int = 4
    rtol: float = 0.01
    extra: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if len(self.sensors) < 1 or not all(isinstance(s, Sensor) for s in self.sensors):
            raise ValueError(f"sensors must be a non-empty tuple of Sensor, got {self.sensors!r}")
        for name in ("steps", "trials", "gbes_cells", "gsr_sweeps"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("dt", "v_max", "sensor_radius", "gdc_step"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        for name in ("q", "rho", "rtol"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be non-negative and finite, got {v!r}")
        _vec("x0", self.x0, 4)
        _vec("x_hat0", self.x_hat0, 4)
        if np.any(_vec("P0_diag", self.P0_diag, 4) <= 0):
            raise ValueError(f"P0_diag must be positive, got {self.P0_diag!r}")
        _vec("sensor_center", self.sensor_center, 2)
        if self.sensor_start:
            a = np.asarray(self.sensor_start, dtype=float)
            if a.shape != (len(self.sensors), 2) or not np.all(np.isfinite(a)):
                raise ValueError(
                    f"sensor_start must be {len(self.sensors)} finite (x, y) pairs, "
                    f"got {self.sensor_start!r}"
                )
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ValueError(
                f"methods must be a non-empty subset of {METHODS}, got {self.methods!r}"
            )

    @property
    def n_sensors(self) -> int:
        return len(self.sensors)


def two_sensor_config(**overrides: Any) -> TrackingConfig:
    """Section 3.7.2: two distance-and-bearing sensors, sigma_d^2 = 4 m^2, sigma_theta^2 = 0.5."""
    s = Sensor(sigma_d=2.0, sigma_theta=math.sqrt(0.5))
    return TrackingConfig(sensors=(s, s), **overrides)


def three_sensor_config(**overrides: Any) -> TrackingConfig:
    """Section 3.7.3: distance-and-bearing (4 m^2, 0.5 rad^2), bearing (0.25), distance (2)."""
    return TrackingConfig(
        sensors=(
            Sensor(sigma_d=2.0, sigma_theta=math.sqrt(0.5)),
            Sensor(sigma_theta=0.5),
            Sensor(sigma_d=math.sqrt(2.0)),
        ),
        **overrides,
    )


def _strategy(
    method: str, cfg: TrackingConfig, rng: np.random.Generator
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    sensors = list(cfg.sensors)
    r, rho = cfg.v_max * cfg.dt, cfg.rho
    if method == "GBES":
        return lambda P, cs: gbes(P, cs, r, rho, sensors, cells=cfg.gbes_cells)
    if method == "GDC":
        return lambda P, cs: gdc(P, cs, r, rho, sensors, step=cfg.gdc_step, rtol=cfg.rtol)
    if method == "GSR":
        return lambda P, cs: gsr(P, cs, r, rho, sensors, max_sweeps=cfg.gsr_sweeps, rtol=cfg.rtol)
    return lambda P, cs: random_motion(P, cs, r, rho, sensors, rng)


def run_trial(cfg: TrackingConfig, trial: int, method: str, keep_states: bool = False) -> dict:
    """One trial of one strategy.

    Returns
    -------
    dict
        ``trace`` (steps + 1,) tr(P_{k|k,11}) [m^2]; ``error`` (steps + 1,) ||p_T - p_hat||
        [m]; ``target`` (steps + 1, 2) true positions; ``estimate`` (steps + 1, 2);
        ``sensors`` (steps + 1, M, 2); ``pos_cov`` (steps + 1, 2, 2); ``nees`` (steps + 1,)
        the position NEES e^T P_11^{-1} e (2 on average when consistent); with ``keep_states``
        also ``states``, the (P_{k+1|k,11}, c) pair each motion decision was made from.

    References
    ----------
    Chapter 3, Section 3.7.1; Eqs. (3.3)-(3.4), (3.19), Algorithm 2.
    """
    M = cfg.n_sensors
    Phi, Q = cv_model(cfg.dt, cfg.q)
    L = np.linalg.cholesky(Q + 1e-300 * np.eye(4)) if cfg.q > 0 else np.zeros((4, 4))
    # common random numbers: the same draws for every strategy of this trial
    rng = np.random.default_rng([cfg.seed, trial])
    rad = cfg.sensor_radius * np.sqrt(rng.uniform(size=M))
    ang = rng.uniform(-np.pi, np.pi, size=M)
    pS = np.asarray(cfg.sensor_center) + np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1)
    if cfg.sensor_start:  # drawn above all the same: the later draws do not depend on it
        pS = np.array(cfg.sensor_start, dtype=float)
    w = rng.standard_normal((cfg.steps, 4)) @ L.T
    nz = rng.standard_normal((cfg.steps, M, 2))
    move = _strategy(method, cfg, np.random.default_rng([cfg.seed, trial, 1]))
    x = np.asarray(cfg.x0, dtype=float)
    xh = np.asarray(cfg.x_hat0, dtype=float)
    P = np.diag(np.asarray(cfg.P0_diag, dtype=float))
    n = cfg.steps + 1
    out: dict[str, Any] = {
        "trace": np.empty(n),
        "error": np.empty(n),
        "target": np.empty((n, 2)),
        "estimate": np.empty((n, 2)),
        "sensors": np.empty((n, M, 2)),
        "pos_cov": np.empty((n, 2, 2)),
        "nees": np.empty(n),
        "states": [],
    }

    def record(k: int) -> None:
        out["trace"][k] = P[0, 0] + P[1, 1]
        out["error"][k] = math.hypot(x[0] - xh[0], x[1] - xh[1])
        out["target"][k] = x[:2]
        out["estimate"][k] = xh[:2]
        out["sensors"][k] = pS
        out["pos_cov"][k] = P[:2, :2]
        e = x[:2] - xh[:2]
        out["nees"][k] = float(e @ np.linalg.solve(P[:2, :2], e))

    record(0)
    R = [noise_cov(s) for s in cfg.sensors]
    sd = [np.sqrt(np.diag(Ri)) for Ri in R]
    Rall = np.diag(np.concatenate([np.diag(Ri) for Ri in R]))
    for k in range(cfg.steps):
        xp, Pp = predict(xh, P, Phi, Q)
        cs = pS - xp[:2]
        if keep_states:
            out["states"].append((Pp[:2, :2].copy(), cs.copy()))
        ps = move(Pp[:2, :2], cs)
        pS = xp[:2] + ps
        x = Phi @ x + w[k]
        innov, H = [], []
        for i, s in enumerate(cfg.sensors):
            z = measure(x[:2], pS[i], s) + sd[i] * nz[k, i, : s.dim]
            innov.append(residual(z, measure(xp[:2], pS[i], s), s))
            H.append(full_jacobian(xp[:2], pS[i], s, 4))
        xh, P, _ = update(xp, Pp, np.concatenate(innov), np.vstack(H), Rall)
        record(k + 1)
    return out


def run_study(
    cfg: TrackingConfig,
    progress: Callable[[Iterable, int], Iterable] | None = None,
) -> dict:
    """All trials of all strategies of a Section 3.7 study.

    Parameters
    ----------
    cfg : TrackingConfig
    progress : callable, optional
        ``progress(iterable, total)`` wrapping the (trial, method) loop (a progress bar).

    Returns
    -------
    dict
        ``time`` (steps + 1,) [s]; per method: ``trace`` and ``error`` (trials, steps + 1);
        ``mean_trace``, ``mean_error``, ``mean_nees`` (steps + 1,); ``typical`` (trial 0's
        run_trial output).

    References
    ----------
    Chapter 3, Section 3.7, Figures 3.8-3.14.
    """
    jobs = [(t, m) for t in range(cfg.trials) for m in cfg.methods]
    it = progress(jobs, len(jobs)) if progress is not None else jobs
    res: dict[str, dict[str, list[np.ndarray]]] = {
        m: {"trace": [], "error": [], "nees": []} for m in cfg.methods
    }
    typical: dict[str, dict[str, Any]] = {}
    for t, m in it:
        out = run_trial(cfg, t, m)
        res[m]["trace"].append(out["trace"])
        res[m]["error"].append(out["error"])
        res[m]["nees"].append(out["nees"])
        if t == 0:
            typical[m] = out
    data: dict[str, Any] = {"time": np.arange(cfg.steps + 1) * cfg.dt, "methods": list(cfg.methods)}
    for m in cfg.methods:
        tr = np.array(res[m]["trace"])
        er = np.array(res[m]["error"])
        data[m] = {
            "trace": tr,
            "error": er,
            "mean_trace": tr.mean(axis=0),
            "mean_error": er.mean(axis=0),
            "mean_nees": np.mean(res[m]["nees"], axis=0),
            "typical": typical[m],
        }
    return data


def summary(data: dict) -> dict:
    """Scalar summary per method: mean trace, error and NEES over time and trials, final values."""
    out: dict[str, Any] = {}
    for m in data["methods"]:
        d = data[m]
        out[m] = {
            "mean_trace": float(d["mean_trace"][1:].mean()),
            "final_mean_trace": float(d["mean_trace"][-1]),
            "mean_error": float(d["mean_error"][1:].mean()),
            "final_mean_error": float(d["mean_error"][-1]),
            "mean_nees": float(d["mean_nees"][1:].mean()),
        }
    if "GSR" in out and "GBES" in out:
        out["GSR_over_GBES_mean_trace"] = out["GSR"]["mean_trace"] / out["GBES"]["mean_trace"]
    return out
