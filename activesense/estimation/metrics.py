"""What a session's summary and its plots measure: position errors, RMSE, the n-sigma ellipse
of a planar Gaussian, a point in a robot's frame.

Pure functions on plain floats and small arrays (the recorder draws an ellipse per estimate per
step: the 2 x 2 forms are closed, with no per-call numpy set-up on the usual path).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import cast

import numpy as np
import numpy.typing as npt

_UNIT = np.linspace(0.0, 2 * np.pi, 36, endpoint=False)
_COS, _SIN = np.cos(_UNIT), np.sin(_UNIT)


def rmse(errors: npt.ArrayLike) -> float:
    """Root mean square of ``errors`` (NaN when there are none): sqrt(mean(e^2))."""
    e = np.asarray(errors, dtype=float)
    return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")


def position_error(estimate: npt.ArrayLike, truth: npt.ArrayLike) -> float:
    """Euclidean distance of the first two components, ||estimate[:2] - truth[:2]|| (m)."""
    estimate, truth = cast(Sequence[float], estimate), cast(Sequence[float], truth)
    return math.hypot(float(estimate[0]) - float(truth[0]), float(estimate[1]) - float(truth[1]))


def to_local(pose: Sequence[float], p_global: Sequence[float]) -> npt.NDArray[np.float64]:
    """A global point in the frame of ``pose`` = (x, y, th): R(th)^T (p - [x, y]), the inverse
    of :func:`activesense.estimation.planar.to_global`."""
    c, s_ = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = float(p_global[0]) - float(pose[0]), float(p_global[1]) - float(pose[1])
    return np.array([c * dx + s_ * dy, -s_ * dx + c * dy])


def ellipse_xy(
    mean: Sequence[float] | npt.NDArray[np.float64],
    cov: Sequence[Sequence[float]] | npt.NDArray[np.float64],
    nsigma: float = 3.0,
    n: int = 36,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """x and y of n points of the ``nsigma`` ellipse of a 2-D Gaussian, the points p with
    (p - mean)^T cov^-1 (p - mean) = nsigma^2: mean + nsigma L u, u on the unit circle,
    L L^T = cov (the closed-form 2 x 2 Cholesky factor: any square root of cov maps the unit
    circle onto the same ellipse; eigenvalues for a singular cov, whose ellipse is a segment).

    Parameters
    ----------
    mean : (2,) array_like
        Centre, m.
    cov : (2, 2) array_like
        Covariance, m^2 (symmetrized).
    nsigma : float
        Scale: 3 draws the 3-sigma ellipse.
    n : int
        Number of points (equally spaced in the angle of u).
    """
    a, b, c = float(cov[0][0]), 0.5 * (float(cov[0][1]) + float(cov[1][0])), float(cov[1][1])
    if n == 36:
        cs, sn = _COS, _SIN
    else:
        t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        cs, sn = np.cos(t), np.sin(t)
    if a > 0.0 and c - b * b / a > 0.0:
        l11 = math.sqrt(a)
        l21 = b / l11
        l22 = math.sqrt(c - l21 * l21)
        dx, dy = l11 * cs, l21 * cs + l22 * sn
    else:
        w, V = np.linalg.eigh(np.array([[a, b], [b, c]]))
        w = np.sqrt(np.clip(w, 0.0, None))
        dx = V[0, 0] * w[0] * cs + V[0, 1] * w[1] * sn
        dy = V[1, 0] * w[0] * cs + V[1, 1] * w[1] * sn
    return float(mean[0]) + nsigma * dx, float(mean[1]) + nsigma * dy
