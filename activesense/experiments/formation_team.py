"""Chapter 2 with several followers: one leader, N bearing-only followers, each running RAM.

Chapter 2 treats one follower and notes (footnote 1 of Section 2.3) that "the same algorithm
can be applied to the case of multiple followers". Here a leader moves as in Section 2.5
(straight at v_L, or turning at omega_L) and N followers hold the slots of a V or a line
formation. Each follower measures only its own bearing to the leader, keeps its own EKF of its
pose relative to the leader (Eqs. 2.8-2.12) and picks its next relative position inside its own
disk ||p - p0_j|| <= r_j = r_frac ||p0_j|| by the strategy under test (RAM, GBS, MME, CRM,
MTF), exactly as the one-follower experiment: every follower is run by
:func:`activesense.experiments.formation.trial_histories` on a :class:`FormationConfig` whose
``p0`` is its slot. The followers share nothing but the leader's (known) motion, so each one's
estimate depends on its own draws only (a property the tests check); what the team adds is the
geometry (slot distance d0_j and direction set the bearing's information, Eq. 2.11, and the
weight W = diag(1, 1, d0_j) of Eq. 2.13) and the team-level quantities: the formation's
trajectories and the smallest distance between two followers.

Returns data only (no plotting, no files): see ``launch_scripts/experiments/formation_team.py``.

References
----------
Dissertation (shared/seed), Chapter 2, Sections 2.3 (footnote 1), 2.4 and 2.5, Eq. (2.13),
Figures 2.4-2.5.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from activesense.estimation.planar import formation_slot
from activesense.experiments.formation import (
    FormationConfig,
    FormationResult,
    collect,
    leader_poses,
    summary,
    trial_histories,
)

LAYOUTS = ("v", "line")

#: the dissertation's slot p0 = [-1, 2] (Section 2.5): the line layout's direction
_P0_DISSERTATION = np.array([-1.0, 2.0])


def team_slots(layout: str, followers: int, distance: float) -> np.ndarray:
    """Slots p0_j of the followers in the leader frame, metres.

    Parameters
    ----------
    layout : {"v", "line"}
        ``"v"``: the runtime's V (:func:`activesense.estimation.planar.formation_slot`, the
        layout of ``scenarios/formation.toml``): behind the leader, alternating sides, a row
        further back every two followers. ``"line"``: an echelon through the dissertation's
        p0 = [-1, 2], follower j at j * distance along it (with distance = sqrt(5), follower 1
        sits at exactly [-1, 2]).
    followers : int
        N >= 1.
    distance : float
        Slot spacing, m (> 0): ||p0_1|| = distance in both layouts.

    Returns
    -------
    (N, 2) ndarray
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    if isinstance(followers, bool) or int(followers) != followers or followers < 1:
        raise ValueError(f"followers must be an integer >= 1, got {followers!r}")
    if not (math.isfinite(distance) and distance > 0.0):
        raise ValueError(f"distance must be finite and > 0, got {distance!r}")
    if layout == "v":
        return np.array([formation_slot(j, distance) for j in range(1, followers + 1)])
    unit = distance / math.sqrt(5.0)  # ||[-1, 2]|| = sqrt(5)
    return np.array([j * unit * _P0_DISSERTATION for j in range(1, followers + 1)])


@dataclass(frozen=True)
class TeamConfig:
    """Set-up of the several-follower experiment.

    Attributes
    ----------
    base : FormationConfig
        Everything but the slot, for every follower (Section 2.5's defaults: r = 0.1 ||p0||,
        P_{1|1}, dt, v_L, noises, steps, trials, strategies; ``base.p0`` is ignored).
    followers : int
        Number of followers N (>= 1).
    layout : {"v", "line"}
        Formation shape, see :func:`team_slots`.
    distance : float
        Slot spacing, m (sqrt(5) = ||[-1, 2]||, the dissertation's slot distance).
    """

    base: FormationConfig = field(default_factory=FormationConfig)
    followers: int = 4
    layout: str = "v"
    distance: float = math.sqrt(5.0)

    def __post_init__(self) -> None:
        if not isinstance(self.base, FormationConfig):
            raise TypeError(f"base must be a FormationConfig, got {type(self.base).__name__}")
        team_slots(self.layout, self.followers, self.distance)  # validates the three

    @property
    def slots(self) -> np.ndarray:
        """(N, 2) slots p0_j, m."""
        return team_slots(self.layout, self.followers, self.distance)

    def follower_config(self, j: int) -> FormationConfig:
        """The one-follower set-up of follower j (0-based): ``base`` with p0 = its slot."""
        p0 = self.slots[j]
        return replace(self.base, p0=(float(p0[0]), float(p0[1])))


@dataclass(frozen=True)
class TeamResult:
    """Output of :func:`run`.

    Attributes
    ----------
    config : TeamConfig
    followers : tuple of FormationResult
        One per follower, as the one-follower experiment returns it (weighted traces of every
        trial; estimate, covariance, truth and choices of trial 0), in the leader frame.
    leader : (steps + 1, 3) ndarray
        Leader [x, y, heading] in the global frame.
    min_separation : dict str -> (trials,) ndarray
        Per strategy and trial, the smallest true distance between two followers over the
        whole run, m (inf with one follower).
    min_leader_distance : dict str -> (trials,) ndarray
        Per strategy and trial, the smallest true distance of a follower to the leader, m.
    """

    config: TeamConfig
    followers: tuple[FormationResult, ...]
    leader: np.ndarray
    min_separation: dict
    min_leader_distance: dict

    def to_global(self, rel: np.ndarray) -> np.ndarray:
        """Positions in the leader frame at steps 0..n-1, (n, 2), in the global frame, m.

        p_global = p_L + R(theta_L) p, with the leader's pose at the same step.
        """
        rel = np.asarray(rel, dtype=float)
        lead = self.leader[: len(rel)]
        c, s = np.cos(lead[:, 2]), np.sin(lead[:, 2])
        x, y = rel[:, 0], rel[:, 1]
        return lead[:, :2] + np.stack([c * x - s * y, s * x + c * y], axis=-1)


def _team_distances(truths: list[np.ndarray]) -> tuple[float, float]:
    """(min follower-follower, min follower-leader) distance over time of one trial."""
    pos = np.stack([t[:, :2] for t in truths])  # (N, steps + 1, 2), leader frame
    lead = float(np.min(np.hypot(pos[..., 0], pos[..., 1])))
    if len(truths) < 2:
        return math.inf, lead
    d = pos[:, None] - pos[None, :]
    dist = np.hypot(d[..., 0], d[..., 1])
    iu = np.triu_indices(len(truths), k=1)
    return float(np.min(dist[iu])), lead


def trials(cfg: TeamConfig) -> Iterable[list[dict]]:
    """Yield, trial by trial, [follower j: {strategy: histories}] (for a progress bar).

    Trial i's generator is split into one per follower (``spawn``), so follower j's draws
    do not depend on how many followers there are.
    """
    root = np.random.default_rng(cfg.base.seed)
    configs = [cfg.follower_config(j) for j in range(cfg.followers)]
    for child in root.spawn(cfg.base.trials):
        gens = child.spawn(cfg.followers)
        yield [trial_histories(fc, g) for fc, g in zip(configs, gens, strict=True)]


def collect_team(cfg: TeamConfig, per_trial: Iterable[list[dict]]) -> TeamResult:
    """Assemble the histories of :func:`trials` into a :class:`TeamResult`."""
    rows = list(per_trial)
    strategies = cfg.base.strategies
    sep: dict[str, list[float]] = {s: [] for s in strategies}
    lead: dict[str, list[float]] = {s: [] for s in strategies}
    for row in rows:
        for s in strategies:
            a, b = _team_distances([row[j][s]["truth"] for j in range(cfg.followers)])
            sep[s].append(a)
            lead[s].append(b)
    followers = tuple(
        collect(cfg.follower_config(j), [row[j] for row in rows]) for j in range(cfg.followers)
    )
    return TeamResult(
        config=cfg,
        followers=followers,
        leader=leader_poses(cfg.base),
        min_separation={s: np.array(v) for s, v in sep.items()},
        min_leader_distance={s: np.array(v) for s, v in lead.items()},
    )


def run(cfg: TeamConfig | None = None) -> TeamResult:
    """The whole Monte Carlo experiment with several followers."""
    cfg = cfg or TeamConfig()
    return collect_team(cfg, trials(cfg))


def team_summary(res: TeamResult) -> dict:
    """Numbers for summary.json and the report.

    Returns
    -------
    dict
        ``followers``: per follower ``F1``.. its slot, d0, r and the one-follower
        :func:`activesense.experiments.formation.summary` (final and time-mean mean weighted
        trace per strategy, the largest deviation from the slot, RAM's largest relative gap to
        GBS); ``team``: per strategy the time-mean mean trace summed over the followers, the
        smallest follower-follower and follower-leader distances over all trials, m; and
        ``RAM_over_GBS_time_mean``: per follower RAM's time-mean trace over GBS's.
    """
    cfg = res.config
    out: dict[str, Any] = {"followers": {}, "team": {}, "RAM_over_GBS_time_mean": {}}
    for j, fr in enumerate(res.followers):
        fc = cfg.follower_config(j)
        one = summary(fr)
        out["followers"][f"F{j + 1}"] = {
            "slot": [float(v) for v in fc.p0],
            "d0": float(np.hypot(*fc.p0)),
            "r": fc.r,
            **one,
        }
        if "RAM" in one and "GBS" in one:
            out["RAM_over_GBS_time_mean"][f"F{j + 1}"] = (
                one["RAM"]["time_mean_trace"] / one["GBS"]["time_mean_trace"]
            )
    for s in cfg.base.strategies:
        out["team"][s] = {
            "sum_time_mean_trace": float(
                sum(fr.mean_trace()[s][1:].mean() for fr in res.followers)
            ),
            "min_follower_separation_m": float(np.min(res.min_separation[s])),
            "min_leader_distance_m": float(np.min(res.min_leader_distance[s])),
        }
    return out
