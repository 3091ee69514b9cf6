"""Small frozen parameter objects of each role, derived once from a Scenario.

A role's functions take these, not the whole :class:`~activesense.runtime.scenario.Scenario`:
what each computation depends on is in its signature. ``X.from_scenario(scn)`` is cached (a
Scenario is frozen and hashable), so a process or the in-process run may call it per step.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from activesense.estimation import measurement as meas
from activesense.estimation import planar
from activesense.estimation.measurement import Sensor
from activesense.estimation.target import cv_model, ou_model

if TYPE_CHECKING:
    from activesense.runtime.scenario import Scenario


def _frozen(a: npt.ArrayLike) -> np.ndarray:
    # a new float array, shared read-only by convention: not flagged so, for a read-only
    # array is another type to numba's kernels (another compiled specialization)
    return np.array(a, dtype=float)


def _check_positive(owner: str, **values: float) -> None:
    for name, v in values.items():
        if not v > 0:
            raise ValueError(f"{owner}.{name} must be positive, got {v!r}")


def sensors_of(scn: Scenario) -> tuple[Sensor, ...]:
    """Every robot's target sensor by its modality (robot-id order)."""
    robots = scn.robots
    out = []
    for i in range(robots.count):
        mod = robots.modalities[i % len(robots.modalities)]
        out.append(
            meas.Sensor(
                sigma_d=robots.sigma_d if mod in ("distance", "both") else None,
                sigma_theta=robots.sigma_theta if mod in ("bearing", "both") else None,
            )
        )
    return tuple(out)


def spawn_poses(scn: Scenario) -> npt.NDArray[np.float64]:
    """(N, 3) nominal initial poses: the scenario's, else on the spawn circle facing the
    centre (a formation: the leader at the origin heading +x, each follower at its slot)."""
    if scn.initial_poses:
        return _frozen(scn.initial_poses)
    n = scn.robots.count
    if scn.robots.role == "formation":
        rows = [np.zeros(3)]
        for i in range(1, n):
            p0 = planar.formation_slot(i, scn.formation.distance)
            rows.append(np.array([p0[0], p0[1], 0.0]))
        return _frozen(rows)
    return _frozen([planar.circle_pose(i, n, scn.robots.spawn_radius) for i in range(n)])


@dataclass(frozen=True, eq=False)
class TargetModel:
    """The target's motion over one step, x(k+1) = Phi x(k) + w, w ~ N(0, Q)."""

    Phi: np.ndarray  #: (4, 4) state transition
    Q: np.ndarray  #: (4, 4) process-noise covariance
    Lq: np.ndarray  #: (4, 4) lower Cholesky factor of Q (the sim's draws)
    static: bool  #: a static target (no velocity, no process noise drawn)

    @staticmethod
    @functools.lru_cache(maxsize=16)
    def of(model: str, dt: float, q: float, tau: float | None = None) -> TargetModel:
        """The model ``model`` over a step of ``dt`` s: ``ou`` (:func:`~activesense.
        estimation.target.ou_model`, correlation time ``tau`` s, required), ``cv``
        (:func:`~activesense.estimation.target.cv_model`, Eq. 3.83) or ``static``; ``q`` the
        velocity noise intensity, m^2/s^3. ValueError names an unknown model or a missing tau.
        """
        if model == "static":
            Phi = np.eye(4)
            Phi[2:, 2:] = 0.0
            Q = 1e-9 * np.eye(4)
        elif model == "cv":
            Phi, Q = cv_model(dt, q)
        elif model == "ou":
            if tau is None:
                raise ValueError("TargetModel.of: model 'ou' needs tau (s), got None")
            Phi, Q = ou_model(dt, q, tau)
        else:
            raise ValueError(f"TargetModel.of: model {model!r}, expected ou, cv or static")
        return TargetModel(
            _frozen(Phi), _frozen(Q), _frozen(np.linalg.cholesky(Q)), model == "static"
        )

    @staticmethod
    def of_scenario(scn: Scenario) -> TargetModel:
        """The model of the scenario's ``[target]`` (sim, fusion and planners share it)."""
        t = scn.target
        return TargetModel.of(t.model, scn.dt, t.q, t.tau if t.model == "ou" else None)


@dataclass(frozen=True, eq=False)
class SimParams:
    """What the simulator needs: kinematics, noise, sensing."""

    count: int  #: number of robots N
    dt: float  #: step period, s
    ticks: int  #: odometry ticks per step
    v_max: float  #: speed limit, m/s
    sigma_v: float  #: odometry speed noise std, m/s
    sigma_omega: float  #: odometry turn-rate noise std, rad/s
    motion_noise: float  #: true motion noise std about the command, m/s and rad/s
    spawn: np.ndarray  #: (N, 3) nominal initial poses
    pose_sigma0: np.ndarray  #: (3,) initial pose error std
    cl_enabled: bool  #: robot-to-robot measurements
    cl_range: float  #: robot-to-robot sensing range, m
    sigma_range: float  #: robot-to-robot range noise std, m
    sigma_bearing: float  #: robot-to-robot bearing noise std, rad
    sensors: tuple  #: every robot's target Sensor
    target_range: float  #: target sensing range, m
    target_enabled: bool  #: a target
    target_x0: np.ndarray  #: (4,) target's nominal initial state
    target_sigma0: np.ndarray  #: (4,) its initial error std
    target: TargetModel | None  #: its motion (None: no target)

    def __post_init__(self) -> None:
        _check_positive("SimParams", count=self.count, dt=self.dt, ticks=self.ticks)

    @staticmethod
    @functools.lru_cache(maxsize=32)
    def from_scenario(scn: Scenario) -> SimParams:
        r, t = scn.robots, scn.target
        return SimParams(
            count=r.count,
            dt=scn.dt,
            ticks=scn.odometry_rate,
            v_max=r.v_max,
            sigma_v=r.sigma_v,
            sigma_omega=r.sigma_omega,
            motion_noise=r.motion_noise,
            spawn=spawn_poses(scn),
            pose_sigma0=_frozen(r.pose_sigma0),
            cl_enabled=scn.cl.enabled,
            cl_range=scn.cl.sensing_range,
            sigma_range=scn.cl.sigma_range,
            sigma_bearing=scn.cl.sigma_bearing,
            sensors=sensors_of(scn),
            target_range=r.sensing_range,
            target_enabled=t.enabled,
            target_x0=_frozen(t.x0),
            target_sigma0=_frozen(t.prior_sigma),
            target=TargetModel.of_scenario(scn) if t.enabled else None,
        )


@dataclass(frozen=True, eq=False)
class RobotParams:
    """What a robot's own pose filter needs."""

    spawn: np.ndarray  #: (N, 3) nominal initial poses (the filters' prior means)
    P0: np.ndarray  #: (3, 3) initial pose covariance
    odo_cov: np.ndarray  #: (2, 2) odometry noise covariance of (v, omega)

    @staticmethod
    @functools.lru_cache(maxsize=32)
    def from_scenario(scn: Scenario) -> RobotParams:
        r = scn.robots
        return RobotParams(
            spawn=spawn_poses(scn),
            P0=_frozen(np.diag(np.square(r.pose_sigma0))),
            odo_cov=_frozen(np.diag([r.sigma_v**2, r.sigma_omega**2])),
        )


@dataclass(frozen=True, eq=False)
class RingParams:
    """The Gauss-Seidel ring (Algorithm 2): members, their sensors, the step's limits."""

    members: tuple  #: robot ids of the ring, in ring order (empty: no ring)
    sensors: tuple  #: every robot's target Sensor, by robot id
    info_d: tuple  #: a_j = 1/sigma_d^2 of every robot (0: no range), by robot id
    info_theta: tuple  #: b_j = 1/sigma_theta^2 (0: no bearing), by robot id
    r: float  #: step radius v_max dt, m
    rho: float  #: closest allowed approach to the target, m
    max_sweeps: int  #: sweeps at most
    rtol: float  #: relative objective change that stops the ring

    def __post_init__(self) -> None:
        _check_positive("RingParams", max_sweeps=self.max_sweeps)

    def sensors_in(self, order: Iterable[int]) -> list[Sensor]:
        """The sensors of the robots ``order`` (ids), in that order."""
        return [self.sensors[int(i)] for i in order]

    @staticmethod
    @functools.lru_cache(maxsize=32)
    def from_scenario(scn: Scenario) -> RingParams:
        from activesense.roles.strategies import strategy_class

        sensors = sensors_of(scn)
        ring = strategy_class(scn.robots.role).uses_ring and scn.target.enabled
        return RingParams(
            members=tuple(scn.robot_ids) if ring else (),
            sensors=sensors,
            info_d=tuple(float(s.info_d) for s in sensors) if ring else (),
            info_theta=tuple(float(s.info_theta) for s in sensors) if ring else (),
            r=scn.robots.v_max * scn.dt,
            rho=scn.robots.rho,
            max_sweeps=scn.ring.max_sweeps,
            rtol=scn.ring.rtol,
        )


@dataclass(frozen=True, eq=False)
class FusionParams:
    """What the fusion center needs: priors, the CL update's noise and method, the target."""

    count: int  #: number of robots N
    spawn: np.ndarray  #: (N, 3) the robots' prior means at k = 0
    pose_sigma0: np.ndarray  #: (3,) their prior std
    cl_enabled: bool  #: the CL update runs
    sigma_range: float  #: robot-to-robot range noise std, m
    sigma_bearing: float  #: their bearing noise std, rad
    landmark_sigma_range: float  #: landmark range noise std, m
    landmark_sigma_bearing: float  #: their bearing noise std, rad
    landmarks: np.ndarray  #: (L, 2) the landmark map (empty: none)
    method: str  #: the CL update's method (:data:`activesense.cl.METHODS`)
    gate_prob: float | None  #: chi-square gate probability (None: no gate)
    sensors: tuple  #: every robot's target Sensor
    target_enabled: bool  #: a target
    target_x0: np.ndarray  #: (4,) target prior mean at k = 0
    target_P0: np.ndarray  #: (4, 4) its prior covariance
    target: TargetModel | None  #: its motion
    ring: RingParams  #: the ring set up at each step

    def __post_init__(self) -> None:
        _check_positive("FusionParams", count=self.count)

    @staticmethod
    @functools.lru_cache(maxsize=32)
    def from_scenario(scn: Scenario) -> FusionParams:
        t = scn.target
        x0 = np.asarray(t.x0, dtype=float).copy()
        if t.model == "static":
            x0[2:] = 0.0
        return FusionParams(
            count=scn.robots.count,
            spawn=spawn_poses(scn),
            pose_sigma0=_frozen(scn.robots.pose_sigma0),
            cl_enabled=scn.cl.enabled,
            sigma_range=scn.cl.sigma_range,
            sigma_bearing=scn.cl.sigma_bearing,
            landmark_sigma_range=scn.cl.landmark_sigma_range or scn.cl.sigma_range,
            landmark_sigma_bearing=scn.cl.landmark_sigma_bearing or scn.cl.sigma_bearing,
            landmarks=_frozen(np.asarray(scn.landmarks, dtype=float).reshape(-1, 2)),
            method=scn.cl.method,
            gate_prob=scn.cl.gate_prob or None,
            sensors=sensors_of(scn),
            target_enabled=t.enabled,
            target_x0=_frozen(x0),
            target_P0=_frozen(np.diag(np.square(t.prior_sigma))),
            target=TargetModel.of_scenario(scn) if t.enabled else None,
            ring=RingParams.from_scenario(scn),
        )
