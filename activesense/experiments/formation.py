"""Section 2.5: Monte Carlo comparison of RAM, GBS, MME, CRM and MTF (Figures 2.4 and 2.5).

A leader moves straight at v_L; the follower, whose slot is p0 in the leader frame, measures
only the bearing to the leader. At every step each strategy picks the follower's next relative
position inside the disk ||p - p0|| <= r, with the prior approximated at the slot (Section
2.3.4); the follower drives there by rotate-then-translate (two halves of dt, see
:class:`activesense.formation.MotionCommand`) with noisy velocities, records a bearing and
updates its EKF. All strategies of one trial share the same noise draws (common random numbers).

Returns data only (no plotting, no files): see ``launch_scripts/experiments/formation.py``.

References
----------
Dissertation (shared/seed), Chapter 2, Section 2.5, Figures 2.4-2.5.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from activesense.estimation.angles import wrap_angle
from activesense.formation import (
    FollowerNoise,
    apply_command,
    bearing,
    crm,
    gbs,
    mme,
    motion,
    mtf,
    ram,
    rotate_then_translate,
    update,
    weighted_trace,
)

STRATEGIES = ("RAM", "GBS", "MME", "CRM", "MTF")


@dataclass(frozen=True)
class FormationConfig:
    """Set-up of Section 2.5 (defaults are the dissertation's).

    Attributes
    ----------
    p0 : tuple of float
        Slot of the follower in the leader frame, metres.
    r_frac : float
        Radius of the disk as a fraction of ||p0|| (0.1).
    P_init : tuple of float
        Diagonal of P_{1|1} (0.1, 0.1, 4e-4).
    dt : float
        Step, s.
    v_leader : float
        Leader speed, m/s.
    omega_leader : float
        Leader turn rate, rad/s (0: the straight line of Section 2.5; otherwise the turning
        leader's terms of :func:`activesense.formation.motion`).
    sigma_v, sigma_w : float
        Follower velocity noise, m/s and rad/s.
    sigma_beta : float
        Bearing noise, rad.
    steps : int
        Steps per trial (the dissertation does not state its horizon).
    trials : int
        Monte Carlo trials.
    gbs_cells : int
        Grid cells along a diameter for GBS.
    mme_period : int
        Steps per revolution of the MME perturbation.
    seed : int
        Seed of the numpy Generator.
    strategies : tuple of str
        Which of RAM, GBS, MME, CRM, MTF to run.
    """

    p0: tuple[float, float] = (-1.0, 2.0)
    r_frac: float = 0.1
    P_init: tuple[float, float, float] = (0.1, 0.1, 4e-4)
    dt: float = 0.05
    v_leader: float = 1.0
    omega_leader: float = 0.0
    sigma_v: float = 0.2
    sigma_w: float = 0.1
    sigma_beta: float = 0.02
    steps: int = 200
    trials: int = 50
    gbs_cells: int = 50
    mme_period: int = 20
    seed: int = 0
    strategies: tuple[str, ...] = field(default=STRATEGIES)

    def __post_init__(self) -> None:
        if len(self.p0) != 2 or np.hypot(*self.p0) == 0 or not np.all(np.isfinite(self.p0)):
            raise ValueError(f"p0 must be a finite non-zero 2-vector, got {self.p0!r}")
        if not 0.0 < self.r_frac < 1.0:
            raise ValueError(f"r_frac must be in (0, 1), got {self.r_frac!r}")
        if len(self.P_init) != 3 or min(self.P_init) <= 0:
            raise ValueError(f"P_init must be 3 positive variances, got {self.P_init!r}")
        for name in ("v_leader", "omega_leader"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
        for name in ("dt", "sigma_beta"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("sigma_v", "sigma_w"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("steps", "trials", "gbs_cells", "mme_period"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        bad = [s for s in self.strategies if s not in STRATEGIES]
        if bad or not self.strategies:
            raise ValueError(f"strategies must be a non-empty subset of {STRATEGIES}, got {bad!r}")

    @property
    def r(self) -> float:
        return self.r_frac * float(np.hypot(*self.p0))


@dataclass(frozen=True)
class FormationResult:
    """Output of :func:`run`.

    Attributes
    ----------
    time : (steps + 1,) ndarray
        Seconds; entry 0 is the initial P_{1|1}.
    trace : dict str -> (trials, steps + 1) ndarray
        Weighted trace tr(W P_{k|k} W) per strategy and trial.
    est : dict str -> (steps + 1, 3) ndarray
        Estimated [x, y, phi] (leader frame) of trial 0.
    cov : dict str -> (steps + 1, 2, 2) ndarray
        Position covariance of trial 0.
    truth : dict str -> (steps + 1, 3) ndarray
        True [x, y, phi] of trial 0.
    chosen : dict str -> (steps, 2) ndarray
        Positions chosen by the strategy in trial 0 (leader frame).
    leader : (steps + 1, 2) ndarray
        Leader positions in the global frame (trial-independent; :func:`leader_poses`).
    """

    config: FormationConfig
    time: np.ndarray
    trace: dict
    est: dict
    cov: dict
    truth: dict
    chosen: dict
    leader: np.ndarray

    def mean_trace(self) -> dict:
        """Strategy -> (steps + 1,) mean weighted trace over trials (Figure 2.4)."""
        return {k: v.mean(axis=0) for k, v in self.trace.items()}


def _strategy(name: str, cfg: FormationConfig, rng: np.random.Generator) -> Callable:
    p0 = np.asarray(cfg.p0, dtype=float)
    r, sb = cfg.r, cfg.sigma_beta
    if name == "RAM":
        return lambda P, k: ram(P, p0, r, sb)
    if name == "GBS":
        return lambda P, k: gbs(P, p0, r, sb, cfg.gbs_cells)
    if name == "MME":
        return lambda P, k: mme(p0, r, k, cfg.mme_period)
    if name == "CRM":
        return lambda P, k: crm(p0, r, rng)
    return lambda P, k: mtf(p0)


def run_trial(cfg: FormationConfig, name: str, draws: dict, rng: np.random.Generator) -> dict:
    """One trial of one strategy with pre-drawn noise; returns its histories."""
    p0 = np.asarray(cfg.p0, dtype=float)
    d0 = float(np.hypot(*p0))
    uL = (cfg.v_leader, cfg.omega_leader)
    noise = FollowerNoise(cfg.sigma_v, cfg.sigma_w)
    pick = _strategy(name, cfg, rng)
    x = np.array([p0[0], p0[1], 0.0])
    P = np.diag(cfg.P_init)
    xt = draws["x0"].copy()
    n = cfg.steps
    tr = np.empty(n + 1)
    est = np.empty((n + 1, 3))
    cov = np.empty((n + 1, 2, 2))
    truth = np.empty((n + 1, 3))
    chosen = np.empty((n, 2))
    tr[0], est[0], cov[0], truth[0] = weighted_trace(P, d0), x, P[:2, :2], xt
    half = 0.5 * cfg.dt
    for k in range(n):
        # prior approximated at the slot: the covariance if the follower went to p0 (2.3.4)
        _, P_slot = apply_command(x, P, rotate_then_translate(x, p0, uL, cfg.dt), uL, noise)
        p_next = pick(P_slot, k)
        chosen[k] = p_next
        cmd = rotate_then_translate(x, p_next, uL, cfg.dt)
        for j, (v, w) in enumerate(cmd.phases()):
            nv, nw = draws["vw"][k, j]
            xt = motion(xt, uL, (v + nv, w + nw), half)
        x, P = apply_command(x, P, cmd, uL, noise)
        z = float(wrap_angle(bearing(xt) + draws["beta"][k]))
        x, P = update(x, P, z, cfg.sigma_beta)
        tr[k + 1], est[k + 1], cov[k + 1], truth[k + 1] = weighted_trace(P, d0), x, P[:2, :2], xt
    return {"trace": tr, "est": est, "cov": cov, "truth": truth, "chosen": chosen}


def draw_noise(cfg: FormationConfig, rng: np.random.Generator) -> dict:
    """One trial's noise, shared by every strategy (common random numbers).

    Returns
    -------
    dict
        ``x0`` (3,) the true initial pose (x_hat_{1|1} plus a draw of P_{1|1}); ``vw``
        (steps, 2, 2) the velocity noise of each half-step, m/s and rad/s; ``beta`` (steps,)
        the bearing noise, rad.
    """
    return {
        "x0": np.array([cfg.p0[0], cfg.p0[1], 0.0]) + rng.normal(size=3) * np.sqrt(cfg.P_init),
        "vw": rng.normal(size=(cfg.steps, 2, 2)) * [cfg.sigma_v, cfg.sigma_w],
        "beta": rng.normal(size=cfg.steps) * cfg.sigma_beta,
    }


def trial_histories(cfg: FormationConfig, rng: np.random.Generator) -> dict:
    """One trial, every strategy of ``cfg`` on the same draws: {strategy: histories}.

    ``rng`` is split into the noise draws and CRM's own stream.
    """
    draws_rng, crm_rng = rng.spawn(2)
    draws = draw_noise(cfg, draws_rng)
    return {s: run_trial(cfg, s, draws, crm_rng) for s in cfg.strategies}


def trials(cfg: FormationConfig) -> Iterable[dict]:
    """Yield, trial by trial, {strategy: histories} (for a progress bar)."""
    root = np.random.default_rng(cfg.seed)
    for child in root.spawn(cfg.trials):
        yield trial_histories(cfg, child)


def leader_poses(cfg: FormationConfig) -> np.ndarray:
    """(steps + 1, 3) leader [x, y, heading] in the global frame, starting at the origin.

    The exact unicycle path of (v_leader, omega_leader): a straight line, or an arc of radius
    v_leader / omega_leader.
    """
    t = np.arange(cfg.steps + 1) * cfg.dt
    v, w = cfg.v_leader, cfg.omega_leader
    if w == 0.0:
        return np.stack([v * t, np.zeros_like(t), np.zeros_like(t)], axis=-1)
    return np.stack([v / w * np.sin(w * t), v / w * (1.0 - np.cos(w * t)), w * t], axis=-1)


def collect(cfg: FormationConfig, per_trial: Iterable[dict]) -> FormationResult:
    """Assemble the trial histories of :func:`trials` into a :class:`FormationResult`."""
    rows = list(per_trial)
    first = rows[0]
    t = np.arange(cfg.steps + 1) * cfg.dt
    return FormationResult(
        config=cfg,
        time=t,
        trace={s: np.stack([r[s]["trace"] for r in rows]) for s in cfg.strategies},
        est={s: first[s]["est"] for s in cfg.strategies},
        cov={s: first[s]["cov"] for s in cfg.strategies},
        truth={s: first[s]["truth"] for s in cfg.strategies},
        chosen={s: first[s]["chosen"] for s in cfg.strategies},
        leader=leader_poses(cfg)[:, :2],
    )


def run(cfg: FormationConfig | None = None) -> FormationResult:
    """The whole Monte Carlo experiment of Section 2.5."""
    cfg = cfg or FormationConfig()
    return collect(cfg, trials(cfg))


def summary(res: FormationResult) -> dict:
    """Numbers for the JSON summary and the report: mean weighted trace per strategy."""
    mean = res.mean_trace()
    out: dict[str, Any] = {}
    for s, m in mean.items():
        out[s] = {
            "final_mean_trace": float(m[-1]),
            "time_mean_trace": float(m[1:].mean()),
            "max_abs_deviation_from_slot": float(
                np.max(np.hypot(*(res.chosen[s] - np.asarray(res.config.p0)).T))
            ),
        }
    if "RAM" in mean and "GBS" in mean:
        out["RAM_vs_GBS_max_relative_gap"] = float(
            np.max(np.abs(mean["RAM"][1:] - mean["GBS"][1:]) / mean["GBS"][1:])
        )
    return out
