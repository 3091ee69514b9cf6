"""Cooperative localization on real data (UTIAS MR.CLAM), against odometry only.

Three filters run over the same aligned run (:class:`activesense.datasets.AlignedRun`):

* ``odometry``: each robot integrates its own odometry (Eq. 5.1), no exteroceptive update;
* ``cl-robots``: CL with robot-to-robot range-bearing measurements only;
* ``cl-landmarks``: CL with robot-to-robot and known-landmark measurements.

Each robot propagates its own block tick by tick and keeps its accumulated transition; the
joint covariance is then propagated exactly (:func:`activesense.cl.propagate_joint`) and the
CL update runs with the QR-compressed form (Modified Householder QR, Eqs. 5.13-5.15) and
chi-square gating of outliers. Evaluation (position RMSE, pose NEES) is restricted to the
times inside each robot's ground-truth span.

References
----------
Dissertation (shared/seed), Chapter 5, Sections 5.3-5.5; Leung et al., IJRR 30(8), 2011.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from activesense.cl import (
    LandmarkObservations,
    RelativeObservations,
    cl_update,
    propagate_joint,
    propagate_robot,
)
from activesense.estimation.angles import wrap_angle

if TYPE_CHECKING:
    from activesense.datasets.mrclam import AlignedRun
    from activesense.datasets.mrclam_noise import NoiseFit

CONFIGS = ("odometry", "cl-robots", "cl-landmarks")
#: the noise fields of :class:`MrclamConfig`, in the order of ``--noise``
NOISE_FIELDS = ("sigma_v", "sigma_w", "sigma_range", "sigma_bearing")
#: the landmark measurements' noise fields of :class:`MrclamConfig` (None: the robots')
LANDMARK_FIELDS = ("sigma_range_landmark", "sigma_bearing_landmark")
#: default training interval: the first TRAIN_S seconds of a run (the rest is evaluated)
TRAIN_S = 300.0
#: default horizon of the noise fit (s): :mod:`activesense.datasets.mrclam_noise`
HORIZON_S = 10.0
#: candidate horizons (s) of :func:`choose_horizon` (``--horizon auto``)
HORIZONS = (10.0, 30.0, 60.0)


@dataclass(frozen=True)
class MrclamConfig:
    """Noise model and options of the MR.CLAM filters.

    Attributes
    ----------
    sigma_v : float or tuple of float
        Std of the linear-velocity noise (m/s); the odometry is commanded, not measured. A
        tuple gives one value per robot (robot ``i`` is MR.CLAM's ``Robot{i+1}``).
    sigma_w : float or tuple of float
        Std of the rotational-velocity noise (rad/s), one or per robot.
    sigma_range : float or tuple of float
        Std of range measurements (m), one or per observing robot.
    sigma_bearing : float or tuple of float
        Std of bearing measurements (rad), including the time-alignment error, one or per
        observing robot.
    sigma_range_landmark, sigma_bearing_landmark : float or tuple of float or None
        The same of the landmark measurements (None: ``sigma_range`` / ``sigma_bearing``, one
        noise for both kinds).
    init_sigma : tuple of float
        Std of the initial ``[x, y, phi]`` (the filters start from the ground truth).
    gate_prob : float or None
        Chi-square gate probability (None: no gating).
    method : str
        Update method of :func:`activesense.cl.cl_update`.
    """

    sigma_v: float | tuple[float, ...] = 0.08
    sigma_w: float | tuple[float, ...] = 0.15
    sigma_range: float | tuple[float, ...] = 0.12
    sigma_bearing: float | tuple[float, ...] = 0.04
    sigma_range_landmark: float | tuple[float, ...] | None = None
    sigma_bearing_landmark: float | tuple[float, ...] | None = None
    init_sigma: tuple = (0.02, 0.02, 0.02)
    gate_prob: float | None = 0.999
    method: str = "qr-modified"

    def __post_init__(self) -> None:
        for name in NOISE_FIELDS + LANDMARK_FIELDS:
            v = getattr(self, name)
            if v is None and name in LANDMARK_FIELDS:
                continue
            vals = np.atleast_1d(np.asarray(v, dtype=float))
            if vals.ndim != 1 or len(vals) == 0 or not np.all(np.isfinite(vals)) or vals.min() <= 0:
                raise ValueError(f"{name} must be > 0 (one, or one per robot), got {v!r}")
        if len(self.init_sigma) != 3 or min(self.init_sigma) <= 0.0:
            raise ValueError(f"init_sigma must be 3 positive numbers, got {self.init_sigma!r}")
        if self.gate_prob is not None and not 0.0 < self.gate_prob < 1.0:
            raise ValueError(f"gate_prob must be in (0, 1) or None, got {self.gate_prob!r}")

    def per_robot(self, name: str, n: int) -> np.ndarray:
        """The noise field ``name`` as ``(n,)`` values, one per robot.

        A landmark field that is None gives its robot-to-robot field
        (``sigma_range_landmark`` -> ``sigma_range``).

        Raises ValueError when a per-robot tuple is not of length ``n``.
        """
        if name in LANDMARK_FIELDS and getattr(self, name) is None:
            name = name.removesuffix("_landmark")
        vals = np.atleast_1d(np.asarray(getattr(self, name), dtype=float))
        if len(vals) == 1:
            return np.full(n, vals[0])
        if len(vals) != n:
            raise ValueError(f"{name} has {len(vals)} values, expected 1 or {n} (one per robot)")
        return vals


def run_filter(run: AlignedRun, config: MrclamConfig, mode: str) -> dict[str, Any]:
    """One filter over an aligned MR.CLAM run.

    Parameters
    ----------
    run : activesense.datasets.AlignedRun
    config : MrclamConfig
    mode : {"odometry", "cl-robots", "cl-landmarks"}

    Returns
    -------
    dict
        ``x`` (T, N, 3) estimates, ``P`` (T, N, 3, 3) marginal covariances, ``accepted`` and
        ``rejected`` measurement counts.
    """
    if mode not in CONFIGS:
        raise ValueError(f"mode must be one of {CONFIGS}, got {mode!r}")
    T, N = run.truth.shape[:2]
    x0 = run.truth[0].copy()
    if np.any(np.isnan(x0)):
        raise ValueError("ground truth must cover the first grid time for every robot")
    P = np.kron(np.eye(N), np.diag(np.square(config.init_sigma)))
    poses = x0.copy()
    sv, sw, sr, sb = (config.per_robot(f, N) for f in NOISE_FIELDS)
    odo_covs = [np.diag([sv[i] ** 2, sw[i] ** 2]) for i in range(N)]
    Rs = np.stack([np.diag([sr[i] ** 2, sb[i] ** 2]) for i in range(N)])  # by observer
    lr, lb = (config.per_robot(f, N) for f in LANDMARK_FIELDS)
    Rl = np.stack([np.diag([lr[i] ** 2, lb[i] ** 2]) for i in range(N)])  # landmarks, by observer
    xs = np.zeros((T, N, 3))
    Ps = np.zeros((T, N, 3, 3))
    xs[0] = poses
    Ps[0] = [P[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(N)]
    accepted = rejected = 0
    eye3 = np.eye(3)
    for k in range(1, T):
        Phis = np.empty((N, 3, 3))
        covs = np.empty((N, 3, 3))
        for i in range(N):
            pose, cov, acc = poses[i], P[3 * i : 3 * i + 3, 3 * i : 3 * i + 3], eye3
            for v, w, d in run.segments[k][i]:
                pose, cov, acc = propagate_robot(pose, cov, acc, v, w, d, odo_covs[i])
            poses[i], covs[i], Phis[i] = pose, cov, acc
        P = propagate_joint(P, Phis, covs)
        rel = lm = None
        if mode != "odometry" and len(run.rel[k]):
            r = run.rel[k]
            rel = RelativeObservations(
                r[:, :2].astype(np.int64), r[:, 2:4], Rs[r[:, 0].astype(np.int64)]
            )
        if mode == "cl-landmarks" and len(run.lm[k]):
            m = run.lm[k]
            lm = LandmarkObservations(
                m[:, 0].astype(np.int64),
                m[:, 1].astype(np.int64),
                m[:, 2:4],
                Rl[m[:, 0].astype(np.int64)],
            )
        if rel is not None or lm is not None:
            res = cl_update(
                poses.ravel(), P, rel, lm, run.landmarks, config.method, config.gate_prob
            )
            poses = res.x.reshape(N, 3).copy()
            P = res.P
            accepted += int(res.accepted.sum())
            rejected += int((~res.accepted).sum())
        xs[k] = poses
        Ps[k] = [P[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(N)]
    return {"x": xs, "P": Ps, "accepted": accepted, "rejected": rejected}


def evaluate(run: AlignedRun, est: dict[str, Any]) -> dict[str, np.ndarray]:
    """Per-robot position RMSE and mean pose NEES inside the ground-truth span.

    Returns
    -------
    dict
        ``rmse`` (N,) m, ``nees`` (N,) mean 3-dof NEES, ``err`` (T, N) position errors (NaN
        outside the span).
    """
    truth = run.truth
    e = est["x"] - truth
    e[..., 2] = wrap_angle(e[..., 2])
    valid = ~np.isnan(truth[..., 0])
    dist = np.hypot(e[..., 0], e[..., 1])
    rmse = np.array([np.sqrt(np.mean(dist[valid[:, i], i] ** 2)) for i in range(truth.shape[1])])
    nees = np.full(truth.shape[:2], np.nan)
    idx = np.nonzero(valid)
    ev = e[idx]
    nees[idx] = pose_nees(ev, est["P"][idx])
    return {
        "rmse": rmse,
        "nees": np.nanmean(nees, axis=0),
        "err": np.where(valid, dist, np.nan),
    }


def run_mrclam(
    run: AlignedRun, config: MrclamConfig | None = None, modes: Iterable[str] = CONFIGS
) -> dict[str, dict[str, dict[str, Any]]]:
    """All filters over one aligned run, with their evaluation.

    Returns
    -------
    dict
        ``mode -> {"est": run_filter(...), "eval": evaluate(...)}``.
    """
    config = config or MrclamConfig()
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for mode in modes:
        est = run_filter(run, config, mode)
        out[mode] = {"est": est, "eval": evaluate(run, est)}
    return out


def fitted_config(
    run: AlignedRun,
    train: tuple[float, float],
    horizon_s: float = HORIZON_S,
    pooled: bool = True,
    base: MrclamConfig | None = None,
    calibrate: bool = True,
    consistent: bool = True,
) -> tuple[MrclamConfig, NoiseFit]:
    """``base`` (default :class:`MrclamConfig`) with its noise fitted on a training interval
    of ``run`` (:func:`activesense.datasets.mrclam_noise.fit_noise`, gated at the config's
    gate probability, or 0.999 without one): odometry, robot-to-robot and landmark
    measurements each their own.

    With ``calibrate`` (the default) the odometry is calibrated first and the noise is that
    of the calibrated commands: run the filters on
    ``activesense.datasets.mrclam_noise.calibrated(run, fit.calibration)``.

    With ``consistent`` (the default) the measurement noise is then scaled until the CL
    filters are consistent on the training part itself (:func:`consistency_scales`); the
    scales are in ``fit.consistency``.

    Returns
    -------
    config : MrclamConfig
        Scalars when ``pooled``, per-robot tuples otherwise.
    fit : NoiseFit
    """
    from dataclasses import replace

    from activesense.datasets.mrclam import sub_run
    from activesense.datasets.mrclam_noise import calibrated, fit_noise

    base = base or MrclamConfig()
    fit = fit_noise(
        run,
        train,
        horizon_s,
        pooled=pooled,
        gate_prob=base.gate_prob or 0.999,
        calibrate=calibrate,
    )

    def pick(vals: tuple[float, ...]) -> float | tuple[float, ...]:
        return float(vals[0]) if pooled else tuple(float(v) for v in vals)

    cfg = replace(
        base,
        sigma_v=pick(fit.sigma_v),
        sigma_w=pick(fit.sigma_w),
        sigma_range=pick(fit.sigma_range),
        sigma_bearing=pick(fit.sigma_bearing),
        sigma_range_landmark=pick(fit.sigma_range_landmark),
        sigma_bearing_landmark=pick(fit.sigma_bearing_landmark),
    )
    if consistent:
        k0, k1 = _steps_of(run, train)
        cfg, scales = consistency_scales(calibrated(sub_run(run, k0, k1), fit.calibration), cfg)
        fit = replace(fit, consistency=scales)
    return cfg, fit


def _steps_of(run: AlignedRun, span: tuple[float, float]) -> tuple[int, int]:
    """The grid steps ``(k0, k1)`` of a time span (s from the run's first grid time)."""
    T = len(run.times)
    dt = float(run.times[-1] - run.times[0]) / (T - 1)
    k0 = int(round(float(span[0]) / dt))
    return k0, min(int(round(float(span[1]) / dt)), T - 1)


#: consistency scaling: the target mean pose NEES (3 dof), the tolerance on |log(NEES / 3)|,
#: the filter runs allowed per kind of measurement and the largest scale
NEES_TARGET = 3.0
NEES_TOL = 0.03
SCALE_RUNS = 6
SCALE_MAX = 10.0


def consistency_scales(
    part: AlignedRun, cfg: MrclamConfig
) -> tuple[MrclamConfig, dict[str, dict[str, float]]]:
    """The measurement noise scaled until the CL filters are consistent on a training part.

    The residual fit of the range-bearing noise (:mod:`activesense.datasets.mrclam_noise`)
    counts the time correlation of the errors only on average over its windows; the filter,
    which takes the measurements as independent, can still be overconfident. So, on the
    training part alone (``part``: from its first step, calibrated commands), each kind of
    measurement's sigmas (range and bearing together) are multiplied by the factor ``f >= 1``
    at which its filter's mean pose NEES is ``NEES_TARGET`` (3: a consistent filter): first
    the robot-to-robot noise with the ``cl-robots`` filter, then the landmark noise with the
    ``cl-landmarks`` filter. ``f`` is found by a secant search on ``log NEES`` against
    ``log f`` (at most ``SCALE_RUNS`` filter runs per kind, to within ``NEES_TOL``); a filter
    already at or below the target keeps ``f = 1`` (the noise is never made smaller than the
    residuals say). The NEES is the mean over the robots with ground truth in ``part``; with
    none, nothing is scaled. No data outside ``part`` enter.

    Returns
    -------
    config : MrclamConfig
        ``cfg`` with its scaled sigmas (the landmark fields set).
    scales : dict
        ``{"robot": {...}, "landmark": {...}}``, each ``{"scale", "nees_before", "nees",
        "runs"}`` (training-part NEES before and after).

    References
    ----------
    Bar-Shalom, Li and Kirubarajan, Estimation with Applications to Tracking and Navigation,
    Sec. 5.4 (NEES); Chen et al., "Weak in the NEES?: Auto-tuning Kalman filters with
    Bayesian optimization", FUSION 2018 (noise tuned on NEES against ground truth).
    """
    from dataclasses import replace

    if cfg.sigma_range_landmark is None or cfg.sigma_bearing_landmark is None:  # the robots'
        cfg = replace(
            cfg,
            sigma_range_landmark=cfg.sigma_range_landmark or cfg.sigma_range,
            sigma_bearing_landmark=cfg.sigma_bearing_landmark or cfg.sigma_bearing,
        )
    out: dict[str, dict[str, float]] = {}
    for kind, mode, fields in (
        ("robot", "cl-robots", ("sigma_range", "sigma_bearing")),
        ("landmark", "cl-landmarks", LANDMARK_FIELDS),
    ):
        base = cfg

        def scaled(f: float, base: MrclamConfig = base, fields: tuple = fields) -> MrclamConfig:
            new: dict[str, Any] = {n: _scale(getattr(base, n), f) for n in fields}
            return replace(base, **new)

        def nees(f: float, mode: str = mode, scaled: Any = scaled) -> float:
            per_robot = evaluate(part, run_filter(part, scaled(f), mode))["nees"]
            if not np.any(np.isfinite(per_robot)):  # no ground truth to judge by
                return math.nan
            return float(np.nanmean(per_robot))  # robots with ground truth in the part

        f, n0 = 1.0, nees(1.0)
        tried = [(1.0, n0)]
        if n0 > NEES_TARGET:  # (NaN: not, and f stays 1)
            f_prev, n_prev = 1.0, n0
            f = min(SCALE_MAX, math.sqrt(n0 / NEES_TARGET))  # NEES ~ 1 / f^2 to start
            for _ in range(SCALE_RUNS - 1):
                n = nees(f)
                if not math.isfinite(n) or n <= 0.0:
                    break
                tried.append((f, n))
                if abs(math.log(n / NEES_TARGET)) < NEES_TOL or f >= SCALE_MAX:
                    break
                slope = (math.log(n) - math.log(n_prev)) / (math.log(f) - math.log(f_prev))
                slope = min(slope, -0.1)  # NEES falls as the noise grows; guard a flat step
                step = (math.log(NEES_TARGET) - math.log(n)) / slope
                f_prev, n_prev = f, n
                f = min(SCALE_MAX, max(1.0, math.exp(math.log(f) + max(-1.0, min(1.0, step)))))
                if f == f_prev:  # held at a bound
                    break
            f, _ = min(tried, key=lambda t: abs(math.log(t[1] / NEES_TARGET)))
        cfg = scaled(f)
        out[kind] = {
            "scale": float(f),
            "nees_before": float(n0),
            "nees": float(dict(tried)[f]),
            "runs": len(tried),
        }
    return cfg, out


def _scale(v: float | tuple[float, ...], f: float) -> float | tuple[float, ...]:
    return tuple(float(x) * f for x in v) if isinstance(v, tuple) else float(v) * f


def choose_horizon(*args: Any, **kwargs: Any) -> tuple[float, dict[float, dict[str, float]]]:
    """The horizon chosen on the training part alone and the candidates' NEES: the first two
    of :func:`choose_fitted_config` (same parameters)."""
    best, table, _, _ = choose_fitted_config(*args, **kwargs)
    return best, table


def choose_fitted_config(
    run: AlignedRun,
    train: tuple[float, float],
    candidates: Iterable[float] = HORIZONS,
    pooled: bool = True,
    base: MrclamConfig | None = None,
    calibrate: bool = True,
    consistent: bool = True,
) -> tuple[float, dict[float, dict[str, float]], MrclamConfig, NoiseFit]:
    """The horizon chosen on the training part alone, with its fitted config.

    For each candidate ``H`` the noise is fitted on ``train`` (:func:`fitted_config`) and the
    three filters run over the training part itself (from its first step, on the calibrated
    commands); the chosen ``H`` is the one whose worst mode is closest to consistency:
    ``min_H max_mode |log(NEES_mode / 3)|`` (mean pose NEES, 3 dof). No evaluation data enter.
    A candidate that cannot be fitted (too few windows in ``train``) is left out.

    Returns
    -------
    horizon_s : float
    nees : dict
        ``H -> {mode: training-part mean NEES}`` of the candidates fitted.
    config, fit : MrclamConfig, NoiseFit
        :func:`fitted_config` of the chosen horizon (not to be fitted again).
    """
    from activesense.datasets.mrclam import sub_run
    from activesense.datasets.mrclam_noise import calibrated

    cands = [float(h) for h in candidates]
    if not cands or not all(np.isfinite(h) and h > 0 for h in cands):
        raise ValueError(f"candidates must be horizons > 0, got {cands!r}")
    k0, k1 = _steps_of(run, train)
    table: dict[float, dict[str, float]] = {}
    fits: dict[float, tuple[MrclamConfig, NoiseFit]] = {}
    for h in cands:
        try:
            cfg, fit = fitted_config(
                run, train, h, pooled=pooled, base=base, calibrate=calibrate, consistent=consistent
            )
        except ValueError:  # too few windows of this horizon in the training part: not a choice
            continue
        fits[h] = cfg, fit
        part = calibrated(sub_run(run, k0, k1), fit.calibration)
        table[h] = {
            m: float(np.mean(evaluate(part, run_filter(part, cfg, m))["nees"])) for m in CONFIGS
        }
    if not table:
        raise ValueError(f"no candidate horizon {cands} can be fitted on {train!r}")
    best = min(table, key=lambda h: max(abs(np.log(v / 3.0)) for v in table[h].values()))
    return best, table, *fits[best]


def pose_nees(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Normalized estimation error squared ``e^T P^{-1} e`` of each pose.

    Parameters
    ----------
    err : (..., 3) ndarray
        Pose errors (estimate minus truth, heading wrapped).
    P : (..., 3, 3) ndarray
        Their covariances.

    Returns
    -------
    (...) ndarray
        NEES; chi-square with 3 dof (mean 3) when the filter is consistent.

    References
    ----------
    Dissertation, Chapter 5, Section 5.6 (the CL filters' evaluation); Bar-Shalom, Li and
    Kirubarajan, Estimation with Applications to Tracking and Navigation, Sec. 5.4 (NEES).
    """
    return np.einsum("...i,...i->...", err, np.linalg.solve(P, err[..., None])[..., 0])
