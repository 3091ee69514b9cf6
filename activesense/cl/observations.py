"""The CL update's inputs from the robots' raw measurements of one step.

Each robot reports rows ``[id, range, bearing]`` (another robot, or a landmark of the map);
these functions stack them, in robot order, into :class:`~activesense.cl.RelativeObservations`
/ :class:`~activesense.cl.LandmarkObservations` with their noise.

References
----------
Dissertation (shared/seed/), Chapter 5, Section 5.3 (relative range and bearing).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from activesense.cl.update import LandmarkObservations, RelativeObservations

#: a robot-to-robot measurement whose predicted range is under this many sigma_range is left
#: out (see :func:`relative_observations`)
SHORT_RANGE_SIGMAS = 3.0


def _noise(sigma_range: float, sigma_bearing: float, n: int) -> np.ndarray:
    for name, v in (("sigma_range", sigma_range), ("sigma_bearing", sigma_bearing)):
        if not (v > 0.0 and np.isfinite(v)):
            raise ValueError(f"{name} must be positive and finite, got {v!r}")
    R = np.diag([sigma_range**2, sigma_bearing**2])
    return np.broadcast_to(R, (n, 2, 2))


def _stack(
    per_robot: Sequence[npt.NDArray[np.float64]], name: str
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]] | None:
    """Robot i's rows ``[index, range, bearing]`` for every i, stacked in robot order, with
    the robot each row is of; None when there are none. One concatenation, not a Python loop
    over the rows (at 20 robots that see each other, 380 rows a step)."""
    blocks = []
    for i, b in enumerate(per_robot):
        a = np.asarray(b, dtype=float)
        if a.size == 0:
            a = a.reshape(0, 3)
        elif a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"{name}[{i}]: rows [index, range, bearing] expected, got {a.shape}")
        elif not np.isfinite(a[:, 0]).all():
            raise ValueError(f"{name}[{i}]: an index is not finite: {a[:, 0].tolist()}")
        blocks.append(a)
    counts = [len(b) for b in blocks]
    if not sum(counts):
        return None
    owner = np.repeat(np.arange(len(blocks), dtype=np.int64), counts)
    return owner, np.concatenate(blocks)


def relative_observations(
    rels: Sequence[npt.NDArray[np.float64]],
    sigma_range: float,
    sigma_bearing: float,
    x: npt.NDArray[np.float64] | None = None,
) -> tuple[RelativeObservations | None, int]:
    """The robot-to-robot measurements of one step with their noise, and how many were left out.

    With the prior poses ``x``, a measurement whose predicted range is under
    3 sigma_range is left out: two robots that close (a few centimetres apart, against
    position errors of centimetres) give a bearing whose first-order linearization claims far
    more than it knows, and a range the sensor truncates (it reports no negative range), so
    no Gaussian model of either holds; with them the CL EKF diverged (NEES in the thousands).
    The rule looks at the prior, not at the measured value, so it selects no noise.

    Parameters
    ----------
    rels : sequence of (r_i, 3) ndarray
        Robot i's measurements ``[j, range (m), bearing (rad)]`` of robots j.
    sigma_range, sigma_bearing : float
        Measurement noise std, m and rad.
    x : (N, 3) ndarray, optional
        Prior poses (None: no short-range rule).

    Returns
    -------
    obs : RelativeObservations or None
        None when no measurement is left.
    skipped : int
        Measurements left out by the short-range rule.
    """
    stacked = _stack(rels, "rels")
    if stacked is None:
        return None, 0
    owner, rows = stacked
    pairs = np.column_stack([owner, rows[:, 0].astype(np.int64)])
    z = np.ascontiguousarray(rows[:, 1:])
    skipped = 0
    if x is not None:
        delta = x[pairs[:, 1], :2] - x[pairs[:, 0], :2]
        keep = np.hypot(delta[:, 0], delta[:, 1]) >= SHORT_RANGE_SIGMAS * sigma_range
        skipped = int((~keep).sum())
        if not keep.any():
            return None, skipped
        pairs, z = pairs[keep], z[keep]
    return RelativeObservations(pairs, z, _noise(sigma_range, sigma_bearing, len(z))), skipped


def landmark_observations(
    lms: Sequence[npt.NDArray[np.float64]], sigma_range: float, sigma_bearing: float
) -> LandmarkObservations | None:
    """The landmark measurements of one step with their noise.

    Parameters
    ----------
    lms : sequence of (l_i, 3) ndarray
        Robot i's measurements ``[landmark index, range (m), bearing (rad)]``.
    sigma_range, sigma_bearing : float
        Measurement noise std, m and rad.

    Returns
    -------
    LandmarkObservations or None
        None when there is no measurement.
    """
    stacked = _stack(lms, "lms")
    if stacked is None:
        return None
    owner, rows = stacked
    z = np.ascontiguousarray(rows[:, 1:])
    return LandmarkObservations(
        owner,
        rows[:, 0].astype(np.int64),
        z,
        _noise(sigma_range, sigma_bearing, len(z)),
    )
