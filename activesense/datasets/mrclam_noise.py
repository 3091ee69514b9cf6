"""Noise of an MR.CLAM run estimated from its ground truth, on the filter's own horizon.

The CL filters of :mod:`activesense.experiments.mrclam` model the commanded velocities as
``[v, omega] + w`` with ``w`` white of covariance ``diag(sigma_v^2, sigma_omega^2)`` on every
odometry piece of duration ``d_j`` (Eq. 5.1: the pose noise of a piece is ``G C_w G^T`` with
``G`` proportional to ``d_j``), and each range-bearing measurement as independent with
``diag(sigma_r^2, sigma_b^2)``. On MR.CLAM neither error is white: commanded-velocity errors
and the residuals of repeated measurements of one subject are correlated over seconds. A
white model fitted sample by sample is then overconfident over any longer span. The
procedure here fits the white model's parameters so that it predicts the right variance over
a horizon ``H`` (seconds), the span over which the filter accumulates errors:

* odometry: over consecutive windows of ``H`` inside the training interval, the along-track
  distance error ``e_v = sum_k (Delta s_k^truth - sum_j v_j d_j)`` and the heading error
  ``e_omega = sum_k (Delta phi_k^truth - sum_j omega_j d_j)``; the filter predicts for them
  the variances ``sigma^2 S`` with ``S = sum_j d_j^2`` over the window's pieces, so
  ``sigma^2`` is the (gated) maximum-likelihood scale of ``e / sqrt(S)``
  (:func:`fit_scale`);
* measurements: residuals ``range - |p_s - p_o|`` and ``bearing - (atan2(...) - phi_o)``
  against the ground truth at the step where the filter processes them (so time-alignment
  error is included), gated by a robust (MAD) scale against misidentified barcodes; then
  grouped by (observer, subject, window of ``H``): ``n`` residuals whose errors are
  correlated, taken by the filter as independent, are consistent when ``sigma^2 = n ebar^2``
  on average, ``ebar`` the group mean (:func:`fit_correlated`). With uncorrelated
  residuals this is the ordinary variance; with correlation ``rho`` it is
  ``sigma^2 (1 + (n - 1) rho)``.

Both are fitted per robot (observer) or pooled over the team.

Before the noise, each robot's odometry is calibrated on the same training windows
(:func:`fit_calibration`): commanded velocities are systematically off (a speed scale of a few
per cent on MR.CLAM), which no white noise can absorb. The calibrated commands are

    v' = a v,    omega' = b omega + c m,

with ``m = 1`` on a piece with a non-zero command and 0 on a stationary one (a robot commanded
to stand still does not turn), ``(a, b, c)`` fitted per robot by least squares of the
window's true along-track distance on ``sum_j v_j d_j`` and of its true heading change on
``(sum_j omega_j d_j, sum_j m_j d_j)``, weighted by ``1 / S`` (the filter's own variance
factor, Eq. 5.1) and gated against outliers (:func:`fit_linear`).
:func:`calibrated` applies them to a run; the noise is then fitted on the calibrated
residuals. No number of any dataset enters the procedure.

References
----------
Dissertation (shared/seed), Chapter 5, Section 5.3.1, Eq. (5.1) (odometry propagation) and
Section 5.3.2, Eq. (5.2) (range-bearing measurements); Leung et al., IJRR 30(8), 2011 (the dataset).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from scipy import stats

from activesense.estimation.angles import wrap_angle

if TYPE_CHECKING:
    from activesense.datasets.mrclam import AlignedRun

FloatArray = npt.NDArray[np.float64]


def _gate_factor(gate_prob: float) -> tuple[float, float]:
    """Gate ``g`` (in sigmas, 1 dof) of probability ``gate_prob`` and ``c(g)``, the variance
    of a standard normal truncated to ``|z| <= g``: ``1 - 2 g phi(g) / (2 Phi(g) - 1)``."""
    g = math.sqrt(float(stats.chi2.ppf(gate_prob, 1)))
    c = 1.0 - 2.0 * g * float(stats.norm.pdf(g)) / (2.0 * float(stats.norm.cdf(g)) - 1.0)
    return g, c


def _check_prob(gate_prob: float) -> float:
    gate_prob = float(gate_prob)
    if not 0.0 < gate_prob < 1.0:
        raise ValueError(f"gate_prob must be in (0, 1), got {gate_prob!r}")
    return gate_prob


@dataclass(frozen=True)
class ScaleFit:
    """A fitted noise scale.

    Attributes
    ----------
    sigma : float
        The fitted standard deviation (units of ``e / sqrt(S)``).
    n : int
        Samples given.
    inliers : int
        Samples inside the final gate.
    """

    sigma: float
    n: int
    inliers: int


def fit_scale(
    e: npt.ArrayLike, S: npt.ArrayLike | None = None, gate_prob: float = 0.999, iters: int = 50
) -> ScaleFit:
    """Gated maximum-likelihood ``sigma`` of ``e_m ~ N(0, sigma^2 S_m)``.

    Starts from the robust scale ``1.4826 median |z|`` of ``z = e / sqrt(S)``, then iterates:
    keep ``|z| <= g sigma`` (``g`` the two-sided gate of probability ``gate_prob``), set
    ``sigma^2 = mean(z^2 | kept) / c(g)`` with ``c(g)`` the variance of a standard normal
    truncated at ``g`` (so that Gaussian data are not biased low by the gate).

    Parameters
    ----------
    e : (m,) array_like
        Errors.
    S : (m,) array_like, optional
        Their variance factors, > 0 (default 1).
    gate_prob : float
        Gate probability in (0, 1).
    iters : int
        At most this many iterations (it stops when the kept set no longer changes).

    Returns
    -------
    ScaleFit

    References
    ----------
    Dissertation, Chapter 5, Eq. (5.1) (the variance ``G C_w G^T`` the windows are scaled by).
    """
    e = np.asarray(e, dtype=float).ravel()
    S = np.ones_like(e) if S is None else np.asarray(S, dtype=float).ravel()
    if e.shape != S.shape:
        raise ValueError(f"e and S must have one shape, got {e.shape} and {S.shape}")
    if len(e) < 2:
        raise ValueError(f"need at least 2 samples to fit a scale, got {len(e)}")
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(S)) and np.all(S > 0)):
        raise ValueError("e must be finite and S finite and > 0")
    g, c = _gate_factor(_check_prob(gate_prob))
    z = e / np.sqrt(S)
    sigma = 1.4826 * float(np.median(np.abs(z)))
    if sigma == 0.0:
        sigma = float(np.sqrt(np.mean(z**2)))
    keep = np.abs(z) <= g * sigma
    for _ in range(iters):
        if keep.sum() < 2:
            break
        sigma = math.sqrt(float(np.mean(z[keep] ** 2)) / c)
        new = np.abs(z) <= g * sigma
        if np.array_equal(new, keep):
            break
        keep = new
    return ScaleFit(sigma=sigma, n=len(e), inliers=int(keep.sum()))


@dataclass(frozen=True)
class CorrelatedFit:
    """A measurement noise fitted for time-correlated residuals.

    Attributes
    ----------
    sigma : float
        Effective standard deviation: ``sqrt(mean over groups of n_g ebar_g^2)``.
    sigma_white : float
        Gated sample-by-sample standard deviation (:func:`fit_scale`).
    n : int
        Residuals given.
    inliers : int
        Residuals inside the gate of ``sigma_white``.
    groups : int
        Groups (observer, subject, window) of inliers.
    """

    sigma: float
    sigma_white: float
    n: int
    inliers: int
    groups: int


def fit_correlated(
    e: npt.ArrayLike, group: npt.ArrayLike, gate_prob: float = 0.999
) -> CorrelatedFit:
    """Effective ``sigma`` of residuals correlated within groups.

    The residuals are gated by :func:`fit_scale` (outliers, e.g. misidentified barcodes, are
    dropped); of the inliers, group ``g`` of ``n_g`` residuals has mean ``ebar_g``. A filter
    that takes the group's residuals as independent of variance ``sigma^2`` gives their mean
    the variance ``sigma^2 / n_g``; matching it to ``ebar_g^2`` on average gives
    ``sigma^2 = mean_g(n_g ebar_g^2)``.

    Parameters
    ----------
    e : (m,) array_like
        Residuals.
    group : (m,) array_like of int
        Group label of each residual.
    gate_prob : float
        Gate probability of the outlier gate.

    Returns
    -------
    CorrelatedFit

    References
    ----------
    Dissertation, Chapter 5, Section 5.3.2, Eq. (5.2) (independent measurement noise).
    """
    e = np.asarray(e, dtype=float).ravel()
    group = np.asarray(group).ravel()
    if e.shape != group.shape:
        raise ValueError(f"e and group must have one shape, got {e.shape} and {group.shape}")
    white = fit_scale(e, None, gate_prob)
    g, _ = _gate_factor(gate_prob)
    keep = np.abs(e) <= g * white.sigma
    labels, inv = np.unique(group[keep], return_inverse=True)
    n_g = np.bincount(inv).astype(float)
    ebar = np.bincount(inv, weights=e[keep]) / n_g
    sigma = math.sqrt(float(np.mean(n_g * ebar**2)))
    return CorrelatedFit(
        sigma=sigma, sigma_white=white.sigma, n=len(e), inliers=int(keep.sum()), groups=len(labels)
    )


@dataclass(frozen=True)
class OdometryWindows:
    """Odometry errors of one robot over windows of the horizon.

    Attributes
    ----------
    e_v : (m,) ndarray
        Along-track distance error, truth minus commanded (m).
    e_w : (m,) ndarray
        Heading-change error, truth minus commanded (rad).
    S : (m,) ndarray
        ``sum_j d_j^2`` over the window's odometry pieces (s^2).
    ds, dth : (m,) ndarray
        True along-track distance (m) and heading change (rad) of the window.
    v_d, w_d, moving : (m,) ndarray
        ``sum_j v_j d_j`` (m), ``sum_j omega_j d_j`` (rad) and ``sum_j m_j d_j`` (s, the time
        under a non-zero command) of the window's commanded pieces.
    """

    e_v: FloatArray
    e_w: FloatArray
    S: FloatArray
    ds: FloatArray
    dth: FloatArray
    v_d: FloatArray
    w_d: FloatArray
    moving: FloatArray


def odometry_windows(run: AlignedRun, robot: int, steps: int, lo: int, hi: int) -> OdometryWindows:
    """Commanded-vs-truth errors of one robot over consecutive windows of ``steps`` steps.

    Parameters
    ----------
    run : AlignedRun
    robot : int
        0-based robot index.
    steps : int
        Window length in grid steps (the horizon ``H = steps dt``), >= 1.
    lo, hi : int
        Grid steps ``lo < k <= hi`` are used (step k covers ``[t_{k-1}, t_k]``); windows
        with a step outside the ground-truth span are skipped.

    Returns
    -------
    OdometryWindows

    References
    ----------
    Dissertation, Chapter 5, Eq. (5.1).
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps!r}")
    truth = run.truth[:, robot]
    ks = np.arange(max(lo, 0) + 1, min(hi, len(run.times) - 1) + 1)
    ds_c = np.array(
        [float(np.sum(s[:, 0] * s[:, 2])) for s in (run.segments[k][robot] for k in ks)]
    )
    dth_c = np.array(
        [float(np.sum(s[:, 1] * s[:, 2])) for s in (run.segments[k][robot] for k in ks)]
    )
    S_k = np.array([float(np.sum(s[:, 2] ** 2)) for s in (run.segments[k][robot] for k in ks)])
    mv_k = np.array([float(np.sum(s[_moving(s), 2])) for s in (run.segments[k][robot] for k in ks)])
    a, b = truth[ks - 1], truth[ks]
    dth = np.asarray(wrap_angle(b[:, 2] - a[:, 2]), dtype=float)
    mid = a[:, 2] + 0.5 * dth
    ds = (b[:, 0] - a[:, 0]) * np.cos(mid) + (b[:, 1] - a[:, 1]) * np.sin(mid)
    ok = np.isfinite(ds) & np.isfinite(dth)
    m = len(ks) // steps
    shape = (m, steps)
    okw = ok[: m * steps].reshape(shape).all(axis=1) if m else np.zeros(0, bool)

    def wsum(x: FloatArray) -> FloatArray:
        return np.nan_to_num(x[: m * steps]).reshape(shape).sum(axis=1)[okw]

    return OdometryWindows(
        e_v=wsum(ds - ds_c),
        e_w=wsum(dth - dth_c),
        S=wsum(S_k),
        ds=wsum(ds),
        dth=wsum(dth),
        v_d=wsum(ds_c),
        w_d=wsum(dth_c),
        moving=wsum(mv_k),
    )


def _moving(seg: FloatArray) -> npt.NDArray[np.bool_]:
    """Pieces ``[v, omega, d]`` with a non-zero command."""
    return (seg[:, 0] != 0.0) | (seg[:, 1] != 0.0)


@dataclass(frozen=True)
class LinearFit:
    """A gated weighted least-squares fit of ``y = X beta + e``, ``e_m ~ N(0, sigma^2 S_m)``.

    Attributes
    ----------
    coef : (p,) ndarray
        ``beta``.
    se : (p,) ndarray
        Its standard errors, ``sqrt(diag(sigma^2 (X^T W X)^{-1}))`` over the inliers,
        ``W = diag(1 / S)``: valid for independent errors (correlated ones make them low).
    sigma : float
        Residual scale (units of ``e / sqrt(S)``).
    n : int
        Samples given.
    inliers : int
        Samples inside the final gate (all of them without a gate).
    """

    coef: FloatArray
    se: FloatArray
    sigma: float
    n: int
    inliers: int


def fit_linear(
    y: npt.ArrayLike,
    X: npt.ArrayLike,
    S: npt.ArrayLike | None = None,
    gate_prob: float | None = 0.999,
    iters: int = 50,
) -> LinearFit:
    """Weighted least squares ``min sum_m (y_m - x_m^T beta)^2 / S_m``, gated against outliers.

    Without a gate (``gate_prob=None``) it is the closed form
    ``beta = (X^T W X)^{-1} X^T W y``, ``sigma^2 = r^T W r / (n - p)``. With one, it starts
    from that fit, keeps the samples with ``|r_m| / sqrt(S_m) <= g sigma`` (``sigma`` first
    the robust ``1.4826 median``, then the kept samples' scale corrected by ``c(g)`` as in
    :func:`fit_scale`) and refits on them until the kept set no longer changes. A gate that
    would leave fewer than ``p + 2`` samples (or a rank-deficient set) is not applied: the
    last set is kept (all samples at first), as ``inliers`` reports.

    Parameters
    ----------
    y : (n,) array_like
        Observations.
    X : (n, p) array_like
        Regressors, full column rank.
    S : (n,) array_like, optional
        Variance factors, > 0 (default 1).
    gate_prob : float or None
        Gate probability in (0, 1); None: no gate.
    iters : int
        At most this many refits.

    Returns
    -------
    LinearFit

    References
    ----------
    Dissertation, Chapter 5, Eq. (5.1) (the variance factor ``S`` of a window).
    """
    y = np.asarray(y, dtype=float).ravel()
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    n, p = X.shape if X.ndim == 2 else (0, 0)
    if X.ndim != 2 or n != len(y):
        raise ValueError(f"X must be (n, p) with n = len(y) = {len(y)}, got {X.shape}")
    S = np.ones_like(y) if S is None else np.asarray(S, dtype=float).ravel()
    if S.shape != y.shape:
        raise ValueError(f"y and S must have one shape, got {y.shape} and {S.shape}")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(X)) and np.all(np.isfinite(S))):
        raise ValueError("y, X and S must be finite")
    if np.any(S <= 0):
        raise ValueError("S must be > 0")
    if n < p + 2:
        raise ValueError(f"need at least {p + 2} samples for {p} coefficients, got {n}")
    sw = 1.0 / np.sqrt(S)
    A, b = X * sw[:, None], y * sw
    if np.linalg.matrix_rank(A) < p:
        raise ValueError(f"the regressors are rank deficient (rank < {p}): nothing to fit")

    def solve(keep: npt.NDArray[np.bool_]) -> tuple[FloatArray, FloatArray]:
        beta = np.linalg.lstsq(A[keep], b[keep], rcond=None)[0]
        return beta, b - A @ beta

    keep = np.ones(n, dtype=bool)
    beta, z = solve(keep)
    c = 1.0
    if gate_prob is not None:
        g, c = _gate_factor(_check_prob(gate_prob))
        sigma = 1.4826 * float(np.median(np.abs(z)))
        if sigma == 0.0:
            sigma = math.sqrt(float(np.mean(z**2)))
        new = np.abs(z) <= g * sigma
        for _ in range(iters):
            if new.sum() < p + 2 or np.linalg.matrix_rank(A[new]) < p:
                if keep.all():  # never gated: the plain fit's scale
                    c = 1.0
                break  # too few samples left to fit on: keep the last set (inliers says so)
            keep = new
            beta, z = solve(keep)
            sigma = math.sqrt(float(np.sum(z[keep] ** 2)) / (keep.sum() - p) / c)
            new = np.abs(z) <= g * sigma
            if np.array_equal(new, keep):
                break
    m = int(keep.sum())
    sigma = math.sqrt(float(np.sum(z[keep] ** 2)) / (m - p) / c)
    cov = sigma**2 * np.linalg.inv(A[keep].T @ A[keep])
    return LinearFit(coef=beta, se=np.sqrt(np.diag(cov)), sigma=sigma, n=n, inliers=m)


@dataclass(frozen=True)
class OdometryCalibration:
    """Per-robot calibration of commanded velocities: ``v' = a v``, ``omega' = b omega + c m``.

    ``m`` is 1 on a piece with a non-zero command, 0 on a stationary one.

    Attributes
    ----------
    scale_v, scale_w, bias_w : tuple of float
        ``a`` (1), ``b`` (1), ``c`` (rad/s) of each robot (robot ``i``: MR.CLAM's
        ``Robot{i+1}``); scales > 0.
    se_scale_v, se_scale_w, se_bias_w : tuple of float
        Their standard errors (:class:`LinearFit`; NaN when not fitted).
    windows : tuple of int
        Training windows each robot's fit used (inliers of the heading fit).
    """

    scale_v: tuple[float, ...]
    scale_w: tuple[float, ...]
    bias_w: tuple[float, ...]
    se_scale_v: tuple[float, ...] = ()
    se_scale_w: tuple[float, ...] = ()
    se_bias_w: tuple[float, ...] = ()
    windows: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.scale_v)
        if n == 0 or len(self.scale_w) != n or len(self.bias_w) != n:
            raise ValueError(
                f"scale_v, scale_w, bias_w must have one length >= 1, got {len(self.scale_v)}, "
                f"{len(self.scale_w)}, {len(self.bias_w)}"
            )
        for name in ("scale_v", "scale_w"):
            vals = getattr(self, name)
            if not all(math.isfinite(v) and v > 0.0 for v in vals):
                raise ValueError(f"{name} must be finite and > 0, got {vals!r}")
        if not all(math.isfinite(v) for v in self.bias_w):
            raise ValueError(f"bias_w must be finite, got {self.bias_w!r}")
        for name in ("se_scale_v", "se_scale_w", "se_bias_w", "windows"):
            if len(getattr(self, name)) not in (0, n):
                raise ValueError(f"{name} must be empty or of length {n}")

    @classmethod
    def from_rows(cls, rows: npt.ArrayLike) -> OdometryCalibration:
        """From ``(N, 3)`` rows ``[scale_v, scale_w, bias_w]`` (a scenario's form)."""
        a = np.asarray(rows, dtype=float)
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"expected rows [scale_v, scale_w, bias_w], got shape {a.shape}")
        return cls(tuple(a[:, 0]), tuple(a[:, 1]), tuple(a[:, 2]))

    def rows(self) -> list[list[float]]:
        """``[[scale_v, scale_w, bias_w], ...]``, one per robot."""
        return [
            [float(a), float(b), float(c)]
            for a, b, c in zip(self.scale_v, self.scale_w, self.bias_w, strict=True)
        ]

    def as_dict(self) -> dict[str, object]:
        """A JSON-ready view."""
        return {
            k: [float(v) for v in getattr(self, k)]
            for k in (
                "scale_v",
                "scale_w",
                "bias_w",
                "se_scale_v",
                "se_scale_w",
                "se_bias_w",
                "windows",
            )
        }


def _grid(run: AlignedRun, train: tuple[float, float], horizon_s: float) -> tuple[int, int, int]:
    """``(lo, hi, steps)``: the training interval in grid steps and the horizon in steps."""
    t_lo, t_hi = (float(t) for t in train)
    if not (math.isfinite(t_lo) and math.isfinite(t_hi) and 0.0 <= t_lo < t_hi):
        raise ValueError(f"train must be an interval 0 <= t_lo < t_hi, got {train!r}")
    horizon_s = float(horizon_s)
    if not math.isfinite(horizon_s) or horizon_s <= 0.0:
        raise ValueError(f"horizon_s must be > 0, got {horizon_s!r}")
    T = len(run.times)
    # the grid step, from the whole span (Unix stamps: one difference has ~1e-7 s of round-off)
    dt = float(run.times[-1] - run.times[0]) / (T - 1) if T > 1 else 1.0
    steps = max(1, int(round(horizon_s / dt)))
    return int(round(t_lo / dt)), int(round(t_hi / dt)), steps


def fit_calibration(
    run: AlignedRun,
    train: tuple[float, float],
    horizon_s: float = 10.0,
    gate_prob: float | None = 0.999,
) -> OdometryCalibration:
    """Each robot's odometry calibration, fitted on the windows of a training interval.

    Per robot, over consecutive windows of ``H`` (:func:`odometry_windows`) with odometry:
    ``ds = a sum_j v_j d_j`` and ``dth = b sum_j omega_j d_j + c sum_j m_j d_j`` by
    :func:`fit_linear` with the variance factors ``S = sum_j d_j^2`` of the filter's model.

    Parameters
    ----------
    run : AlignedRun
    train : (float, float)
        Training interval (s from ``run.times[0]``).
    horizon_s : float
        Window length (s), rounded to whole grid steps.
    gate_prob : float or None
        Outlier gate of the fits.

    Returns
    -------
    OdometryCalibration

    References
    ----------
    Dissertation, Chapter 5, Eq. (5.1) (the commanded velocities the filter propagates).
    """
    lo, hi, steps = _grid(run, train, horizon_s)
    out: dict[str, list[float]] = {k: [] for k in ("a", "b", "c", "sa", "sb", "sc", "n")}
    for i in range(run.truth.shape[1]):
        w = odometry_windows(run, i, steps, lo, hi)
        use = w.S > 0
        if use.sum() < 4:  # 2 coefficients of the heading fit, and 2 degrees of freedom
            raise ValueError(
                f"robot {i}: fewer than 4 odometry windows of {steps} steps in the training "
                f"interval {train!r} to calibrate on, got {int(use.sum())}"
            )
        try:
            fv = fit_linear(w.ds[use], w.v_d[use], w.S[use], gate_prob)
            fw = fit_linear(w.dth[use], np.c_[w.w_d[use], w.moving[use]], w.S[use], gate_prob)
        except ValueError as exc:
            raise ValueError(
                f"robot {i}: odometry calibration on {train!r} ({int(use.sum())} windows of "
                f"{steps} steps): {exc}"
            ) from None
        if fv.coef[0] <= 0.0 or fw.coef[0] <= 0.0:
            raise ValueError(
                f"robot {i}: fitted odometry scales must be > 0, got v {fv.coef[0]!r}, "
                f"omega {fw.coef[0]!r} (commands unrelated to the motion?)"
            )
        out["a"].append(float(fv.coef[0]))
        out["sa"].append(float(fv.se[0]))
        out["b"].append(float(fw.coef[0]))
        out["c"].append(float(fw.coef[1]))
        out["sb"].append(float(fw.se[0]))
        out["sc"].append(float(fw.se[1]))
        out["n"].append(fw.inliers)
    return OdometryCalibration(
        scale_v=tuple(out["a"]),
        scale_w=tuple(out["b"]),
        bias_w=tuple(out["c"]),
        se_scale_v=tuple(out["sa"]),
        se_scale_w=tuple(out["sb"]),
        se_bias_w=tuple(out["sc"]),
        windows=tuple(int(n) for n in out["n"]),
    )


def calibrated(run: AlignedRun, calibration: OdometryCalibration | None) -> AlignedRun:
    """The run with every robot's commanded pieces calibrated (a new run; ``run`` untouched).

    ``v' = a v`` and ``omega' = b omega + c m`` on every piece ``[v, omega, d]``
    (``m = 1`` for a non-zero command): what the filter then propagates (Eq. 5.1). None: the
    run itself.

    Raises ValueError when the calibration is not of one row per robot.
    """
    from activesense.datasets.mrclam import AlignedRun as _Run

    if calibration is None:
        return run
    N = run.truth.shape[1]
    if len(calibration.scale_v) != N:
        raise ValueError(f"the calibration has {len(calibration.scale_v)} robots, the run {N}")
    a = np.asarray(calibration.scale_v)
    b = np.asarray(calibration.scale_w)
    c = np.asarray(calibration.bias_w)

    def one(seg: FloatArray, i: int) -> FloatArray:
        out = seg.copy()
        if len(seg):
            out[:, 0] = a[i] * seg[:, 0]
            out[:, 1] = b[i] * seg[:, 1] + c[i] * _moving(seg)
        return out

    return _Run(
        times=run.times,
        truth=run.truth,
        segments=[[one(s, i) for i, s in enumerate(step)] for step in run.segments],
        rel=run.rel,
        lm=run.lm,
        landmarks=run.landmarks,
    )


@dataclass(frozen=True)
class Residuals:
    """Range-bearing residuals against the ground truth.

    Attributes
    ----------
    step, observer, subject : (m,) ndarray of int
        Grid step processed at, 0-based observer, subject (robots ``0..N-1``, landmark ``j``
        as ``N + j``).
    e_r, e_b : (m,) ndarray
        Range (m) and bearing (rad) residuals.
    """

    step: npt.NDArray[np.int64]
    observer: npt.NDArray[np.int64]
    subject: npt.NDArray[np.int64]
    e_r: FloatArray
    e_b: FloatArray


def measurement_residuals(run: AlignedRun, lo: int, hi: int, landmarks: bool = True) -> Residuals:
    """Residuals of the measurements processed at steps ``lo <= k <= hi``.

    The prediction is the range-bearing of the subject from the observer at the ground truth
    of step k (where the filter processes them); measurements without ground truth of both
    ends are skipped.

    References
    ----------
    Dissertation, Chapter 5, Section 5.3.2, Eq. (5.2) (range-bearing measurement model).
    """
    N = run.truth.shape[1]
    rows = []
    for k in range(max(lo, 0), min(hi, len(run.times) - 1) + 1):
        sources = [(run.rel[k], False)] + ([(run.lm[k], True)] if landmarks else [])
        for r, is_lm in sources:
            if not len(r):
                continue
            o = r[:, 0].astype(np.int64)
            s = r[:, 1].astype(np.int64)
            p = run.truth[k, o]
            q = run.landmarks[s] if is_lm else run.truth[k, s, :2]
            dx, dy = q[:, 0] - p[:, 0], q[:, 1] - p[:, 1]
            e_r = r[:, 2] - np.hypot(dx, dy)
            e_b = wrap_angle(r[:, 3] - (np.arctan2(dy, dx) - p[:, 2]))
            subj = s + N if is_lm else s
            rows.append(np.c_[np.full(len(r), k), o, subj, e_r, e_b])
    a = np.concatenate(rows) if rows else np.zeros((0, 5))
    a = a[np.isfinite(a[:, 3]) & np.isfinite(a[:, 4])]
    return Residuals(
        step=a[:, 0].astype(np.int64),
        observer=a[:, 1].astype(np.int64),
        subject=a[:, 2].astype(np.int64),
        e_r=a[:, 3],
        e_b=a[:, 4],
    )


@dataclass(frozen=True)
class NoiseFit:
    """Noise parameters fitted on a training interval of a run.

    Attributes
    ----------
    sigma_v, sigma_w, sigma_range, sigma_bearing : tuple of float
        Per robot (``len == N``; all equal when pooled): m/s, rad/s, m, rad. The range and
        bearing sigmas are of the robot-to-robot measurements.
    sigma_range_white, sigma_bearing_white : tuple of float
        The sample-by-sample (uncorrelated) fits, for comparison.
    sigma_range_landmark, sigma_bearing_landmark : tuple of float
        The same of the landmark measurements, fitted on their own residuals (a kind with
        fewer than 2 residuals in the training part takes the fit of all measurements).
    sigma_range_landmark_white, sigma_bearing_landmark_white : tuple of float
        Their sample-by-sample fits.
    pooled : bool
        One value for the team (True) or one per robot (False).
    horizon_s : float
        The horizon ``H`` (s).
    train : tuple of float
        Training interval ``(t_lo, t_hi)``, seconds from the run's first grid time.
    counts : dict
        Windows and residuals used (``odometry_windows``, ``residuals``, ``inliers``).
    calibration : OdometryCalibration or None
        The odometry calibration fitted first (the sigmas are of the calibrated residuals);
        None: fitted on the raw commands.
    consistency : dict or None
        The scales applied to the measurement sigmas afterwards, with the training-part NEES
        (:func:`activesense.experiments.mrclam.consistency_scales`); None: not applied.
    """

    sigma_v: tuple[float, ...]
    sigma_w: tuple[float, ...]
    sigma_range: tuple[float, ...]
    sigma_bearing: tuple[float, ...]
    sigma_range_white: tuple[float, ...]
    sigma_bearing_white: tuple[float, ...]
    sigma_range_landmark: tuple[float, ...]
    sigma_bearing_landmark: tuple[float, ...]
    sigma_range_landmark_white: tuple[float, ...]
    sigma_bearing_landmark_white: tuple[float, ...]
    pooled: bool
    horizon_s: float
    train: tuple[float, float]
    counts: dict[str, int] = field(default_factory=dict)
    calibration: OdometryCalibration | None = None
    consistency: dict[str, dict[str, float]] | None = None

    def as_dict(self) -> dict[str, object]:
        """A JSON-ready view."""
        return {
            "sigma_v": list(self.sigma_v),
            "sigma_w": list(self.sigma_w),
            "sigma_range": list(self.sigma_range),
            "sigma_bearing": list(self.sigma_bearing),
            "sigma_range_white": list(self.sigma_range_white),
            "sigma_bearing_white": list(self.sigma_bearing_white),
            "sigma_range_landmark": list(self.sigma_range_landmark),
            "sigma_bearing_landmark": list(self.sigma_bearing_landmark),
            "sigma_range_landmark_white": list(self.sigma_range_landmark_white),
            "sigma_bearing_landmark_white": list(self.sigma_bearing_landmark_white),
            "pooled": self.pooled,
            "horizon_s": self.horizon_s,
            "train_s": list(self.train),
            "counts": dict(self.counts),
            "calibration": None if self.calibration is None else self.calibration.as_dict(),
            "consistency": self.consistency,
        }


def fit_noise(
    run: AlignedRun,
    train: tuple[float, float],
    horizon_s: float = 10.0,
    pooled: bool = True,
    gate_prob: float = 0.999,
    calibrate: bool = True,
) -> NoiseFit:
    """Odometry and measurement noise of a run, fitted on a training interval.

    With ``calibrate`` the odometry is first calibrated on the same windows
    (:func:`fit_calibration`) and the odometry sigmas are fitted on the calibrated run
    (:func:`calibrated`); the filter must then propagate the calibrated commands.

    Parameters
    ----------
    run : AlignedRun
    train : (float, float)
        Training interval (s from ``run.times[0]``), ``t_lo < t_hi``.
    horizon_s : float
        The horizon ``H`` (s), > 0; rounded to whole grid steps (at least one).
    pooled : bool
        One fit for the team, or one per robot.
    gate_prob : float
        Outlier gate probability.
    calibrate : bool
        Calibrate the odometry first (``NoiseFit.calibration``).

    Returns
    -------
    NoiseFit

    References
    ----------
    Dissertation, Chapter 5, Eqs. (5.1)-(5.2).
    """
    lo, hi, steps = _grid(run, train, horizon_s)
    t_lo, t_hi = (float(t) for t in train)
    T = len(run.times)
    dt = float(run.times[-1] - run.times[0]) / (T - 1) if T > 1 else 1.0
    N = run.truth.shape[1]
    calibration = fit_calibration(run, train, horizon_s, gate_prob) if calibrate else None
    odo_run = calibrated(run, calibration)
    win = [odometry_windows(odo_run, i, steps, lo, hi) for i in range(N)]
    res = measurement_residuals(run, lo, hi)
    # a group: one observer, one subject, one window of the horizon
    wk = (res.step - lo) // steps
    group = (res.observer * (res.subject.max(initial=0) + 1) + res.subject) * (
        wk.max(initial=0) + 1
    ) + wk
    sets = [list(range(N))] if pooled else [[i] for i in range(N)]
    out: dict[str, list[float]] = {
        k: [] for k in ("v", "w", "r", "b", "rw", "bw", "lr", "lb", "lrw", "lbw")
    }
    n_win = n_res = n_in = 0
    for members in sets:
        e_v = np.concatenate([win[i].e_v for i in members])
        e_w = np.concatenate([win[i].e_w for i in members])
        S = np.concatenate([win[i].S for i in members])
        use = S > 0  # windows in which the robot had odometry
        if use.sum() < 2:
            raise ValueError(
                f"robots {[i for i in members]}: fewer than 2 odometry windows of {steps} "
                f"steps in the training interval {train!r}"
            )
        fv = fit_scale(e_v[use], S[use], gate_prob)
        fw = fit_scale(e_w[use], S[use], gate_prob)
        m = np.isin(res.observer, members)
        if m.sum() < 2:
            raise ValueError(f"robots {members}: fewer than 2 measurements in {train!r}")
        k = len(members)
        # each kind of measurement (of a robot, of a landmark) fitted on its own residuals;
        # a kind with fewer than 2 in the training part takes the fit of all of them
        for kind, sel in (("", res.subject < N), ("l", res.subject >= N)):
            own = m & sel
            alone = own.sum() >= 2
            use_k = own if alone else m
            fr = fit_correlated(res.e_r[use_k], group[use_k], gate_prob)
            fb = fit_correlated(res.e_b[use_k], group[use_k], gate_prob)
            out[f"{kind}r"] += [fr.sigma] * k
            out[f"{kind}b"] += [fb.sigma] * k
            out[f"{kind}rw"] += [fr.sigma_white] * k
            out[f"{kind}bw"] += [fb.sigma_white] * k
            if alone:
                n_in += min(fr.inliers, fb.inliers)
        out["v"] += [fv.sigma] * k
        out["w"] += [fw.sigma] * k
        n_win += int(use.sum())
        n_res += int(m.sum())
    return NoiseFit(
        sigma_v=tuple(out["v"]),
        sigma_w=tuple(out["w"]),
        sigma_range=tuple(out["r"]),
        sigma_bearing=tuple(out["b"]),
        sigma_range_white=tuple(out["rw"]),
        sigma_bearing_white=tuple(out["bw"]),
        sigma_range_landmark=tuple(out["lr"]),
        sigma_bearing_landmark=tuple(out["lb"]),
        sigma_range_landmark_white=tuple(out["lrw"]),
        sigma_bearing_landmark_white=tuple(out["lbw"]),
        pooled=pooled,
        horizon_s=round(steps * dt, 6),
        train=(t_lo, t_hi),
        counts={"odometry_windows": n_win, "residuals": n_res, "inliers": n_in},
        calibration=calibration,
    )
