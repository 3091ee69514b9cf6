"""Planar robots: exact unicycle motion, the drive of one step, frames, the team's layouts.

Pure functions on plain floats (called per robot per odometry tick by the simulator).

References
----------
Dissertation (shared/seed/), Chapter 2 (leader-follower formation, Eqs. 2.8-2.10),
Chapter 3 (the speed limit r = v_max dt of Eq. 3.33), Chapter 5 (unicycle robots).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from activesense.estimation.angles import wrap_angle, wrap_scalar


def unicycle(
    pose: npt.NDArray[np.float64], v: float, w: float, dt: float
) -> npt.NDArray[np.float64]:
    """Exact unicycle motion over dt at constant (v, w).

    x' = x + v/w (sin(th + w dt) - sin th), y' = y - v/w (cos(th + w dt) - cos th),
    th' = th + w dt (wrapped); the straight line x + v dt cos th, ... when |w| < 1e-12.

    Parameters
    ----------
    pose : (3,) array_like
        [x (m), y (m), heading (rad)].
    v, w : float
        Speed (m/s) and turn rate (rad/s).
    dt : float
        Duration, s.

    Returns
    -------
    (3,) ndarray
    """
    x, y, th = (float(c) for c in pose)
    x, y, th = _unicycle_step(x, y, th, v, w, dt)
    return np.array([x, y, th])


def unicycle_ticks(
    pose: npt.NDArray[np.float64], v: Sequence[float], w: Sequence[float], dt: float
) -> npt.NDArray[np.float64]:
    """:func:`unicycle` tick after tick, (v[j], w[j]) over ``dt`` each: the same values, bit
    for bit, without an array per tick (the sim moves every robot this way every step)."""
    x, y, th = (float(c) for c in pose)
    for vj, wj in zip(v, w, strict=True):
        x, y, th = _unicycle_step(x, y, th, vj, wj, dt)
    return np.array([x, y, th])


def _unicycle_step(
    x: float, y: float, th: float, v: float, w: float, dt: float
) -> tuple[float, float, float]:
    if abs(w) < 1e-12:
        return x + v * dt * math.cos(th), y + v * dt * math.sin(th), th
    th2 = th + w * dt
    return (
        x + v / w * (math.sin(th2) - math.sin(th)),
        y - v / w * (math.cos(th2) - math.cos(th)),
        wrap_scalar(th2),
    )


def drive(
    pose: npt.NDArray[np.float64],
    goal: npt.NDArray[np.float64],
    v_max: float,
    dt: float,
    ticks: int,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Commanded (v, omega) per odometry tick taking ``pose`` towards ``goal`` in one step.

    Turn in place on the first tick, then drive straight; the displacement is clipped to
    r = v_max dt (the speed limit of Eq. 3.33). With one tick per step the robot turns and
    drives on an arc of the same chord: w = 2 phi / dt, v = d phi / sin(phi) / dt.

    Parameters
    ----------
    pose : (3,) ndarray
    goal : (2,) array_like
        Where to be at the step's end, m.
    v_max : float
        Speed limit, m/s.
    dt : float
        Step period, s.
    ticks : int
        Odometry ticks per step.

    Returns
    -------
    v, omega : (ticks,) ndarray each
    """
    n = ticks
    tick = dt / n
    d = np.asarray(goal, dtype=float) - pose[:2]
    dist = math.hypot(d[0], d[1])
    r = v_max * dt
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


def range_bearing(
    pose_i: Sequence[float] | npt.NDArray[np.float64],
    xy_j: Sequence[float] | npt.NDArray[np.float64],
) -> tuple[float, float]:
    """Noise-free (range, bearing before wrapping) of point ``xy_j`` seen from ``pose_i``:
    ||p_j - p_i|| and atan2(dy, dx) - th_i (the caller adds noise, then wraps)."""
    xi, yi, thi = pose_i
    dx, dy = xy_j[0] - xi, xy_j[1] - yi
    return math.hypot(dx, dy), math.atan2(dy, dx) - thi


def to_global(
    pose: npt.NDArray[np.float64], p_local: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """A point given in the frame of ``pose`` in the global frame: p + R(th) p_local."""
    c, s_ = math.cos(pose[2]), math.sin(pose[2])
    return pose[:2] + np.array([c * p_local[0] - s_ * p_local[1], s_ * p_local[0] + c * p_local[1]])


def formation_slot(i: int, distance: float) -> np.ndarray:
    """Follower i's formation slot p0 in the leader's frame (robot 0 leads): behind the
    leader, alternating sides, one ``distance`` (m) further back every two followers."""
    d = distance
    row = (i + 1) // 2
    side = 1.0 if i % 2 else -1.0
    return np.array([-d * row * math.cos(0.6), side * d * math.sin(0.6) * (1 + 0.3 * (row - 1))])


def circle_pose(i: int, n: int, radius: float) -> np.ndarray:
    """Robot i of n on a circle of ``radius`` (m) about the origin, facing the centre."""
    a = 2.0 * math.pi * i / n
    return np.array([radius * math.cos(a), radius * math.sin(a), wrap_angle(a + math.pi)])


def circle_waypoint(
    i: int, n: int, radius: float, v_max: float, dt: float, k: int
) -> npt.NDArray[np.float64]:
    """Robot i's waypoint for step k+1 on its spawn circle, driven at half the speed limit."""
    w = 0.5 * v_max / radius
    a = 2.0 * math.pi * i / n + w * dt * (k + 1)
    return np.array([radius * math.cos(a), radius * math.sin(a)])
