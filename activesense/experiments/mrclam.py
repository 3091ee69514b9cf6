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

CONFIGS = ("odometry", "cl-robots", "cl-landmarks")


@dataclass(frozen=True)
class MrclamConfig:
    """Noise model and options of the MR.CLAM filters.

    Attributes
    ----------
    sigma_v : float
        Std of the linear-velocity noise (m/s); the odometry is commanded, not measured.
    sigma_w : float
        Std of the rotational-velocity noise (rad/s).
    sigma_range : float
        Std of range measurements (m).
    sigma_bearing : float
        Std of bearing measurements (rad), including the time-alignment error.
    init_sigma : tuple of float
        Std of the initial ``[x, y, phi]`` (the filters start from the ground truth).
    gate_prob : float or None
        Chi-square gate probability (None: no gating).
    method : str
        Update method of :func:`activesense.cl.cl_update`.
    """

    sigma_v: float = 0.08
    sigma_w: float = 0.15
    sigma_range: float = 0.12
    sigma_bearing: float = 0.04
    init_sigma: tuple = (0.02, 0.02, 0.02)
    gate_prob: float | None = 0.999
    method: str = "qr-modified"

    def __post_init__(self) -> None:
        for name in ("sigma_v", "sigma_w", "sigma_range", "sigma_bearing"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0.0:
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if len(self.init_sigma) != 3 or min(self.init_sigma) <= 0.0:
            raise ValueError(f"init_sigma must be 3 positive numbers, got {self.init_sigma!r}")
        if self.gate_prob is not None and not 0.0 < self.gate_prob < 1.0:
            raise ValueError(f"gate_prob must be in (0, 1) or None, got {self.gate_prob!r}")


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
    odo_cov = np.diag([config.sigma_v**2, config.sigma_w**2])
    Rm = np.diag([config.sigma_range**2, config.sigma_bearing**2])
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
                pose, cov, acc = propagate_robot(pose, cov, acc, v, w, d, odo_cov)
            poses[i], covs[i], Phis[i] = pose, cov, acc
        P = propagate_joint(P, Phis, covs)
        rel = lm = None
        if mode != "odometry" and len(run.rel[k]):
            r = run.rel[k]
            rel = RelativeObservations(
                r[:, :2].astype(np.int64), r[:, 2:4], np.broadcast_to(Rm, (len(r), 2, 2))
            )
        if mode == "cl-landmarks" and len(run.lm[k]):
            m = run.lm[k]
            lm = LandmarkObservations(
                m[:, 0].astype(np.int64),
                m[:, 1].astype(np.int64),
                m[:, 2:4],
                np.broadcast_to(Rm, (len(m), 2, 2)),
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
    nees[idx] = np.einsum("ki,ki->k", ev, np.linalg.solve(est["P"][idx], ev[:, :, None])[:, :, 0])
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
