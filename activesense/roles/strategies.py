"""Robot behaviours (step 5 of a step k): where each robot goes next, one contract for all.

Every behaviour is a :class:`Strategy` with one decision, :meth:`Strategy.next_position`
(``belief`` -> the robot's next position), after Stone Soup's sensor managers
(``stonesoup/sensormanager/base.py``, ``choose_actions``; ``RandomSensorManager`` beside
``BruteForceSensorManager``). :data:`STRATEGIES` maps a scenario's ``robots.role`` to its
class; :func:`strategy_for` builds it from a Scenario. A behaviour that keeps a filter of its
own between steps (the formation follower) says so through :meth:`Strategy.init_local` /
:meth:`Strategy.step_local`; one that plays the Gauss-Seidel ring sets ``uses_ring``.

References
----------
Dissertation (shared/seed/): Chapter 2 (formation, RAM, Eq. 2.13), Chapter 3 (Algorithm 2),
Chapter 4 (multi-step planning).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import numpy.typing as npt

from activesense.estimation import planar

if TYPE_CHECKING:
    from activesense.formation.follower import FollowerNoise
    from activesense.roles.fusion import FusionOutput
    from activesense.runtime.scenario import Scenario


@dataclass(frozen=True)
class Belief:
    """What robot ``robot`` knows when it picks its position for step ``step`` + 1."""

    robot: int  #: its id
    step: int  #: the step k
    pose: np.ndarray  #: (3,) its own pose estimate (the fused one, when it has it)
    fused: FusionOutput  #: the fusion center's output as the robot has it
    ring_s: np.ndarray | None = None  #: its final ring proposal s_i (None: not in a ring)
    #: its own filter of the behaviour (:meth:`Strategy.init_local`; its type is the behaviour's)
    local: Any = None


class Strategy:
    """A robot behaviour: where to be at the next step, from what the robot knows."""

    #: the scenario's ``robots.role`` naming it
    name: ClassVar[str] = ""
    #: it takes part in the Gauss-Seidel ring (the fusion center sets one up)
    uses_ring: ClassVar[bool] = False
    #: its robots' hardware is a recording (a player stands in for the simulator)
    recorded: ClassVar[bool] = False

    @classmethod
    def from_scenario(cls, scn: Scenario) -> Strategy:
        return cls()

    def init_local(self, i: int) -> Any:
        """Robot i's own filter of this behaviour at k = 0 (None: it keeps none)."""
        return None

    def step_local(
        self,
        local: Any,
        v: npt.NDArray[np.float64],
        omega: npt.NDArray[np.float64],
        dt: npt.NDArray[np.float64],
        rel: npt.NDArray[np.float64],
    ) -> Any:
        """``local`` after the step's odometry (v, omega, dt per tick) and robot-to-robot
        measurements ``rel``."""
        return local

    def next_position(self, belief: Belief) -> np.ndarray:
        """The robot's next position p(k+1), m (default: hold)."""
        return np.asarray(belief.pose[:2])

    def warm_up(self, belief: Belief) -> None:
        """Run :meth:`next_position` once on throwaway data (imports, compiled kernels)."""
        self.next_position(belief)


class Hold(Strategy):
    """Role ``replay``: recorded robots cannot obey; each holds its estimated position."""

    name = "replay"
    recorded = True


def keep_within(s: npt.ArrayLike, radius: float) -> np.ndarray:
    """The relative position ``s`` (robot minus predicted target, m) pulled in radially to
    ||s|| = ``radius`` when it lies farther out; unchanged inside (or with radius = inf).

    The range a tracker keeps to its target (``robots.keep_range``): the objective of a
    distance-only sensor, Eq. (3.26) with constant sigma_d, does not depend on its range to the
    target, only on its direction; its best point within one step's reach (Eq. 3.33) lies
    farther out each step (a step across the line of sight lengthens it), so without this
    rule a distance sensor drifts out of its sensing range in a long session.
    """
    s = np.asarray(s, dtype=float)
    d = float(np.hypot(s[0], s[1]))
    if d <= radius:
        return s
    return s * (radius / d)


@dataclass(frozen=True)
class Tracker(Strategy):
    """Role ``tracker``: the one-step Gauss-Seidel ring (Algorithm 2); p_S(k+1) =
    p_T(k+1|k) + s_i, with s_i kept within ``keep`` of the predicted target
    (:func:`keep_within`). A tracker out of the ring holds its position."""

    #: farthest a command lies from the predicted target, m (inf: no limit)
    keep: float = float("inf")

    name: ClassVar[str] = "tracker"
    uses_ring: ClassVar[bool] = True

    @classmethod
    def from_scenario(cls, scn: Scenario) -> Tracker:
        return cls(keep_distance(scn))

    def next_position(self, belief: Belief) -> np.ndarray:
        if belief.ring_s is None:
            return np.asarray(belief.pose[:2])
        x_pred = np.asarray(belief.fused.x_pred[:2], dtype=float)
        return x_pred + keep_within(belief.ring_s, self.keep)


def keep_distance(scn: Scenario) -> float:
    """The farthest a tracker's command lies from the predicted target, m: ``robots.keep_range``
    times ``robots.sensing_range``, at least ``robots.rho``; inf when keep_range is 0."""
    r = scn.robots
    return max(r.keep_range * r.sensing_range, r.rho) if r.keep_range > 0 else float("inf")


@dataclass(frozen=True, eq=False)
class Multistep(Strategy):
    """Role ``multistep``: the first position of the robot's K-step plan (Chapter 4), kept
    within ``keep`` of the predicted target p_T(k+1|k) (:func:`keep_within`)."""

    Phi: np.ndarray  #: (4, 4) target transition
    Q: np.ndarray  #: (4, 4) target process noise
    horizon: int  #: K, steps planned
    r: float  #: step radius v_max dt, m
    rho: float  #: closest approach, m (at least 1 mm)
    sigma_d: float  #: distance noise std, m
    max_sweeps: int  #: sweeps of the plan's coordinate descent at most
    rtol: float  #: its stop rule
    keep: float = float("inf")  #: farthest the first step lies from the predicted target, m

    name: ClassVar[str] = "multistep"

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"Multistep.horizon must be >= 1, got {self.horizon!r}")

    @classmethod
    def from_scenario(cls, scn: Scenario) -> Multistep:
        from activesense.roles.params import TargetModel

        m = TargetModel.of_scenario(scn)
        r = scn.robots
        return cls(
            m.Phi.copy(),
            m.Q.copy(),
            r.horizon,
            r.v_max * scn.dt,
            max(r.rho, 1e-3),
            r.sigma_d,
            scn.ring.max_sweeps,
            scn.ring.rtol,
            keep_distance(scn),
        )

    def next_position(self, belief: Belief) -> np.ndarray:
        from activesense.tracking.multistep import plan

        f = belief.fused
        traj = plan(
            f.x_post,
            f.P_post,
            self.Phi,
            self.Q,
            np.asarray(belief.pose, dtype=float)[:2],
            self.horizon,
            self.r,
            self.rho,
            self.sigma_d,
            max_sweeps=self.max_sweeps,
            rtol=self.rtol,
        )
        first = np.asarray(traj[0], dtype=float)
        if np.isinf(self.keep):
            return first
        x_pred = np.asarray(f.x_pred[:2], dtype=float)
        return x_pred + keep_within(first - x_pred, self.keep)

    def warm_up(self, belief: Belief) -> None:
        if belief.fused.x_post.size:
            self.next_position(belief)


@dataclass(frozen=True)
class CirclePath(Strategy):
    """Role ``cl``: each robot drives its spawn circle (no target), a waypoint per step."""

    count: int  #: robots on the circle
    radius: float  #: its radius, m
    v_max: float  #: speed limit, m/s (the circle is driven at half of it)
    dt: float  #: step period, s

    name: ClassVar[str] = "cl"

    @classmethod
    def from_scenario(cls, scn: Scenario) -> CirclePath:
        r = scn.robots
        return cls(r.count, r.spawn_radius, r.v_max, scn.dt)

    def next_position(self, belief: Belief) -> np.ndarray:
        return planar.circle_waypoint(
            belief.robot, self.count, self.radius, self.v_max, self.dt, belief.step
        )


@dataclass(frozen=True)
class FollowerFilter:
    """A follower's relative-pose EKF: [x, y, phi] in the leader's frame and its covariance."""

    x: np.ndarray
    P: np.ndarray


@dataclass(frozen=True, eq=False)
class Formation(Strategy):
    """Role ``formation`` (Chapter 2): robot 0 leads on its plan, the others follow.

    A follower keeps its relative-pose EKF (:class:`FollowerFilter`): propagated over the
    odometry ticks with the leader's input (Eqs. 2.8-2.10), updated with the bearing to the
    leader (robot 0) when measured (Eqs. 2.11-2.12; noise ``cl.sigma_bearing``). It picks its
    next relative position by RAM (Eq. 2.13, over ||p - p0|| <= r) on the prior it would have
    at its slot (Section 2.3.4), and commands the matching absolute position, placed through
    the team's fused estimate of the leader (CL posterior, advanced by its plan).
    """

    u_leader: tuple  #: (v_L, omega_L) of the leader, m/s and rad/s (the team's plan)
    distance: float  #: slot distance, m
    radius_frac: float  #: deviation radius r as a fraction of ||p0||
    dt: float  #: step period, s
    sigma_v: float  #: odometry speed noise std, m/s
    sigma_omega: float  #: odometry turn-rate noise std, rad/s
    sigma_bearing: float  #: bearing-to-leader noise std, rad
    P0: np.ndarray  #: (3, 3) a follower's initial relative-pose covariance

    name: ClassVar[str] = "formation"

    @classmethod
    def from_scenario(cls, scn: Scenario) -> Formation:
        f, r = scn.formation, scn.robots
        return cls(
            (f.leader_speed, f.leader_turn),
            f.distance,
            f.radius_frac,
            scn.dt,
            r.sigma_v,
            r.sigma_omega,
            scn.cl.sigma_bearing,
            2.0 * np.diag(np.square(r.pose_sigma0)),
        )

    def _noise(self) -> FollowerNoise:
        from activesense.formation.follower import FollowerNoise

        return FollowerNoise(sigma_v=self.sigma_v, sigma_w=self.sigma_omega)

    def init_local(self, i: int) -> FollowerFilter | None:
        if i == 0:
            return None
        p0 = planar.formation_slot(i, self.distance)
        return FollowerFilter(np.array([p0[0], p0[1], 0.0]), self.P0.copy())

    def step_local(
        self,
        local: FollowerFilter | None,
        v: npt.NDArray[np.float64],
        omega: npt.NDArray[np.float64],
        dt: npt.NDArray[np.float64],
        rel: npt.NDArray[np.float64],
    ) -> FollowerFilter | None:
        from activesense.formation import follower as fo

        if local is None:
            return None
        noise = self._noise()
        uL = np.array(self.u_leader)
        x, P = local.x, local.P
        for vj, wj, dj in zip(v, omega, dt, strict=True):
            x, P = fo.predict(x, P, uL, (float(vj), float(wj)), float(dj), noise)
        for row in rel:
            if int(row[0]) == 0 and (x[0] != 0.0 or x[1] != 0.0):
                x, P = fo.update(x, P, float(row[2]), self.sigma_bearing)
        return FollowerFilter(x, P)

    def next_position(self, belief: Belief) -> np.ndarray:
        from activesense.formation import follower as fo
        from activesense.formation.solvers import ram

        uL = np.array(self.u_leader)
        xL = np.asarray(belief.fused.x[0], dtype=float)
        lead_next = planar.unicycle(xL, uL[0], uL[1], self.dt)
        if belief.robot == 0:
            return lead_next[:2]
        f = belief.local
        p0 = planar.formation_slot(belief.robot, self.distance)
        r = self.radius_frac * float(np.hypot(*p0))
        cmd = fo.rotate_then_translate(f.x, p0, uL, self.dt)
        _, P_slot = fo.apply_command(f.x, f.P, cmd, uL, self._noise())
        p_next = ram(P_slot, p0, r, self.sigma_bearing)
        return planar.to_global(lead_next, p_next)


#: the behaviour of each ``robots.role``
STRATEGIES: dict[str, type[Strategy]] = {
    cls.name: cls for cls in (Tracker, Multistep, CirclePath, Formation, Hold)
}


def strategy_class(role: str) -> type[Strategy]:
    """The class of the behaviour ``role`` (ValueError naming the known ones otherwise)."""
    try:
        return STRATEGIES[role]
    except KeyError:
        msg = f"unknown robots.role {role!r}; expected one of {sorted(STRATEGIES)}"
        raise ValueError(msg) from None


@functools.lru_cache(maxsize=32)
def strategy_for(scn: Scenario) -> Strategy:
    """The behaviour of the scenario's robots, with its parameters (cached per scenario)."""
    return strategy_class(scn.robots.role).from_scenario(scn)
