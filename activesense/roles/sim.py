"""The simulator's step: ground truth, odometry and measurements (step 1 and the end of a step
k, docs/architecture.md "Processes of one session"), and a recorded run played in its place.

Randomness is the sim's alone: one ``numpy.random.Generator``, drawn in robot-id order, never
in message-arrival order. Pure functions: state in, new state out.

References
----------
Dissertation (shared/seed/): Chapter 3 (target model, sensors), Chapter 5 (robots, odometry,
relative measurements).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from activesense.estimation import measurement as meas
from activesense.estimation import planar
from activesense.estimation.angles import wrap_angle, wrap_scalar
from activesense.roles.params import SimParams

if TYPE_CHECKING:
    from activesense.datasets.mrclam import AlignedRun
    from activesense.runtime.scenario import Scenario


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


def init(p: SimParams, rng: np.random.Generator) -> World:
    """Truth at k = 0: spawn poses and target x0, perturbed by the initial uncertainty."""
    sig = p.pose_sigma0
    poses = np.array([p.spawn[i] + sig * rng.standard_normal(3) for i in range(p.count)])
    poses[:, 2] = wrap_angle(poses[:, 2])
    if p.target_enabled:
        target = p.target_x0 + p.target_sigma0 * rng.standard_normal(4)
        if p.target is None:
            raise ValueError("SimParams.target_enabled with no target model (target is None)")
        if p.target.static:
            target[2:] = 0.0
    else:
        target = np.zeros(0)
    return World(0, poses, target, tuple(_no_odometry() for _ in range(p.count)))


def sense(p: SimParams, world: World, rng: np.random.Generator) -> list[Sensing]:
    """Every robot's odometry (k-1 -> k) and noisy measurements at k, robot-id order.

    The noise is drawn in one call, in the order of the robot-by-robot loop it stands for:
    for robot i, the range and then the bearing noise of every robot j it sees (j ascending,
    range within ``p.cl_range``), then its target measurement's noise. The pairs are O(N^2):
    computed as arrays, not pair by pair."""
    P = world.poses
    N = p.count
    s_r, s_b = p.sigma_range, p.sigma_bearing
    if p.cl_enabled and N > 1:
        dx = P[None, :, 0] - P[:, None, 0]  # [i, j]: robot j seen from robot i
        dy = P[None, :, 1] - P[:, None, 1]
        # math's hypot and atan2 (by map: no Python frame a pair), the loop's to the last
        # bit (numpy's hypot differs from math's in the last bit now and then)
        dist = np.array(list(map(math.hypot, dx.ravel().tolist(), dy.ravel().tolist())))
        dist = dist.reshape(N, N)
        seen = ~((dist > p.cl_range) | (dist < 1e-9))
        np.fill_diagonal(seen, False)
    else:
        dist = dx = dy = np.zeros((N, N))
        seen = np.zeros((N, N), dtype=bool)
    n_seen = seen.sum(axis=1)
    # the target: which robots measure it, and how many values each
    rows = P.tolist()
    t_dims = [0] * N
    t_range = [0.0] * N
    if world.target.size:
        tx, ty = float(world.target[0]), float(world.target[1])
        for i in range(N):
            t_range[i], _ = planar.range_bearing(rows[i], (tx, ty))
            if 1e-9 < t_range[i] <= p.target_range:
                sensor = p.sensors[i]
                meas._check_sensor(sensor)
                t_dims[i] = sensor.dim
    draws = 2 * n_seen + np.array(t_dims, dtype=np.int64)
    noise = rng.standard_normal(int(draws.sum()))
    start = np.cumsum(draws) - draws  # robot i's first draw
    ii, jj = np.nonzero(seen)  # row-major: robot by robot, j ascending
    rank = np.arange(ii.size) - (np.cumsum(n_seen) - n_seen)[ii]
    at = start[ii] + 2 * rank
    rng_m = dist[ii, jj] + s_r * noise[at]
    brg0 = np.array(list(map(math.atan2, dy[ii, jj].tolist(), dx[ii, jj].tolist())))
    brg = wrap_angle(brg0 - P[ii, 2] + s_b * noise[at + 1])
    ok = rng_m > 0.0  # a range sensor reports no negative range
    rel_all = np.column_stack([jj.astype(float), rng_m, brg])[ok]
    rels = np.split(rel_all, np.cumsum(np.bincount(ii[ok], minlength=N))[:-1])
    out = []
    noise_list = noise.tolist()
    for i in range(N):
        z_t = np.zeros(0)
        if t_dims[i]:
            sensor = p.sensors[i]
            k = int(start[i] + 2 * n_seen[i])
            z = []
            if sensor.sigma_d is not None:  # meas.measure, then sqrt(diag(R)) * noise
                z.append(t_range[i] + math.sqrt(sensor.sigma_d**2) * noise_list[k])
                k += 1
            if sensor.sigma_theta is not None:
                bearing = math.atan2(ty - rows[i][1], tx - rows[i][0])
                b = bearing + math.sqrt(sensor.sigma_theta**2) * noise_list[k]
                z.append(wrap_scalar(b))
            z_t = np.array(z)
        v, w, dt = world.odometry[i]
        out.append(
            Sensing(v=v, omega=w, dt=dt, rel=rels[i], target=z_t, landmarks=np.zeros((0, 3)))
        )
    return out


def target_in_range(p: SimParams, world: World) -> bool | None:
    """Whether some robot's target sensor reaches the target at step k (the rule of
    :func:`sense`: range within ``p.target_range``); None without a target.

    References
    ----------
    Chapter 3 (sensors of the target); docs/architecture.md "Processes of one session".
    """
    if not world.target.size:
        return None
    return in_range(world.poses, world.target, p.target_range)


def in_range(poses: npt.ArrayLike, target: npt.ArrayLike, sensing_range: float) -> bool:
    """Whether some robot of ``poses`` ((N, 3) or (N, 2), m) has the ``target`` (its first two
    entries a position, m) within ``sensing_range`` m: the rule of :func:`sense` (a robot on
    top of the target, closer than 1 nm, measures nothing)."""
    P = np.asarray(poses, dtype=float)
    P = P.reshape(P.shape[0], -1)
    t = np.asarray(target, dtype=float)
    d = np.hypot(P[:, 0] - t[0], P[:, 1] - t[1])
    return bool(np.any((d > 1e-9) & (d <= sensing_range)))


@dataclass(frozen=True)
class RangeWatch:
    """How long the target has been out of every robot's sensing range (the sim's record)."""

    run: int = 0  #: consecutive steps out of range up to the last one watched
    steps: int = 0  #: steps out of range in all
    first_step: int | None = None  #: the first step out of range (None: none yet)
    longest_run: int = 0  #: the longest run of consecutive steps out of range


def watch_range(
    p: SimParams, world: World, w: RangeWatch
) -> tuple[RangeWatch, tuple[int, str] | None]:
    """``w`` after step ``world.k``, and the log line to write then, if any: a WARNING when the
    target leaves every robot's sensing range (the first step of a run), an INFO when it is
    back. Pure: the caller logs (the sim process, ``activesense run --inprocess``)."""
    inside = target_in_range(p, world)
    k = world.k
    if inside is None or inside:
        if w.run:
            note = f"step {k}: the target is back in sensing range after {w.run} steps out of it"
            return RangeWatch(0, w.steps, w.first_step, w.longest_run), (logging.INFO, note)
        return w, None
    run = w.run + 1
    w2 = RangeWatch(
        run, w.steps + 1, k if w.first_step is None else w.first_step, max(w.longest_run, run)
    )
    if w.run:
        return w2, None
    d = float(np.min(np.hypot(*(world.poses[:, :2] - world.target[:2]).T)))
    note = (
        f"step {k}: target out of range: no robot within robots.sensing_range = "
        f"{p.target_range:g} m of the target (nearest {d:.1f} m); no target measurement"
    )
    return w2, (logging.WARNING, note)


def apply(
    p: SimParams, world: World, commands: dict[int, np.ndarray], rng: np.random.Generator
) -> World:
    """Move the truth from k to k+1 under the commands (a missing command: stay) with noise.

    True velocities = commanded + N(0, motion_noise^2); odometry = true + N(0, odo_cov).
    """
    n = p.ticks
    tick = p.dt / n
    poses = []
    odo = []
    sv, sw, mn = p.sigma_v, p.sigma_omega, p.motion_noise
    # robot by robot: the true speed's and turn rate's noise, then the odometry's (one draw,
    # in that order)
    noise = rng.standard_normal((p.count, 4, n))
    dts = np.full(n, tick)
    for i in range(p.count):
        pose = world.poses[i]
        goal = commands.get(i)
        v_c, w_c = planar.drive(pose, pose[:2] if goal is None else goal, p.v_max, p.dt, n)
        e = noise[i]
        v_t = v_c + mn * e[0]
        w_t = w_c + mn * e[1]
        poses.append(planar.unicycle_ticks(pose, v_t.tolist(), w_t.tolist(), tick))
        odo.append((v_t + sv * e[2], w_t + sw * e[3], dts.copy()))
    target = world.target
    if target.size:
        model = p.target
        if model is None:
            raise ValueError(f"a world target {target!r} with no target model (target is None)")
        target = model.Phi @ target
        if not model.static:
            target = target + model.Lq @ rng.standard_normal(4)
    return World(world.k + 1, np.array(poses), target, tuple(odo))


# -- a recorded run (MR.CLAM) in the simulator's place ---------------------------------------


def load_recording(dataset: str, count: int, dt: float, steps: int) -> Any:
    """The MR.CLAM dataset ``dataset`` of ``count`` robots on a step grid of ``dt`` (s),
    covering ``steps`` steps."""
    from activesense.datasets import align, load_mrclam

    data = load_mrclam(dataset, n_robots=count)
    return align(data, dt=dt, duration=(steps + 0.5) * dt)


def recording_of(scn: Scenario) -> Any:
    """:func:`load_recording` of the scenario's dataset."""
    return load_recording(scn.dataset, scn.robots.count, scn.dt, scn.steps)


def recorded_sensing(run: AlignedRun, k: int, n: int) -> list[Sensing]:
    """What each robot's hardware delivered over step k of a recorded run (odometry pieces,
    robot and landmark measurements); nothing at k = 0, where the filters start."""
    out: list[Sensing] = []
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


def recorded_world(run: AlignedRun, k: int) -> World:
    """Ground truth at step k (robots outside their ground-truth span left out: NaN rows)."""
    return World(k, run.truth[k], np.zeros(0))
