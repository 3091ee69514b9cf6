"""A robot's own pose filter (step 2 of a step k): an EKF propagation per odometry tick, with
the transition accumulated since the last fusion update, then the fusion center's posterior.

References
----------
Dissertation (shared/seed/), Chapter 5 (distributed propagation).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from activesense.roles.params import RobotParams

try:  # the C loop (activesense/cl/_ownblock.c); optional: without it, the numba loop
    from activesense.cl import _ownblock
except ImportError:  # pragma: no cover - installed without a C compiler
    _ownblock = None  # type: ignore[assignment]


@dataclass(frozen=True, slots=True)  # slots: half the cost of a frozen __init__, cold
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
    """One EKF propagation per odometry tick (the odometry's own rate), Chapter 5.

    The ticks of a decoded :class:`~activesense.runtime.messages.Odometry` (finite float64
    arrays of one length, ``dt >= 0``: the decoder checked them) and this filter's own arrays
    go to the C loop (``activesense.cl._ownblock``: no numba dispatch, about a quarter of the
    numba call's cost in a woken process, docs/cpu.md), or where it is not built to the numba
    loop, as they are; anything else goes through
    :func:`activesense.cl.motion.propagate_robot_ticks`, which checks its inputs."""
    if _ownblock is not None:  # one C call; None: input it does not take
        got = _ownblock.propagate_ticks(filt.pose, filt.cov, filt.phi, v, omega, dt, p.odo_cov)
        if got is not None:
            return OwnFilter(*got)
    if _kernel_ready(v, omega, dt):
        run = _compiled_ticks()
    else:
        from activesense.cl import motion

        run = motion.propagate_robot_ticks
    return OwnFilter(*run(filt.pose, filt.cov, filt.phi, v, omega, dt, p.odo_cov))


@functools.cache
def _compiled_ticks() -> Any:
    """The compiled loop, imported on first use (numba) and kept: an import statement per call
    costs a Python frame of importlib's every step (docs/cpu.md)."""
    from activesense.cl import _kernel

    return _kernel.propagate_ticks


def _kernel_ready(*ticks: object) -> bool:
    """Are ``ticks`` 1-D contiguous float64 arrays of one length (what the compiled loop takes
    without a check or a copy)? Their values were checked where they came from."""
    n = None
    for a in ticks:
        if type(a) is not np.ndarray or a.dtype != _F64 or a.ndim != 1 or not a.flags.c_contiguous:
            return False
        if n is None:
            n = a.shape[0]
        elif a.shape[0] != n:
            return False
    return True


_F64 = np.dtype(np.float64)
_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


def reset(filt: OwnFilter, post_x: np.ndarray, post_P: np.ndarray, j: int) -> OwnFilter:
    """Take the fusion center's joint posterior of this robot (state index j); restart Phi."""
    return reset_own(filt, post_x[j], post_P[3 * j : 3 * j + 3, 3 * j : 3 * j + 3])


def reset_from_poses(ids: np.ndarray, x: np.ndarray, P: np.ndarray, i: int) -> OwnFilter | None:
    """:func:`reset_own` from robot ``i``'s row of a decoded
    :class:`~activesense.runtime.messages.RobotPoses` (``ids``, ``x``, ``P``) in one C call;
    None where that call does not take them (not built, no row of robot i, another layout):
    the caller then looks the row up itself (:func:`activesense.runtime.protocol.own_pose`)."""
    if _ownblock is None:
        return None
    got = _ownblock.own_reset(ids, x, P, i)
    return None if got is None else OwnFilter(*got)


def reset_own(filt: OwnFilter, x: np.ndarray, P: np.ndarray) -> OwnFilter:
    """Take the fusion center's posterior of this robot: its pose ``x`` (3,) and its marginal
    covariance ``P`` (3, 3), the joint posterior's block of it; restart Phi."""
    if _ownblock is not None:
        got = _ownblock.reset(x, P)  # None: input it does not take (dtype, layout, non-finite)
        if got is not None:
            return OwnFilter(*got)
    return OwnFilter(np.array(x, dtype=float), np.array(P, dtype=float), _EYE3.copy())
