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
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import numpy.typing as npt

from activesense.estimation import planar
from activesense.estimation.angles import wrap_scalar

if TYPE_CHECKING:
    from activesense.formation.follower import FollowerNoise
    from activesense.roles.fusion import FusionOutput
    from activesense.runtime.scenario import Scenario


@dataclass(frozen=True, slots=True)  # slots: half the cost of a frozen __init__, cold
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
    d = math.hypot(float(s[0]), float(s[1]))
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
        s, x = belief.ring_s, belief.fused.x_pred
        if _f64(s) and s.shape == (2,) and _f64(x) and x.ndim == 1 and x.shape[0] >= 2:
            # keep_within and the sum on floats: the same IEEE operations as on the arrays,
            # with one array made instead of four (a robot makes it cold, once a step)
            s1, s2 = s.tolist()
            d = math.hypot(s1, s2)
            if not d <= self.keep:  # as keep_within (a NaN distance scales too)
                f = self.keep / d
                s1, s2 = s1 * f, s2 * f
            x1, x2 = x[:2].tolist()
            return np.array([x1 + s1, x2 + s2])
        x_pred = np.asarray(x[:2], dtype=float)
        return x_pred + keep_within(s, self.keep)


def _f64(a: object) -> bool:
    """Is ``a`` a float64 ndarray?"""
    return type(a) is np.ndarray and a.dtype == _F64


_F64 = np.dtype(np.float64)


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


def relative_prior(
    leader: npt.ArrayLike, follower: npt.ArrayLike, pose_sigma0: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """A follower's relative pose to the leader at k = 0 and its covariance, from both robots'
    nominal initial poses, each uncertain by ``pose_sigma0`` (independent, Gaussian).

    x = [C(phi_L)^T (p_F - p_L), phi_F - phi_L] (Eqs. 2.2 and 2.4), linearized at the nominal
    poses: P = A_F S A_F^T + A_L S A_L^T, S = diag(pose_sigma0^2). The leader's heading error
    turns the whole offset p_F - p_L (dx/dphi_L = [y, -x, -1]): at a 3 m slot its 0.02 rad
    of the shipped scenarios is a 0.06 m error across the line of sight, as large as the
    position errors themselves.

    Parameters
    ----------
    leader, follower : (3,) array_like
        Nominal initial poses [x (m), y (m), heading (rad)] in the global frame.
    pose_sigma0 : (3,) array_like
        Std of each robot's initial pose [x, y, heading], m and rad.

    Returns
    -------
    x0 : (3,) ndarray
        [x, y, phi] of the follower in the leader's frame.
    P0 : (3, 3) ndarray

    References
    ----------
    Dissertation (shared/seed/), Chapter 2, Section 2.3.1, Eqs. (2.2) and (2.4).
    """
    L = np.asarray(leader, dtype=float)
    F = np.asarray(follower, dtype=float)
    S = np.diag(np.square(np.asarray(pose_sigma0, dtype=float)))
    c, s = np.cos(L[2]), np.sin(L[2])
    Rt = np.array([[c, s], [-s, c]])  # C(phi_L)^T
    p = Rt @ (F[:2] - L[:2])
    x0 = np.array([p[0], p[1], wrap_scalar(float(F[2] - L[2]))])
    A_F = np.zeros((3, 3))
    A_F[:2, :2] = Rt
    A_F[2, 2] = 1.0
    A_L = np.zeros((3, 3))
    A_L[:2, :2] = -Rt
    A_L[:, 2] = [p[1], -p[0], -1.0]
    P0 = A_F @ S @ A_F.T + A_L @ S @ A_L.T
    return x0, 0.5 * (P0 + P0.T)


def leader_noise_jacobian(x: npt.ArrayLike, dt: float) -> npt.NDArray[np.float64]:
    """G_L = d x_{k+1} / d [w_vL, w_omegaL]: how noise on the leader's velocities enters the
    follower's relative pose over one Euler step of ``dt`` s (Eq. 2.7 with its -v_L and the
    frame turn -omega_L J p of a turning leader).

    Eq. (2.9) has no such term: the dissertation's leader drives its (v_L, omega_L) exactly.
    The simulated one does not (robots.motion_noise on each velocity, per odometry tick), and
    a filter that leaves the leader's noise out is overconfident.

    Parameters
    ----------
    x : (3,) array_like
        [x, y, phi] at k (the linearization point).
    dt : float
        Step length, s.

    Returns
    -------
    (3, 2) ndarray
        [[-dt, y dt], [0, -x dt], [0, -dt]].

    References
    ----------
    Dissertation (shared/seed/), Chapter 2, Eqs. (2.5)-(2.9).
    """
    px, py = float(np.asarray(x)[0]), float(np.asarray(x)[1])
    return np.array([[-dt, py * dt], [0.0, -px * dt], [0.0, -dt]])


@dataclass(frozen=True, eq=False)
class Formation(Strategy):
    """Role ``formation`` (Chapter 2): robot 0 leads on its plan, the others follow.

    The leader drives its plan: the straight line (an arc when ``u_leader`` turns) from its
    nominal spawn pose at (v_L, omega_L), commanding the plan's pose of the next step (as the
    ``cl`` role commands its circle's waypoints). A command is a global position the robot
    reaches from its true pose, so a leader that advanced its *estimate* by the plan instead
    moved by the plan plus that estimate's whole error, every step: with bearing-only CL
    (no absolute reference) that error is as large as the step, and the leader wandered off
    the line the followers' filters assume (issue 16: follower 1's relative RMSE 29 m in
    2,000 steps).

    A follower keeps its relative-pose EKF (:class:`FollowerFilter`, started by
    :func:`relative_prior`): propagated over the odometry ticks with the leader's input
    (Eqs. 2.8-2.10) and the leader's own motion noise (:func:`leader_noise_jacobian`,
    ``sigma_leader``), updated with the bearing to the leader (robot 0) when measured
    (Eqs. 2.11-2.12; noise ``cl.sigma_bearing``). It picks its next relative position by RAM
    (Eq. 2.13, over ||p - p0|| <= r) on the prior it would have at its slot (Section 2.3.4),
    and commands it placed in the leader's planned pose of the next step: the team's fused
    (CL) estimate of the leader, the anchor before, drifts from the truth with no bound
    (bearings fix no global position nor heading: 26 m off after 1,000 s) and took the
    formation with it.
    """

    u_leader: tuple  #: (v_L, omega_L) of the leader, m/s and rad/s (the team's plan)
    distance: float  #: slot distance, m
    radius_frac: float  #: deviation radius r as a fraction of ||p0||
    dt: float  #: step period, s
    sigma_v: float  #: odometry speed noise std, m/s
    sigma_omega: float  #: odometry turn-rate noise std, rad/s
    sigma_bearing: float  #: bearing-to-leader noise std, rad
    spawn: np.ndarray  #: (N, 3) nominal initial poses; the leader's plan starts at spawn[0]
    pose_sigma0: tuple  #: std of each robot's initial pose [x, y, heading], m and rad
    #: std of the leader's true velocities about its plan (robots.motion_noise), m/s and rad/s
    sigma_leader: float = 0.0

    name: ClassVar[str] = "formation"

    def __post_init__(self) -> None:
        for f in ("sigma_v", "sigma_omega", "sigma_leader"):
            v = getattr(self, f)
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"Formation.{f} must be finite and >= 0, got {v!r}")
        spawn = np.asarray(self.spawn)
        if spawn.ndim != 2 or spawn.shape[1] != 3 or not np.all(np.isfinite(spawn)):
            raise ValueError(f"Formation.spawn must be finite (N, 3) poses, got {self.spawn!r}")

    @classmethod
    def from_scenario(cls, scn: Scenario) -> Formation:
        from activesense.roles.params import spawn_poses

        f, r = scn.formation, scn.robots
        return cls(
            (f.leader_speed, f.leader_turn),
            f.distance,
            f.radius_frac,
            scn.dt,
            r.sigma_v,
            r.sigma_omega,
            scn.cl.sigma_bearing,
            spawn_poses(scn).copy(),
            tuple(r.pose_sigma0),
            r.motion_noise,
        )

    def _noise(self) -> FollowerNoise:
        from activesense.formation.follower import FollowerNoise

        return FollowerNoise(sigma_v=self.sigma_v, sigma_w=self.sigma_omega)

    def leader_plan(self, k: int) -> np.ndarray:
        """The leader's planned pose at step k, (3,): spawn[0] driven at ``u_leader`` for
        k dt s (exact unicycle motion)."""
        vL, wL = self.u_leader
        return planar.unicycle(np.asarray(self.spawn[0], dtype=float), vL, wL, k * self.dt)

    def _predict(
        self, x: np.ndarray, P: np.ndarray, u_follower: tuple[float, float], dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. (2.8)-(2.10) over ``dt`` s, plus the leader's noise G_L Q_L G_L^T."""
        from activesense.formation import follower as fo

        GL = leader_noise_jacobian(x, dt)
        x, P = fo.predict(x, P, np.array(self.u_leader), u_follower, dt, self._noise())
        return x, P + self.sigma_leader**2 * (GL @ GL.T)

    def init_local(self, i: int) -> FollowerFilter | None:
        if i == 0:
            return None
        x0, P0 = relative_prior(self.spawn[0], self.spawn[i], self.pose_sigma0)
        return FollowerFilter(x0, P0)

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
        x, P = local.x, local.P
        for vj, wj, dj in zip(v, omega, dt, strict=True):
            x, P = self._predict(x, P, (float(vj), float(wj)), float(dj))
        for row in rel:
            if int(row[0]) == 0 and (x[0] != 0.0 or x[1] != 0.0):
                x, P = fo.update(x, P, float(row[2]), self.sigma_bearing)
        return FollowerFilter(x, P)

    def next_position(self, belief: Belief) -> np.ndarray:
        from activesense.formation import follower as fo
        from activesense.formation.solvers import ram

        lead_next = self.leader_plan(belief.step + 1)
        if belief.robot == 0:
            return lead_next[:2]
        f = belief.local
        p0 = planar.formation_slot(belief.robot, self.distance)
        r = self.radius_frac * float(np.hypot(*p0))
        # the prior at the slot: both halves of the rotate-then-translate command that takes
        # the follower there (fo.apply_command, with the leader's noise)
        cmd = fo.rotate_then_translate(f.x, p0, np.array(self.u_leader), self.dt)
        x, P = f.x, f.P
        for u in cmd.phases():
            x, P = self._predict(x, P, u, 0.5 * cmd.dt)
        p_next = ram(P, p0, r, self.sigma_bearing)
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
