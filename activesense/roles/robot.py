"""A robot's own pose filter (step 2 of a step k): an EKF propagation per odometry tick, with
the transition accumulated since the last fusion update, then the fusion center's posterior.

References
----------
Dissertation (shared/seed/), Chapter 5 (distributed propagation).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from activesense.roles.params import RobotParams


@dataclass(frozen=True)
class OwnFilter:
    """Robot i's own block: pose, covariance, transition accumulated since the last update."""

    pose: np.ndarray
    cov: np.ndarray
    phi: np.ndarray = field(default_factory=lambda: np.eye(3))


def init(p: RobotParams, i: int) -> OwnFilter:
    """Robot i's prior at k = 0: its nominal spawn pose."""
    return OwnFilter(p.spawn[i].copy(), p.P0.copy(), np.eye(3))


def propagate(
    p: RobotParams, filt: OwnFilter, v: npt.ArrayLike, omega: npt.ArrayLike, dt: npt.ArrayLike
) -> OwnFilter:
    """One EKF propagation per odometry tick (the odometry's own rate), Chapter 5."""
    from activesense.cl.motion import propagate_robot_ticks

    return OwnFilter(*propagate_robot_ticks(filt.pose, filt.cov, filt.phi, v, omega, dt, p.odo_cov))


def reset(filt: OwnFilter, post_x: np.ndarray, post_P: np.ndarray, j: int) -> OwnFilter:
    """Take the fusion center's posterior of this robot (state index j); restart Phi."""
    return OwnFilter(
        post_x[j].copy(), post_P[3 * j : 3 * j + 3, 3 * j : 3 * j + 3].copy(), np.eye(3)
    )
