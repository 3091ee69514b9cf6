"""Section 3.8 in simulation: the Pioneer II experiment, two GSR-driven sensors and one target.

The dissertation's Section 3.8 (Figures 3.16-3.19) ran three Pioneer II robots in a region of
about 4 m x 3 m, one the target and two the sensors, with an overhead camera as ground truth;
here the same set-up is simulated with the Chapter 3 machinery of
:mod:`activesense.experiments.tracking` (its ``TrackingConfig`` and ``run_trial``: EKF
prediction, GSR motion, synthetic distance-and-bearing measurements, EKF update). The numbers
the text gives, all used as given:

- zero-acceleration target model, Eq. (3.83), E[w(t) w(t')^T] = 1e-6 I_2 delta(t - t');
- dt = 0.5 s, 30 s, i.e. 60 steps;
- x_T(0) = [0.23, 0.16, 0.05, 0.01], x_hat(0|0) = [0, 0, 0, 0];
- p_S1(0) = [0.20, 1.69], p_S2(0) = [2.34, 0.17];
- sensor speed at most 0.12 m/s, minimum sensor-target distance rho = 1 m;
- both sensors measure distance and bearing, sigma_d = 0.05 m, sigma_theta = 0.05 rad;
- GSR (Algorithm 2) chooses every sensor's next location at every step.

What it quotes (the figure run's numbers; the text shows one run): the error
||p_T - p_hat|| "immediately reduced from 0.28 m to 0.04 m, and is less than 0.05 m for most of
the remaining time steps" (Figure 3.18); at steady state "the standard deviation of the
estimation error along each direction is around 0.02 m" (Figure 3.17, the trace of the position
covariance); the true position stays within the 3-sigma ellipse of the estimate (Figure 3.19);
the target "moves with constant speed of approximately 0.1 m/sec".

Choices where the text is silent (stated again in docs/results.md):

- The true target follows the model it is tracked with: x_T(k+1) = Phi x_T(k) + w(k) from the
  stated x_T(0) (a straight line at the stated initial velocity, 0.051 m/s, heading 11.3
  degrees). The text's "approximately 0.1 m/sec" disagrees with its own x_T(0); the
  variant ``speed_0.1`` (:data:`SPEED_VARIANT`) keeps the heading and sets the speed to 0.1 m/s.
  The real Pioneer's path (Figure 3.19, not in the text we have) is not reproduced.
- P(0|0) = diag(0.1, 0.1, 0.01, 0.01): a position standard deviation of 0.32 m (covering the
  0.28 m initial error) and a velocity one of 0.1 m/s (the quoted speed).
- Bearings are global (each sensor's heading is known: the camera gives the pose).
- The region is taken as [0, 4] x [0, 3] m (every given start is inside); the GSR of the text
  does not constrain the sensors to it, so neither does this: :func:`quoted` reports how far
  the robots went.
- The "steady state" is the second half of the run (t >= 15 s of 30 s).
- The camera's own pose error and the real robot's deviation from a constant velocity are not
  modelled: the measurements are the true relative distance and bearing plus the stated noise.

One run is the figure run (trial 0 of ``seed``); ``trials`` repeat it with fresh noise draws
(common random numbers per trial, as in Section 3.7) for the spread of every quoted number.

References
----------
Dissertation (shared/seed/), Chapter 3: Section 3.8 and Figures 3.16-3.19; Eqs. (3.3)-(3.4),
(3.19), (3.83); Algorithm 2 (GSR).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from activesense.estimation.measurement import Sensor
from activesense.experiments.consistency import verdict
from activesense.experiments.tracking import TrackingConfig, run_trial

#: Section 3.8's parameters, as the text gives them
DT = 0.5
STEPS = 60
Q = 1e-6
X0 = (0.23, 0.16, 0.05, 0.01)
X_HAT0 = (0.0, 0.0, 0.0, 0.0)
SENSOR_START = ((0.20, 1.69), (2.34, 0.17))
V_MAX = 0.12
RHO = 1.0
SIGMA_D = 0.05
SIGMA_THETA = 0.05
#: assumed (the text is silent): P(0|0) and the region [0, REGION[0]] x [0, REGION[1]]
P0_DIAG = (0.1, 0.1, 0.01, 0.01)
REGION = (4.0, 3.0)
#: the speed of the variant that follows the text's "approximately 0.1 m/sec" [m/s]
SPEED_VARIANT = 0.1
#: the error level of "less than 0.05 m for most of the remaining time steps" [m]
ERROR_LEVEL = 0.05
#: the 3-sigma ellipse of a 2-D Gaussian: e^T P^-1 e <= 9 (probability 1 - exp(-4.5) = 0.989)
NEES_3SIGMA = 9.0

#: what the text says, by the keys of :func:`quoted`
TEXT: dict[str, Any] = {
    "initial_error_m": 0.28,
    "first_step_error_m": 0.04,
    "frac_later_below_0.05": "most (> 0.5)",
    "steady_sigma_per_axis_m": 0.02,
    "steady_sqrt_trace_m": None,
    "frac_inside_3sigma": "within the 3-sigma ellipse",
    "target_speed_mps": 0.1,
    "duration_s": 30.0,
    "final_sensor_distance_m": None,
    "extent_m": [4.0, 3.0],
}


def pioneer_config(target_speed: float | None = None, **overrides: Any) -> TrackingConfig:
    """The Section 3.8 set-up as a :class:`~activesense.experiments.tracking.TrackingConfig`.

    Parameters
    ----------
    target_speed : float, optional
        None: the true target starts at the text's x_T(0) = [0.23, 0.16, 0.05, 0.01]
        (0.051 m/s). A speed [m/s]: the same start and heading at this speed (the variant that
        follows the text's "approximately 0.1 m/sec").
    **overrides
        Any other TrackingConfig field (``trials``, ``steps``, ``seed``, ...).

    Returns
    -------
    TrackingConfig
        Two distance-and-bearing sensors (0.05 m, 0.05 rad), dt = 0.5 s, q = 1e-6, 60 steps,
        v_max = 0.12 m/s, rho = 1 m, GSR only, the text's starts; P(0|0) assumed (module
        docstring).

    References
    ----------
    Chapter 3, Section 3.8.
    """
    x0 = X0
    if target_speed is not None:
        if not math.isfinite(target_speed) or target_speed <= 0:
            raise ValueError(f"target_speed must be positive and finite, got {target_speed!r}")
        heading = math.atan2(X0[3], X0[2])
        x0 = (X0[0], X0[1], target_speed * math.cos(heading), target_speed * math.sin(heading))
    s = Sensor(sigma_d=SIGMA_D, sigma_theta=SIGMA_THETA)
    kw: dict[str, Any] = {
        "sensors": (s, s),
        "steps": STEPS,
        "trials": 1,
        "dt": DT,
        "q": Q,
        "v_max": V_MAX,
        "rho": RHO,
        "x0": x0,
        "x_hat0": X_HAT0,
        "P0_diag": P0_DIAG,
        "sensor_start": SENSOR_START,
        "methods": ("GSR",),
    }
    kw.update(overrides)
    return TrackingConfig(**kw)


def _frac(mask: np.ndarray) -> float | None:
    return float(np.mean(mask)) if mask.size else None


def quoted(run: dict[str, Any], dt: float) -> dict[str, Any]:
    """The numbers Section 3.8 quotes, computed from one run's series.

    Parameters
    ----------
    run : dict
        A :func:`~activesense.experiments.tracking.run_trial` output: ``error`` (K + 1,) [m],
        ``trace`` (K + 1,) tr(P_{k|k,11}) [m^2], ``nees`` (K + 1,), ``target`` (K + 1, 2),
        ``sensors`` (K + 1, M, 2) [m].
    dt : float
        Time step [s].

    Returns
    -------
    dict
        ``initial_error_m`` e(0); ``first_step_error_m`` e(1); ``frac_later_below_0.05`` the
        fraction of k >= 2 with e(k) < 0.05 m; ``steady_sigma_per_axis_m`` sqrt(mean tr(P) / 2)
        and ``steady_sqrt_trace_m`` sqrt(mean tr(P)) over the second half (k > K / 2);
        ``frac_inside_3sigma`` the fraction of k >= 1 with e^T P^-1 e <= 9;
        ``target_speed_mps`` the true path's length over its duration; ``duration_s`` K dt;
        ``final_sensor_distance_m`` the mean true sensor-target distance at k = K;
        ``extent_m`` the width and height of the box holding every robot's path;
        ``outside_region_m`` how far any robot went outside [0, 4] x [0, 3] (0: never).
        None where the run is too short for a number.

    References
    ----------
    Chapter 3, Section 3.8 (its text on Figures 3.17-3.19).
    """
    e = np.asarray(run["error"], dtype=float)
    tr = np.asarray(run["trace"], dtype=float)
    eps = np.asarray(run["nees"], dtype=float)
    target = np.asarray(run["target"], dtype=float)
    sensors = np.asarray(run["sensors"], dtype=float)
    K = e.size - 1
    if K < 1 or tr.shape != e.shape or eps.shape != e.shape or target.shape != (K + 1, 2):
        raise ValueError(
            f"run needs error, trace, nees of one shape (K + 1,), K >= 1, and target (K + 1, 2);"
            f" got {e.shape}, {tr.shape}, {eps.shape}, {target.shape}"
        )
    steady = tr[K // 2 + 1 :]
    path = float(np.sum(np.hypot(*np.diff(target, axis=0).T)))
    pts = np.concatenate([target, sensors.reshape(-1, 2)])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    outside = max(0.0, -float(lo.min()), float(hi[0]) - REGION[0], float(hi[1]) - REGION[1])
    final_d = np.hypot(*(sensors[-1] - target[-1]).T)
    return {
        "initial_error_m": float(e[0]),
        "first_step_error_m": float(e[1]),
        "frac_later_below_0.05": _frac(e[2:] < ERROR_LEVEL),
        "steady_sigma_per_axis_m": math.sqrt(float(steady.mean()) / 2) if steady.size else None,
        "steady_sqrt_trace_m": math.sqrt(float(steady.mean())) if steady.size else None,
        "frac_inside_3sigma": _frac(eps[1:] <= NEES_3SIGMA),
        "target_speed_mps": path / (K * dt),
        "duration_s": K * dt,
        "final_sensor_distance_m": float(final_d.mean()),
        "extent_m": [float(hi[0] - lo[0]), float(hi[1] - lo[1])],
        "outside_region_m": outside,
    }


def run_study(
    cfg: TrackingConfig,
    progress: Callable[[Iterable[int], int], Iterable[int]] | None = None,
) -> dict[str, Any]:
    """Every trial of the Section 3.8 set-up with GSR; trial 0 is the figure run.

    Parameters
    ----------
    cfg : TrackingConfig
        Normally :func:`pioneer_config`'s; its ``trials`` are run (seeds [cfg.seed, t]).
    progress : callable, optional
        ``progress(iterable, total)`` wrapping the trial loop (a progress bar).

    Returns
    -------
    dict
        ``time`` (K + 1,) [s]; ``run`` trial 0's run_trial output; ``error``, ``trace``,
        ``nees`` (trials, K + 1); ``quoted`` one :func:`quoted` dict per trial.

    References
    ----------
    Chapter 3, Section 3.8, Figures 3.17-3.19.
    """
    trials = range(cfg.trials)
    it = progress(trials, cfg.trials) if progress is not None else trials
    runs = []
    for t in it:
        runs.append(run_trial(cfg, t, "GSR"))
    return {
        "time": np.arange(cfg.steps + 1) * cfg.dt,
        "run": runs[0],
        "error": np.array([r["error"] for r in runs]),
        "trace": np.array([r["trace"] for r in runs]),
        "nees": np.array([r["nees"] for r in runs]),
        "quoted": [quoted(r, cfg.dt) for r in runs],
    }


def _spread(values: list[Any]) -> dict[str, Any] | None:
    v = [x for x in values if x is not None]
    if not v:
        return None
    a = np.asarray(v, dtype=float)
    if a.ndim > 1:
        return {
            "median": np.median(a, axis=0).tolist(),
            "p5": np.percentile(a, 5, axis=0).tolist(),
            "p95": np.percentile(a, 95, axis=0).tolist(),
        }
    return {
        "median": float(np.median(a)),
        "p5": float(np.percentile(a, 5)),
        "p95": float(np.percentile(a, 95)),
    }


def summary(data: dict[str, Any]) -> dict[str, Any]:
    """The quoted numbers side by side: the text's, the figure run's, the trials' spread.

    Parameters
    ----------
    data : dict
        A :func:`run_study` output.

    Returns
    -------
    dict
        ``compare``: per key of :data:`TEXT`, ``{"text", "run0", "median", "p5", "p95"}``
        (the spread over the trials; with one trial it is that trial); ``consistency``: the
        position NEES verdict over the trials (:func:`activesense.experiments.consistency.
        verdict`, 2 dof, steps k >= 1); ``mean_nees``: its time average (2 when consistent).
    """
    qs = data["quoted"]
    compare: dict[str, Any] = {}
    for key in (*TEXT, "outside_region_m"):
        row: dict[str, Any] = {"text": TEXT.get(key), "run0": qs[0][key]}
        row.update(_spread([q[key] for q in qs]) or {"median": None, "p5": None, "p95": None})
        compare[key] = row
    out: dict[str, Any] = {"trials": len(qs), "compare": compare}
    eps = np.asarray(data["nees"], dtype=float)[:, 1:]
    if eps.shape[0] >= 2 and eps.shape[1] >= 1:
        v = verdict("target position (2 dof)", eps, 2)
        out["consistency"] = v.as_dict()
    out["mean_nees"] = float(eps.mean())
    return out
