"""The session step library: every computation of a session, called by the processes and by
``activesense run --inprocess`` alike, which is how the two agree to the last bit.

A step k (ARCHITECTURE.md, "Processes of one session"):

1. :func:`sim_sense` -- the sim's odometry (k-1 -> k) and measurements at k of every robot;
2. :func:`robot_propagate` -- robot i's own pose EKF over its odometry ticks, with the
   transition accumulated since the last fusion update (Chapter 5, distributed propagation);
3. :func:`fusion_step` -- joint propagation of the cross-covariances, CL update (Modified
   Householder QR), target EKF update with the fused robot poses (their position uncertainty
   folded into the measurement noise) and prediction to k+1, ring set-up;
4. :func:`ring_turn` / :func:`ring_done` -- one robot's turn of the Gauss-Seidel ring
   (Algorithm 2, Eqs. 3.81-3.82) and the stop rule; :func:`ring_run` plays a whole ring;
5. :func:`command_of` (and the role planners) -- the robot's next position;
   :func:`sim_apply` moves the truth with noise: step k+1.

Randomness is the sim's alone (one ``numpy.random.Generator``, drawn in robot-id order, never
in message-arrival order). Pure functions: state in, new state out. No I/O, no clock.

References
----------
Dissertation (shared/seed/): Chapter 3 (Algorithm 2, Eqs. 3.26, 3.81-3.82), Chapter 4
(multi-step planning), Chapter 5 (distributed propagation, QR-compressed CL update).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field

import numpy as np

from activesense.estimation import ekf
from activesense.estimation import measurement as meas
from activesense.estimation.angles import wrap_angle, wrap_scalar
from activesense.estimation.target import cv_model
from activesense.runtime.scenario import Scenario

# --------------------------------------------------------------------------------------------
# Scenario-derived constants
# --------------------------------------------------------------------------------------------


def sensor_of(scn: Scenario, i: int) -> meas.Sensor:
    """Robot i's target sensor, by its modality."""
    return _sensors(scn.robots)[i]


@functools.lru_cache(maxsize=32)
def _sensors(robots) -> tuple:
    """Every robot's sensor (built once per robots spec: a turn of the ring asks for all)."""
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


def formation_slot(scn: Scenario, i: int) -> np.ndarray:
    """Follower i's formation slot p0 in the leader's frame (robot 0 leads): behind the
    leader, alternating sides, one ``distance`` further back every two followers."""
    d = scn.formation.distance
    row = (i + 1) // 2
    side = 1.0 if i % 2 else -1.0
    return np.array([-d * row * math.cos(0.6), side * d * math.sin(0.6) * (1 + 0.3 * (row - 1))])


def spawn_pose(scn: Scenario, i: int) -> np.ndarray:
    """Robot i's nominal initial pose: on a circle, facing the centre (a formation: the leader
    at the origin heading +x, each follower at its slot, heading +x)."""
    if scn.initial_poses:
        return np.array(scn.initial_poses[i], dtype=float)
    if scn.robots.role == "formation":
        if i == 0:
            return np.zeros(3)
        p0 = formation_slot(scn, i)
        return np.array([p0[0], p0[1], 0.0])
    n = scn.robots.count
    a = 2.0 * math.pi * i / n
    R = scn.robots.spawn_radius
    return np.array([R * math.cos(a), R * math.sin(a), wrap_angle(a + math.pi)])


def odo_cov(scn: Scenario) -> np.ndarray:
    return np.diag([scn.robots.sigma_v**2, scn.robots.sigma_omega**2])


def target_model(scn: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Q) of the target over one step (computed once per model; copies returned)."""
    Phi, Q, _ = _target_model(scn.target.model, scn.dt, scn.target.q)
    return Phi.copy(), Q.copy()


@functools.lru_cache(maxsize=16)
def _target_model(model: str, dt: float, q: float):
    if model == "static":
        Phi = np.eye(4)
        Phi[2:, 2:] = 0.0
        Q = 1e-9 * np.eye(4)
    else:
        Phi, Q = cv_model(dt, q)
    return Phi, Q, np.linalg.cholesky(Q)


def ring_members(scn: Scenario) -> list[int]:
    """Robots of the Gauss-Seidel ring, in ring order (every tracker, by id)."""
    if scn.robots.role != "tracker" or not scn.target.enabled:
        return []
    return list(scn.robot_ids)


def ring_sensors(scn: Scenario, order) -> list:
    """The sensors of the ring's robots, in ring order."""
    sensors = _sensors(scn.robots)
    return [sensors[int(i)] for i in order]


# --------------------------------------------------------------------------------------------
# 1. Sim: ground truth, odometry, measurements
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class World:
    """Ground truth at step k and the odometry of the motion k-1 -> k."""

    k: int
    poses: np.ndarray  # (N, 3)
    target: np.ndarray  # (4,) or (0,)
    odometry: tuple = ()  # per robot: (v (n,), omega (n,), dt (n,))


@dataclass(frozen=True)
class Sensing:
    """What robot i's hardware delivers at step k."""

    v: np.ndarray
    omega: np.ndarray
    dt: np.ndarray
    rel: np.ndarray  # (r, 3) [id, range, bearing]
    target: np.ndarray  # (m,)
    landmarks: np.ndarray  # (l, 3)


def _no_odometry() -> tuple:
    e = np.zeros(0)
    return (e, e, e)


def sim_init(scn: Scenario, rng: np.random.Generator) -> World:
    """Truth at k = 0: spawn poses and target x0, perturbed by the initial uncertainty."""
    sig = np.asarray(scn.robots.pose_sigma0)
    poses = np.array([spawn_pose(scn, i) + sig * rng.standard_normal(3) for i in scn.robot_ids])
    poses[:, 2] = wrap_angle(poses[:, 2])
    if scn.target.enabled:
        target = np.asarray(scn.target.x0) + np.asarray(scn.target.prior_sigma) * (
            rng.standard_normal(4)
        )
        if scn.target.model == "static":
            target[2:] = 0.0
    else:
        target = np.zeros(0)
    return World(0, poses, target, tuple(_no_odometry() for _ in scn.robot_ids))


def sim_sense(scn: Scenario, world: World, rng: np.random.Generator) -> list[Sensing]:
    """Every robot's odometry (k-1 -> k) and noisy measurements at k, robot-id order."""
    out = []
    P = world.poses
    rows = P.tolist()  # plain floats: the pair loop is O(N^2) scalar work
    rng_max, s_r, s_b = scn.cl.sensing_range, scn.cl.sigma_range, scn.cl.sigma_bearing
    normal = rng.standard_normal
    for i in scn.robot_ids:
        rel = []
        if scn.cl.enabled:
            xi, yi, thi = rows[i]
            for j in scn.robot_ids:
                if j == i:
                    continue
                dx, dy = rows[j][0] - xi, rows[j][1] - yi
                dist = math.hypot(dx, dy)
                if dist > rng_max or dist < 1e-9:
                    continue
                rng_m = dist + s_r * normal()
                brg = wrap_scalar(math.atan2(dy, dx) - thi + s_b * normal())
                if rng_m > 0.0:  # a range sensor reports no negative range
                    rel.append([j, rng_m, brg])
        z_t = np.zeros(0)
        if world.target.size:
            sensor = sensor_of(scn, i)
            d = world.target[:2] - P[i, :2]
            dist = math.hypot(d[0], d[1])
            if 1e-9 < dist <= scn.robots.sensing_range:
                z = meas.measure(world.target[:2], P[i, :2], sensor)
                z = z + np.sqrt(np.diag(meas.noise_cov(sensor))) * rng.standard_normal(z.size)
                if sensor.kappa_theta:
                    z[-1] = wrap_angle(z[-1])
                z_t = z
        v, w, dt = world.odometry[i]
        out.append(
            Sensing(
                v=v,
                omega=w,
                dt=dt,
                rel=np.array(rel, dtype=float).reshape(-1, 3),
                target=z_t,
                landmarks=np.zeros((0, 3)),
            )
        )
    return out


def _unicycle(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    """Exact unicycle motion over dt at constant (v, w)."""
    x, y, th = pose
    if abs(w) < 1e-12:
        return np.array([x + v * dt * math.cos(th), y + v * dt * math.sin(th), th])
    th2 = th + w * dt
    return np.array(
        [
            x + v / w * (math.sin(th2) - math.sin(th)),
            y - v / w * (math.cos(th2) - math.cos(th)),
            wrap_scalar(th2),
        ]
    )


def motion_plan(scn: Scenario, pose: np.ndarray, goal: np.ndarray) -> tuple:
    """Commanded (v, omega) per odometry tick taking ``pose`` towards ``goal`` in one step.

    Turn in place on the first tick, then drive straight; the displacement is clipped to
    r = v_max dt (the speed limit of Eq. 3.33). With one tick per step the robot turns and
    drives on an arc of the same chord.
    """
    n = scn.odometry_rate
    tick = scn.dt / n
    d = np.asarray(goal, dtype=float) - pose[:2]
    dist = math.hypot(d[0], d[1])
    r = scn.robots.v_max * scn.dt
    if dist > r:
        d = d * (r / dist)
        dist = r
    v = np.zeros(n)
    w = np.zeros(n)
    if dist < 1e-9:
        return v, w
    phi = wrap_scalar(math.atan2(d[1], d[0]) - pose[2])
    if n == 1:
        w[0] = 2.0 * phi / tick
        v[0] = (dist * phi / math.sin(phi) if abs(phi) > 1e-9 else dist) / tick
        return v, w
    w[0] = phi / tick
    v[1:] = dist / (tick * (n - 1))
    return v, w


def sim_apply(
    scn: Scenario, world: World, commands: dict[int, np.ndarray], rng: np.random.Generator
) -> World:
    """Move the truth from k to k+1 under the commands (a missing command: stay) with noise.

    True velocities = commanded + N(0, motion_noise^2); odometry = true + N(0, odo_cov).
    """
    n = scn.odometry_rate
    tick = scn.dt / n
    poses = []
    odo = []
    sv, sw, mn = scn.robots.sigma_v, scn.robots.sigma_omega, scn.robots.motion_noise
    for i in scn.robot_ids:
        pose = world.poses[i]
        goal = commands.get(i)
        v_c, w_c = motion_plan(scn, pose, pose[:2] if goal is None else goal)
        v_t = v_c + mn * rng.standard_normal(n)
        w_t = w_c + mn * rng.standard_normal(n)
        for j in range(n):
            pose = _unicycle(pose, v_t[j], w_t[j], tick)
        poses.append(pose)
        odo.append(
            (v_t + sv * rng.standard_normal(n), w_t + sw * rng.standard_normal(n), np.full(n, tick))
        )
    target = world.target
    if target.size:
        Phi, _, Lq = _target_model(scn.target.model, scn.dt, scn.target.q)
        target = Phi @ target
        if scn.target.model != "static":
            target = target + Lq @ rng.standard_normal(4)
    return World(world.k + 1, np.array(poses), target, tuple(odo))


# --------------------------------------------------------------------------------------------
# 2. Robot: own pose EKF with the accumulated transition
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OwnFilter:
    """Robot i's own block: pose, covariance, transition accumulated since the last update."""

    pose: np.ndarray
    cov: np.ndarray
    phi: np.ndarray = field(default_factory=lambda: np.eye(3))


def robot_init(scn: Scenario, i: int) -> OwnFilter:
    return OwnFilter(spawn_pose(scn, i), np.diag(np.square(scn.robots.pose_sigma0)), np.eye(3))


def robot_propagate(scn: Scenario, filt: OwnFilter, v, omega, dt) -> OwnFilter:
    """One EKF propagation per odometry tick (the odometry's own rate), Chapter 5."""
    from activesense.cl.motion import propagate_robot_ticks

    return OwnFilter(
        *propagate_robot_ticks(filt.pose, filt.cov, filt.phi, v, omega, dt, odo_cov(scn))
    )


def robot_reset(filt: OwnFilter, post_x: np.ndarray, post_P: np.ndarray, j: int) -> OwnFilter:
    """Take the fusion center's posterior of this robot (state index j); restart Phi."""
    return OwnFilter(
        post_x[j].copy(), post_P[3 * j : 3 * j + 3, 3 * j : 3 * j + 3].copy(), np.eye(3)
    )


# --------------------------------------------------------------------------------------------
# 3. Fusion: joint propagation, CL update, target EKF, ring set-up
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FusionState:
    """The fusion center's belief: robots' joint posterior at k-1, target prior for k."""

    x: np.ndarray  # (N, 3)
    P: np.ndarray  # (3N, 3N); with a target (3N+4, 3N+4): [robots; target] jointly
    tx: np.ndarray  # (4,) target prior mean for k, or (0,)
    tP: np.ndarray  # (4, 4) or (0, 0)


@dataclass(frozen=True)
class FusionOutput:
    """What the fusion center publishes at k."""

    x: np.ndarray  # (N, 3) robots' posterior
    P: np.ndarray  # (3N, 3N)
    accepted: int
    rejected: int
    x_post: np.ndarray  # target posterior at k
    P_post: np.ndarray
    x_pred: np.ndarray  # target prior for k+1
    P_pred: np.ndarray
    order: np.ndarray  # ring order (robot ids)
    cs: np.ndarray  # (m, 2) c_i = p_S_i(k) - p_T(k+1|k)
    objective0: float


def fusion_init(scn: Scenario) -> FusionState:
    """The fusion center's prior at k = 0.

    With a target, ``P`` is the joint covariance of [robot poses (3N); target (4)], the
    target's block equal to ``tP``: the target estimate is made from the robots' estimated
    positions, so its error is correlated with theirs, and :func:`fusion_step` carries that
    cross-covariance from step to step (independent at k = 0).
    """
    N = scn.robots.count
    x = np.array([spawn_pose(scn, i) for i in scn.robot_ids])
    P = np.kron(np.eye(N), np.diag(np.square(scn.robots.pose_sigma0)))
    if scn.target.enabled:
        tx = np.asarray(scn.target.x0, dtype=float).copy()
        tP = np.diag(np.square(scn.target.prior_sigma))
        if scn.target.model == "static":
            tx[2:] = 0.0
        C = np.zeros((3 * N, tx.size))  # P_RT, robots-target cross-covariance
        P = np.block([[P, C], [C.T, tP]])
    else:
        tx, tP = np.zeros(0), np.zeros((0, 0))
    return FusionState(x, P, tx, tP)


def _second_order_noise(delta, P_delta, rows: tuple) -> np.ndarray:
    """Second-order term of the innovation covariance of a distance / bearing measurement.

    A measurement h(delta) of the relative position delta = p_target - p_sensor with
    uncertainty P_delta has, to second order, the innovation covariance
    H P H^T + R + R2 with R2_ab = 1/2 tr(H''_a P_delta H''_b P_delta) (the second-order
    EKF; exact for a quadratic h and Gaussian delta). The Hessians grow as 1/d (distance)
    and 1/d^2 (bearing): far away R2 vanishes, at a range comparable to the position
    uncertainty it dominates, which is where the first-order EKF turns overconfident.

    Parameters
    ----------
    delta : (2,) array_like
        Predicted relative position (global frame), nonzero.
    P_delta : (2, 2) array_like
        Its covariance.
    rows : tuple of str
        The measurement's components in order, "range" and/or "bearing".

    Returns
    -------
    (len(rows), len(rows)) ndarray

    References
    ----------
    Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking and
    Navigation* (2001), Section 10.3.3 (second-order filter).
    """
    dx, dy = float(delta[0]), float(delta[1])
    (p11, p12), (p21, p22) = np.asarray(P_delta, dtype=float).tolist()
    r2 = dx * dx + dy * dy
    xy, dd = dx * dy, dy * dy - dx * dx
    r3, r4 = r2 * math.sqrt(r2), r2 * r2
    hess = {  # of ||delta|| and of atan2(dy, dx), as (h11, h12, h22)
        "range": (dy * dy / r3, -xy / r3, dx * dx / r3),
        "bearing": (2.0 * xy / r4, dd / r4, -2.0 * xy / r4),
    }
    HP = []  # H'' P_delta, row-major 2 x 2
    for name in rows:
        h11, h12, h22 = hess[name]
        HP.append(
            (
                h11 * p11 + h12 * p21,
                h11 * p12 + h12 * p22,
                h12 * p11 + h22 * p21,
                h12 * p12 + h22 * p22,
            )
        )
    k = len(rows)
    out = np.empty((k, k))
    for a in range(k):
        A = HP[a]
        for b in range(k):
            B = HP[b]  # tr(A B) = A11 B11 + A12 B21 + A21 B12 + A22 B22
            out[a, b] = 0.5 * (A[0] * B[0] + A[1] * B[2] + A[2] * B[1] + A[3] * B[3])
    return out


def _relative_observations(scn: Scenario, rels: list[np.ndarray], x=None):
    """The robot-to-robot measurements of step k with their noise, and how many were left out.

    With the prior poses ``x`` (N, 3), a measurement whose predicted range is under
    3 sigma_range is left out: two robots that close (a few centimetres apart, against
    position errors of centimetres) give a bearing whose first-order linearization claims far
    more than it knows, and a range the sensor truncates (it reports no negative range), so
    no Gaussian model of either holds; with them the CL EKF diverged (NEES in the thousands).
    The rule looks at the prior, not at the measured value, so it selects no noise.

    Returns
    -------
    obs : RelativeObservations or None
        None when no measurement is left.
    skipped : int
        Measurements left out by the short-range rule.
    """
    from activesense.cl import RelativeObservations

    pairs, z = [], []
    for i, rel in enumerate(rels):
        for row in rel:
            pairs.append([i, int(row[0])])
            z.append([row[1], row[2]])
    if not pairs:
        return None, 0
    pairs = np.array(pairs, dtype=np.int64)
    z = np.array(z, dtype=float)
    skipped = 0
    if x is not None:
        delta = x[pairs[:, 1], :2] - x[pairs[:, 0], :2]
        keep = np.hypot(delta[:, 0], delta[:, 1]) >= 3.0 * scn.cl.sigma_range
        skipped = int((~keep).sum())
        if not keep.any():
            return None, skipped
        pairs, z = pairs[keep], z[keep]
    R = np.diag([scn.cl.sigma_range**2, scn.cl.sigma_bearing**2])
    return RelativeObservations(pairs, z, np.broadcast_to(R, (len(z), 2, 2))), skipped


def _landmark_observations(scn: Scenario, lms: list[np.ndarray]):
    from activesense.cl import LandmarkObservations

    robots, idx, z = [], [], []
    for i, lm in enumerate(lms):
        for row in lm:
            robots.append(i)
            idx.append(int(row[0]))
            z.append([row[1], row[2]])
    if not robots or not scn.landmarks:
        return None
    R = np.diag([scn.cl.sigma_range**2, scn.cl.sigma_bearing**2])
    return LandmarkObservations(
        np.array(robots, dtype=np.int64),
        np.array(idx, dtype=np.int64),
        np.array(z, dtype=float),
        np.broadcast_to(R, (len(z), 2, 2)),
    )


def target_update(scn: Scenario, tx, tP, robot_x, robot_P, targets: list[np.ndarray], cross=None):
    """Target EKF update with every robot's target measurement, stacked (robot-id order).

    Each measurement is taken from robot i's fused position, whose error e_R is correlated
    with the other robots' (CL) and with the target's own (earlier updates used the same
    robots): the innovation r = z - h(x_T, p_i) ~ H e_T - H e_Ri + v has, with the joint
    covariance [[P_TT, P_TR], [P_RT, P_RR]],

        S = H_T P_TT H_T^T + H_T P_TR H_R^T + H_R P_RT H_T^T + H_R P_RR H_R^T + R,

    H_T = [H, 0] on the target, H_R = -H on robot i's position. The robots are not updated by
    the target measurements (a Schmidt, or "consider", update: CL stays CL); the target is,
    with the gain K_T = (P_TT H_T^T + P_TR H_R^T) S^-1, and the cross-covariance follows:

        x_T += K_T r,  P_TT -= K_T S K_T^T,  P_RT -= (P_RT H_T^T + P_RR H_R^T) K_T^T.

    Parameters
    ----------
    tx, tP : (4,), (4, 4) ndarray
        Target prior.
    robot_x : (N, 3) ndarray
        Fused robot poses.
    robot_P : (3N, 3N) ndarray
        Their joint covariance P_RR.
    targets : list of (m_i,) ndarray
        Robot i's target measurement (size 0: none).
    cross : (3N, 4) ndarray, optional
        P_RT (None: zero, the target independent of the robots).

    Returns
    -------
    tx, tP, cross : the target posterior and the updated P_RT.

    References
    ----------
    Chapter 3, Eq. (3.19) (the EKF update); Schmidt-Kalman (consider) update, e.g.
    Simon, *Optimal State Estimation*, Section 7.4.
    """
    n_R = robot_P.shape[0]
    C = np.zeros((n_R, tx.size)) if cross is None else np.asarray(cross, dtype=float)
    HT, HR, rs, Rs = [], [], [], []
    for i, z in enumerate(targets):
        if z.size == 0:
            continue
        sensor = sensor_of(scn, i)
        ps = robot_x[i, :2]
        if np.hypot(*(tx[:2] - ps)) < 1e-9:
            continue
        H = meas.jacobian(tx[:2], ps, sensor)
        Ht = np.zeros((H.shape[0], tx.size))
        Ht[:, :2] = H
        Hr = np.zeros((H.shape[0], n_R))
        Hr[:, 3 * i : 3 * i + 2] = -H
        HT.append(Ht)
        HR.append(Hr)
        # second-order term for the relative position's uncertainty (the robots stop at
        # rho = 1 m from a target known to tens of centimetres: bearing is curved there)
        a, b = slice(0, 2), slice(3 * i, 3 * i + 2)
        P_d = tP[a, a] + robot_P[b, b] - C[b, a] - C[b, a].T
        rows = ("range",) * sensor.kappa_d + ("bearing",) * sensor.kappa_theta
        R2 = _second_order_noise(tx[:2] - ps, P_d, rows)
        Rs.append(meas.noise_cov(sensor) + R2)
        rs.append(meas.residual(z, meas.measure(tx[:2], ps, sensor), sensor))
    if not HT:
        return tx, tP, C
    H_T, H_R, r = np.vstack(HT), np.vstack(HR), np.concatenate(rs)
    R = np.zeros((len(r), len(r)))
    j = 0
    for Ri in Rs:
        R[j : j + len(Ri), j : j + len(Ri)] = Ri
        j += len(Ri)
    PH_T = tP @ H_T.T + C.T @ H_R.T  # cov(e_T, r)
    PH_R = C @ H_T.T + robot_P @ H_R.T  # cov(e_R, r)
    S = H_T @ PH_T + H_R @ PH_R + R
    S = 0.5 * (S + S.T)
    K = np.linalg.solve(S, PH_T.T).T  # K_T = cov(e_T, r) S^-1
    tx = tx + K @ r
    tP = tP - K @ S @ K.T
    C = C - PH_R @ K.T
    return tx, 0.5 * (tP + tP.T), C


def fusion_step(
    scn: Scenario,
    fs: FusionState,
    states: list[OwnFilter | None],
    measurements: list[Sensing | None],
) -> tuple[FusionState, FusionOutput]:
    """Fuse step k: joint propagation, CL update, target update and prediction, ring set-up.

    ``states[i]`` is robot i's propagated own block (None: not heard from, kept as it was);
    ``measurements[i]`` its measurements (None: none).

    With a target, the robots-target cross-covariance P_RT (kept in ``fs.P``, see
    :func:`fusion_init`) is carried through every stage: the robots' propagation (P_iT <-
    Phi_i P_iT), the CL update (the target follows the robots through its correlation with
    them: the CL measurements depend on the robots alone, so p(T | R) is unchanged and
    x_T += A (x_R^+ - x_R), P_TT += A (P_RR^+ - P_RR) A^T, P_TR = A P_RR^+ with
    A = P_TR P_RR^-1, which is the joint EKF update's target part), the target update
    (:func:`target_update`) and the target's prediction (P_RT <- P_RT Phi^T).
    """
    from activesense.cl import cl_update, propagate_joint

    N = scn.robots.count
    n = 3 * N
    Phis = np.array([np.eye(3) if s is None else s.phi for s in states])
    covs = np.array(
        [
            fs.P[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] if s is None else s.cov
            for i, s in enumerate(states)
        ]
    )
    x = np.array([fs.x[i] if s is None else s.pose for i, s in enumerate(states)])
    P = propagate_joint(fs.P[:n, :n], Phis, covs)
    tx, tP = fs.tx, fs.tP
    C = None  # P_RT, (3N, 4)
    if tx.size:
        C = (Phis @ fs.P[:n, n:].reshape(N, 3, tx.size)).reshape(n, tx.size)
    accepted = rejected = 0
    rels = [np.zeros((0, 3)) if m is None else m.rel for m in measurements]
    lms = [np.zeros((0, 3)) if m is None else m.landmarks for m in measurements]
    rel, skipped = _relative_observations(scn, rels, x) if scn.cl.enabled else (None, 0)
    rejected = skipped  # left out by the short-range rule, then by the gate
    lm = _landmark_observations(scn, lms) if scn.cl.enabled else None
    if rel is not None or lm is not None:
        res = cl_update(
            x.reshape(-1),
            P,
            rel,
            lm,
            np.asarray(scn.landmarks, dtype=float).reshape(-1, 2) if lm is not None else None,
            scn.cl.method,
            scn.cl.gate_prob or None,
        )
        x_new = np.asarray(res.x).reshape(N, 3).copy()  # headings wrapped by cl_update
        P_new = np.asarray(res.P)
        if C is not None:
            dx = x_new - x
            dx[:, 2] = wrap_angle(dx[:, 2])
            At = np.linalg.solve(P, C)  # A^T = P_RR^-1 P_RT
            tx = tx + At.T @ dx.reshape(-1)
            tP = tP - C.T @ At + At.T @ P_new @ At
            tP = 0.5 * (tP + tP.T)
            C = P_new @ At
        x, P = x_new, P_new
        acc = np.asarray(res.accepted, dtype=bool)
        accepted = int(acc.sum())
        rejected += int((~acc).sum())
    order = np.array(ring_members(scn), dtype=np.int64)
    cs = np.zeros((0, 2))
    obj0 = 0.0
    if tx.size:
        targets = [np.zeros(0) if m is None else m.target for m in measurements]
        tx, tP, C = target_update(scn, tx, tP, x, P, targets, C)
        Phi, Q = target_model(scn)
        x_pred, P_pred = ekf.predict(tx, tP, Phi, Q)
        C_pred = C @ Phi.T
        P_joint = np.block([[P, C_pred], [C_pred.T, P_pred]])
        if order.size:
            cs = x[order, :2] - x_pred[:2]
            obj0 = ring_objective(scn, P_pred, cs)
    else:
        x_pred, P_pred = tx, tP
        P_joint = P
    out = FusionOutput(x, P, accepted, rejected, tx, tP, x_pred, P_pred, order, cs, obj0)
    return FusionState(x, P_joint, x_pred, P_pred), out


# --------------------------------------------------------------------------------------------
# 4. Gauss-Seidel ring (Algorithm 2)
# --------------------------------------------------------------------------------------------


def ring_objective(scn: Scenario, P_pred: np.ndarray, ss: np.ndarray, order=None) -> float:
    """Trace of the posterior position covariance with relative positions ``ss`` of the ring's
    robots ``order`` (robot ids; default every member, :func:`ring_members`), Eq. (3.26)."""
    order = ring_members(scn) if order is None else [int(j) for j in order]
    fast = _ring_fast(scn, P_pred, ss, -1, order)
    if fast is not None:
        q11, _, q22, det = fast
        return (q11 + q22) / det
    from activesense.tracking import objective

    return float(objective(P_pred[:2, :2], ss, ring_sensors(scn, order)))


@functools.lru_cache(maxsize=32)
def _ring_weights(robots, target_enabled: bool) -> tuple:
    """(a, b) information weights of every robot, by robot id (empty off the tracker role)."""
    if robots.role != "tracker" or not target_enabled:
        return (), ()
    sensors = _sensors(robots)
    return (
        tuple(float(s.info_d) for s in sensors),
        tuple(float(s.info_theta) for s in sensors),
    )


def ring_setup(scn: Scenario, out: FusionOutput, present) -> FusionOutput:
    """``out`` with the ring restricted to the robots ``present`` (ids; those the fusion center
    heard from and sees alive), in ring order: order, c_i and the initial objective."""
    order = [int(j) for j in out.order]
    keep = [t for t, j in enumerate(order) if j in set(int(p) for p in present)]
    if len(keep) == len(order):
        return out
    new_order = np.array([order[t] for t in keep], dtype=np.int64)
    cs = out.cs[keep] if len(out.cs) == len(order) else np.zeros((0, 2))
    obj0 = ring_objective(scn, out.P_pred, cs, new_order) if len(keep) else 0.0
    return dataclasses.replace(out, order=new_order, cs=cs, objective0=obj0)


def _ring_fast(scn: Scenario, P_pred: np.ndarray, ss: np.ndarray, skip: int, order):
    """Eq. (3.82) in plain floats: ``(q11, q12, q22, det)`` with P_i = [[q11, q12], [q12, q22]]
    / det the inverse of Y = P^{-1} + sum_{j != skip} I_j (skip = -1: every robot, the
    posterior of Eq. (3.26)), or None off the fast path's domain (the library path then
    computes, or raises naming the bad input).

    The same sums as :func:`activesense.tracking.conditional_prior` without its per-call
    array validation and small-array numpy calls (a turn is on the ring's critical path);
    round-off apart, the same numbers.
    """
    a_id, b_id = _ring_weights(scn.robots, scn.target.enabled)
    if P_pred.shape[0] < 2 or ss.ndim != 2 or ss.shape[1] != 2 or len(ss) != len(order):
        return None
    if not all(0 <= j < len(a_id) for j in order):
        return None
    a, b = [a_id[j] for j in order], [b_id[j] for j in order]
    (p11, p12), (p21, p22) = P_pred[0, :2].tolist(), P_pred[1, :2].tolist()
    p12 = 0.5 * (p12 + p21)
    det0 = p11 * p22 - p12 * p12
    if not (p11 > 0.0 and p22 > 0.0 and det0 > 0.0 and math.isfinite(det0)):
        return None
    s11, s12, s22 = p22 / det0, -p12 / det0, p11 / det0
    for j, (x, y) in enumerate(ss.tolist()):
        if j == skip:
            continue
        d = x * x + y * y
        if not (d > 0.0 and math.isfinite(d)):
            return None
        w = b[j] / d
        e = (a[j] - w) / d
        s11 += e * x * x + w
        s22 += e * y * y + w
        s12 += e * x * y
    det = s11 * s22 - s12 * s12
    if not (s11 > 0.0 and det > 0.0 and math.isfinite(det)):
        return None
    return s22, -s12, s11, det  # adj(Y): P_i = adj(Y) / det


def ring_turn(
    scn: Scenario,
    P_pred: np.ndarray,
    cs: np.ndarray,
    ss: np.ndarray,
    t: int,
    evaluate=True,
    order=None,
):
    """Turn t of the ring: robot order[t] solves Eq. (3.81) on P_i of Eq. (3.82).

    Parameters
    ----------
    P_pred : (4, 4) ndarray
        Target prior covariance for k+1.
    cs : (m, 2) ndarray
        c_j = p_S_j(k) - p_T(k+1|k) of every ring robot (ring order).
    ss : (m, 2) ndarray
        Every ring robot's latest proposal (ring order; s^(0) = c).
    t : int
        Whose turn.
    evaluate : bool
        Evaluate the objective (only the stop rule needs it, at a sweep's last turn).
    order : sequence of int, optional
        The ring's robots (ids, ring order); default every member (:func:`ring_members`).

    Returns
    -------
    s : (2,) ndarray
        The new proposal s_t.
    ss : (m, 2) ndarray
        The proposals with s_t replaced.
    obj : float or None
        The objective with the new proposals (None unless ``evaluate``).
    """
    r = scn.robots.v_max * scn.dt
    order = ring_members(scn) if order is None else [int(j) for j in order]
    fast = _ring_fast(scn, P_pred, ss, t, order)
    ok_c = cs.ndim == 2 and cs.shape[1] == 2 and 0 <= t < len(cs)
    c1, c2 = cs[t].tolist() if ok_c else (math.nan, math.nan)
    if fast is not None and math.isfinite(c1) and math.isfinite(c2):
        from activesense.tracking.single import solve_single

        q11, q12, q22, det = fast
        a, b = _ring_weights(scn.robots, scn.target.enabled)
        me = order[t]
        x, y, _, _, _ = solve_single(
            q11 / det, q12 / det, q22 / det, c1, c2, float(r), float(scn.robots.rho), a[me], b[me]
        )
        s = np.array([x, y])
    else:  # off the fast path: the library's validated calls (they raise on bad input)
        from activesense.tracking import conditional_prior, optimal_single

        sensors = ring_sensors(scn, order)
        prior = P_pred[:2, :2]
        others = [j for j in range(len(order)) if j != t]
        P_i = conditional_prior(prior, ss[others].reshape(-1, 2), [sensors[j] for j in others])
        s = np.asarray(optimal_single(P_i, cs[t], r, scn.robots.rho, sensors[t]), dtype=float)
    ss = ss.copy()
    ss[t] = s
    return s, ss, (ring_objective(scn, P_pred, ss, order) if evaluate else None)


def ring_done(scn: Scenario, sweep: int, t: int, m: int, prev_obj: float, obj: float) -> bool:
    """Does the ring stop after turn t of ``sweep``? Only at a sweep's end: max sweeps or a
    relative change under rtol (the library's own stop rule, shared with ``tracking.gsr``)."""
    from activesense.tracking import gsr_converged

    if t != m - 1:
        return False
    if sweep + 1 >= scn.ring.max_sweeps:
        return True
    return bool(gsr_converged(prev_obj, obj, scn.ring.rtol))


@dataclass(frozen=True)
class Turn:
    """One ring turn as the wire carries it (a :class:`~activesense.runtime.messages.Proposal`)."""

    robot: int
    sweep: int
    turn: int
    s: np.ndarray
    ss: np.ndarray
    objective: float
    prev_objective: float
    done: bool


def ring_step(scn: Scenario, out: FusionOutput, last: Turn | None) -> Turn:
    """The turn that follows ``last`` (None: the first turn of the step)."""
    m = len(out.order)
    if last is None:
        sweep, t, ss, prev = 0, 0, out.cs, out.objective0
    elif last.turn == m - 1:
        sweep, t, ss, prev = last.sweep + 1, 0, last.ss, last.objective
    else:
        sweep, t, ss, prev = last.sweep, last.turn + 1, last.ss, last.prev_objective
    last_turn = t == m - 1
    s, ss, obj = ring_turn(scn, out.P_pred, out.cs, ss, t, last_turn, out.order)
    if not last_turn:
        obj = prev  # evaluated once per sweep, at its end (all the stop rule needs)
    done = ring_done(scn, sweep, t, m, prev, obj)
    return Turn(int(out.order[t]), sweep, t, s, ss, obj, prev, done)


def ring_run(scn: Scenario, out: FusionOutput) -> list[Turn]:
    """The whole ring of one step, in one process (the in-process reference)."""
    turns: list[Turn] = []
    if len(out.order) == 0:
        return turns
    last = None
    while True:
        last = ring_step(scn, out, last)
        turns.append(last)
        if last.done:
            return turns


# --------------------------------------------------------------------------------------------
# 5. Commands by role
# --------------------------------------------------------------------------------------------


# -- role formation (Chapter 2): robot 0 leads on a straight line, the others follow ----------


@dataclass(frozen=True)
class FollowerFilter:
    """A follower's relative-pose EKF: [x, y, phi] in the leader's frame and its covariance."""

    x: np.ndarray
    P: np.ndarray


def leader_input(scn: Scenario) -> np.ndarray:
    """(v_L, omega_L) of the leader (known to the team: the formation's plan)."""
    return np.array([scn.formation.leader_speed, scn.formation.leader_turn])


def follower_init(scn: Scenario, i: int) -> FollowerFilter:
    p0 = formation_slot(scn, i)
    return FollowerFilter(
        np.array([p0[0], p0[1], 0.0]), 2.0 * np.diag(np.square(scn.robots.pose_sigma0))
    )


def _follower_noise(scn: Scenario):
    from activesense.formation.follower import FollowerNoise

    return FollowerNoise(sigma_v=scn.robots.sigma_v, sigma_w=scn.robots.sigma_omega)


def follower_step(scn: Scenario, f: FollowerFilter, v, omega, dt, rel: np.ndarray):
    """Propagate over the odometry ticks with the leader's input (Eqs. 2.8-2.10), then update
    with the bearing to the leader (robot 0) when measured (Eqs. 2.11-2.12); the bearing is
    the robot-to-robot one, with its noise ``cl.sigma_bearing``."""
    from activesense.formation import follower as fo

    noise = _follower_noise(scn)
    uL = leader_input(scn)
    x, P = f.x, f.P
    for vj, wj, dj in zip(v, omega, dt, strict=True):
        x, P = fo.predict(x, P, uL, (float(vj), float(wj)), float(dj), noise)
    for row in rel:
        if int(row[0]) == 0 and (x[0] != 0.0 or x[1] != 0.0):
            x, P = fo.update(x, P, float(row[2]), scn.cl.sigma_bearing)
    return FollowerFilter(x, P)


def formation_command(scn: Scenario, i: int, k: int, f: FollowerFilter | None, robot_x):
    """Next position of robot i in a formation.

    The leader drives its straight line. A follower picks its next relative position by RAM
    (Eq. 2.13, over ||p - p0|| <= r) on the prior it would have at its slot (Section 2.3.4:
    the covariance after moving to p0), and commands the matching absolute position, placed
    through the team's fused estimate of the leader (CL posterior, advanced by its plan).
    """
    from activesense.formation import follower as fo
    from activesense.formation.solvers import ram

    uL = leader_input(scn)
    xL = np.asarray(robot_x[0], dtype=float)
    lead_next = _unicycle(xL, uL[0], uL[1], scn.dt)
    if i == 0:
        return lead_next[:2]
    p0 = formation_slot(scn, i)
    r = scn.formation.radius_frac * float(np.hypot(*p0))
    cmd = fo.rotate_then_translate(f.x, p0, uL, scn.dt)
    _, P_slot = fo.apply_command(f.x, f.P, cmd, uL, _follower_noise(scn))
    p_next = ram(P_slot, p0, r, scn.cl.sigma_bearing)
    c, s_ = math.cos(lead_next[2]), math.sin(lead_next[2])
    return lead_next[:2] + np.array(
        [c * p_next[0] - s_ * p_next[1], s_ * p_next[0] + c * p_next[1]]
    )


def command_of(x_pred: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Next position p_S(k+1) = p_T(k+1|k) + s_i."""
    return np.asarray(x_pred[:2], dtype=float) + np.asarray(s, dtype=float)


def mrclam_run(scn: Scenario):
    """The MR.CLAM dataset of ``scn`` on its step grid (``scn.dt``), covering ``scn.steps``."""
    from activesense.datasets import align, load_mrclam

    data = load_mrclam(scn.dataset, n_robots=scn.robots.count)
    return align(data, dt=scn.dt, duration=(scn.steps + 0.5) * scn.dt)


def mrclam_sensing(run, k: int, n: int) -> list[Sensing]:
    """What each robot's hardware delivered over step k of a recorded run (odometry pieces,
    robot and landmark measurements); nothing at k = 0, where the filters start."""
    out = []
    for i in range(n):
        seg = run.segments[k][i] if k else np.zeros((0, 3))
        rel = run.rel[k] if k else np.zeros((0, 4))
        lm = run.lm[k] if k else np.zeros((0, 4))
        mine = rel[:, 0] == i
        mine_lm = lm[:, 0] == i
        out.append(
            Sensing(
                v=seg[:, 0].copy(),
                omega=seg[:, 1].copy(),
                dt=seg[:, 2].copy(),
                rel=np.c_[rel[mine, 1], rel[mine, 2:4]].reshape(-1, 3),
                target=np.zeros(0),
                landmarks=np.c_[lm[mine_lm, 1], lm[mine_lm, 2:4]].reshape(-1, 3),
            )
        )
    return out


def mrclam_world(run, k: int) -> World:
    """Ground truth at step k (robots outside their ground-truth span left out: NaN rows)."""
    return World(k, run.truth[k], np.zeros(0))


def cl_path_command(scn: Scenario, i: int, k: int) -> np.ndarray:
    """Role ``cl``: robot i drives its spawn circle (no target), a waypoint per step."""
    R = scn.robots.spawn_radius
    w = 0.5 * scn.robots.v_max / R
    a = 2.0 * math.pi * i / scn.robots.count + w * scn.dt * (k + 1)
    return np.array([R * math.cos(a), R * math.sin(a)])


def multistep_command(scn: Scenario, i: int, own_pos, x_post, P_post) -> np.ndarray:
    """Role ``multistep``: the first position of robot i's K-step plan (Chapter 4)."""
    from activesense.tracking.multistep import plan

    Phi, Q = target_model(scn)
    traj = plan(
        x_post,
        P_post,
        Phi,
        Q,
        np.asarray(own_pos, dtype=float)[:2],
        scn.robots.horizon,
        scn.robots.v_max * scn.dt,
        max(scn.robots.rho, 1e-3),
        scn.robots.sigma_d,
        max_sweeps=scn.ring.max_sweeps,
        rtol=scn.ring.rtol,
    )
    return np.asarray(traj[0], dtype=float)


def warm_up(scn: Scenario, role: str) -> None:
    """Run each library call of ``role`` once on throwaway data before the clock starts.

    First calls import lazily (scipy.sparse, scipy.stats) and fill caches: about a second of
    CPU per process that would otherwise land in step 0 of a session. Results are discarded;
    nothing of the session's state or randomness is touched.
    """
    rng = np.random.default_rng(12345)
    world = sim_init(scn, rng)
    sensing = sim_sense(scn, world, rng)
    if role == "sim":
        sim_apply(scn, world, {}, rng)
        return
    filters = [robot_init(scn, i) for i in scn.robot_ids]
    one = (np.array([0.1]), np.array([0.01]), np.array([scn.dt / scn.odometry_rate]))
    filters = [robot_propagate(scn, f, *one) for f in filters]
    _, out = fusion_step(scn, fusion_init(scn), filters, sensing)
    if role == "fusion":
        return
    if out.order.size:
        ring_step(scn, out, None)
    if scn.robots.role == "multistep" and out.x_post.size:
        multistep_command(scn, 0, filters[0].pose, out.x_post, out.P_post)
    if scn.robots.role == "formation" and scn.robots.count > 1:
        f = follower_step(scn, follower_init(scn, 1), *one, sensing[1].rel)
        formation_command(scn, 1, 0, f, out.x)
