"""Filter consistency: Monte Carlo NEES of the target EKF and of cooperative localization.

A filter is consistent when its errors are as large as its covariance says: the normalized
estimation error squared ``eps = e^T P^-1 e`` of an n-dof estimate is then chi-square with n
degrees of freedom, and its average over R independent runs, times R, is chi-square with R n
(Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking and Navigation*,
Section 5.4.2). The two-sided 95% acceptance interval of the average NEES is therefore
``chi2.ppf([0.025, 0.975], R n) / R``; an estimator whose average NEES leaves it from above
is overconfident (it lies about its uncertainty), from below pessimistic.

:func:`run_study` plays R seeds of a scenario through the roles (:mod:`activesense.roles`),
in one process,
with exactly the calls (and so the numbers) of ``activesense run --inprocess`` and of the
distributed runtime, and records per step the NEES of

- the target posterior ``x(k|k)``: the full 4-dof state and its 2-dof position;
- each robot's CL posterior pose (3 dof, heading error wrapped) and the joint 3N-dof pose.

:func:`main` is ``activesense experiment consistency``: CSV, JSON and a PNG of the average
NEES over time with its bounds, and a verdict per estimator (exit code 0 either way).

References
----------
Dissertation (shared/seed/): Chapter 3 (the target EKF, Eqs. 3.19, 3.83), Chapter 5 (CL,
Eqs. 5.1-5.15).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from activesense.estimation.angles import wrap_angle

if TYPE_CHECKING:
    from activesense.runtime.scenario import Scenario

#: probability of the two-sided acceptance interval
PROB = 0.95


# --------------------------------------------------------------------------------------------
# NEES and its chi-square bounds
# --------------------------------------------------------------------------------------------


def nees(err: ArrayLike, cov: ArrayLike) -> np.ndarray:
    """Normalized estimation error squared ``e^T P^-1 e``, batched over leading axes.

    Parameters
    ----------
    err : (..., n) array_like
        Estimation errors (estimate - truth; angles already wrapped).
    cov : (..., n, n) array_like
        The covariances the filter claims for them (symmetric positive definite).

    Returns
    -------
    ndarray of shape ``err.shape[:-1]``

    Raises
    ------
    ValueError
        On mismatched shapes or a covariance that is not positive definite (no Cholesky).
    """
    e = np.asarray(err, dtype=float)
    P = np.asarray(cov, dtype=float)
    if e.ndim < 1 or P.shape != e.shape + e.shape[-1:]:
        raise ValueError(f"cov must have shape {e.shape + e.shape[-1:]}, got {P.shape}")
    try:
        L = np.linalg.cholesky(P)
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"cov is not positive definite: {exc}") from exc
    w = np.linalg.solve(L, e[..., None])[..., 0]  # L^-1 e: |w|^2 = e^T P^-1 e
    return np.einsum("...i,...i->...", w, w)


def bounds(dof: int, runs: int, prob: float = PROB) -> tuple[float, float]:
    """Two-sided ``prob`` interval of the average NEES of ``runs`` independent runs.

    ``runs * mean(eps)`` is chi-square with ``runs * dof`` degrees of freedom, so the interval
    is ``chi2.ppf([(1 - prob) / 2, (1 + prob) / 2], runs * dof) / runs``.
    """
    from scipy.stats import chi2

    if dof < 1 or runs < 1 or not 0.0 < prob < 1.0:
        raise ValueError(f"need dof >= 1, runs >= 1, 0 < prob < 1; got {dof}, {runs}, {prob}")
    a = (1.0 - prob) / 2.0
    lo, hi = chi2.ppf([a, 1.0 - a], runs * dof) / runs
    return float(lo), float(hi)


def pose_error(est: ArrayLike, truth: ArrayLike) -> np.ndarray:
    """``est - truth`` of (..., 3) poses, the heading difference wrapped to (-pi, pi]."""
    e = np.asarray(est, dtype=float) - np.asarray(truth, dtype=float)
    e[..., 2] = wrap_angle(e[..., 2])
    return e


@dataclass(frozen=True)
class Verdict:
    """One estimator's consistency over a Monte Carlo study."""

    name: str
    dof: int
    runs: int
    lo: float  # 95% bounds of the average NEES
    hi: float
    inside: float  # fraction of steps whose average NEES is within [lo, hi]
    above: float  # ... above hi (overconfident)
    below: float  # ... below lo (pessimistic)
    mean: float  # time average of the average NEES (dof if consistent)
    # 95% confidence interval of ``mean`` from its spread over the (independent) runs; the
    # steps of one run are not independent (CL's unobservable common translation is a random
    # walk), so chi-square bounds over runs x steps would be far too narrow
    mean_lo: float
    mean_hi: float

    @property
    def consistent(self) -> bool:
        """At least 90% of the steps inside the bounds (95% expected)."""
        return self.inside >= 0.9

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["consistent"] = self.consistent
        return d


def verdict(name: str, eps: np.ndarray, dof: int, prob: float = PROB) -> Verdict:
    """Judge the (runs, steps) NEES ``eps`` of a ``dof``-dof estimator (NaN: not there)."""
    eps = np.asarray(eps, dtype=float)
    if eps.ndim != 2:
        raise ValueError(f"eps must be (runs, steps), got shape {eps.shape}")
    runs = int(eps.shape[0])
    avg = np.nanmean(eps, axis=0)
    ok = np.isfinite(avg)
    lo, hi = bounds(dof, runs, prob)
    a = avg[ok]
    per_run = np.nanmean(eps[:, ok], axis=1) if a.size else np.full(runs, np.nan)
    half = _z(prob) * float(np.std(per_run, ddof=1)) / math.sqrt(runs)
    return Verdict(
        name,
        dof,
        runs,
        lo,
        hi,
        float(np.mean((a >= lo) & (a <= hi))) if a.size else math.nan,
        float(np.mean(a > hi)) if a.size else math.nan,
        float(np.mean(a < lo)) if a.size else math.nan,
        float(np.mean(a)) if a.size else math.nan,
        float(np.mean(a)) - half if a.size else math.nan,
        float(np.mean(a)) + half if a.size else math.nan,
    )


def _z(prob: float) -> float:
    """Two-sided standard normal quantile of ``prob`` (1.96 for 0.95)."""
    from scipy.stats import norm

    return float(norm.ppf(0.5 + prob / 2.0))


# --------------------------------------------------------------------------------------------
# Monte Carlo runs through the role functions
# --------------------------------------------------------------------------------------------


def run_once(scn: Scenario) -> dict[str, Any]:
    """One run of ``scn`` (its own seed) with the calls of ``inprocess.run``; per-step NEES.

    Returns
    -------
    dict
        ``target`` (steps,) 4-dof NEES of the target posterior x(k|k), ``target_pos`` (steps,)
        its 2-dof position block, ``robots`` (steps, N) each robot's 3-dof CL posterior pose,
        ``joint`` (steps,) the 3N-dof joint pose; NaN where there is no estimate; ``sweeps``
        the Gauss-Seidel sweeps per step (as ``inprocess.run`` reports them).
    """
    from activesense.roles import fusion, ring, robot, sim
    from activesense.roles.params import FusionParams, RobotParams, SimParams
    from activesense.roles.strategies import Belief, strategy_for

    if scn.robots.role in ("replay", "formation"):
        raise ValueError(f"role {scn.robots.role!r} is not supported (tracker, cl, multistep)")
    sp = SimParams.from_scenario(scn)
    rp = RobotParams.from_scenario(scn)
    fp = FusionParams.from_scenario(scn)
    strategy = strategy_for(scn)
    rng = np.random.default_rng(scn.seed)
    world = sim.init(sp, rng)
    filters = [robot.init(rp, i) for i in scn.robot_ids]
    fs = fusion.init(fp)
    N, T = scn.robots.count, scn.steps
    out: dict[str, Any] = {
        "target": np.full(T, np.nan),
        "target_pos": np.full(T, np.nan),
        "robots": np.full((T, N), np.nan),
        "joint": np.full(T, np.nan),
        "sweeps": [],
    }
    for k in range(T):
        sensing = sim.sense(sp, world, rng)
        filters = [
            robot.propagate(rp, f, s.v, s.omega, s.dt)
            for f, s in zip(filters, sensing, strict=True)
        ]
        fs, out_f = fusion.step(fp, fs, filters, sensing)
        filters = [robot.reset(f, out_f.x, out_f.P, i) for i, f in enumerate(filters)]
        turns = ring.run(fp.ring, out_f)
        if turns:
            out["sweeps"].append(turns[-1].sweep + 1)
        cmds = {
            i: strategy.next_position(
                Belief(i, k, filters[i].pose, out_f, ring.final_proposal(turns, out_f.order, i))
            )
            for i in scn.robot_ids
        }
        # the estimates at k against the truth at k
        e = pose_error(out_f.x, world.poses)
        P = np.asarray(out_f.P)
        blocks = np.array([P[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(N)])
        out["robots"][k] = nees(e, blocks)
        out["joint"][k] = nees(e.reshape(-1), P)
        if world.target.size and out_f.x_post.size:
            et = np.asarray(out_f.x_post) - world.target
            out["target"][k] = nees(et, out_f.P_post)
            out["target_pos"][k] = nees(et[:2], np.asarray(out_f.P_post)[:2, :2])
        world = sim.apply(sp, world, cmds, rng)
    return out


def run_study(
    scn: Scenario,
    runs: int,
    seed: int = 0,
    quiet: bool = True,
    progress: Callable[..., Iterable[int]] | None = None,
) -> dict[str, Any]:
    """``runs`` Monte Carlo runs of ``scn`` with seeds ``seed .. seed + runs - 1``.

    Returns
    -------
    dict
        ``eps``: name -> (runs, steps) NEES (``target``, ``target_pos``, ``joint`` and
        ``robot<i>``); ``dof``: name -> degrees of freedom; ``verdicts``: name -> Verdict.
    """
    if runs < 2:
        raise ValueError(f"runs must be >= 2 for a Monte Carlo average, got {runs}")
    seeds: Iterable[int] = range(seed, seed + runs)
    if progress is not None:
        seeds = progress(seeds, total=runs, desc="consistency", quiet=quiet)
    per_run = [run_once(scn.with_overrides(seed=int(s))) for s in seeds]
    N = scn.robots.count
    eps: dict[str, np.ndarray] = {}
    dof: dict[str, int] = {}
    if scn.target.enabled:
        eps["target"] = np.array([r["target"] for r in per_run])
        dof["target"] = 4
        eps["target_pos"] = np.array([r["target_pos"] for r in per_run])
        dof["target_pos"] = 2
    for i in range(N):
        eps[f"robot{i}"] = np.array([r["robots"][:, i] for r in per_run])
        dof[f"robot{i}"] = 3
    eps["joint"] = np.array([r["joint"] for r in per_run])
    dof["joint"] = 3 * N
    verdicts = {name: verdict(name, eps[name], dof[name]) for name in eps}
    return {"eps": eps, "dof": dof, "verdicts": verdicts, "runs": runs, "seed": seed}


# --------------------------------------------------------------------------------------------
# The command: activesense experiment consistency
# --------------------------------------------------------------------------------------------
