"""Angle handling shared by every filter."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt


def wrap_angle(a: npt.ArrayLike) -> npt.NDArray[np.float64] | float:
    """Wrap angles to (-pi, pi].

    Parameters
    ----------
    a : float or ndarray
        Angles in radians.

    Returns
    -------
    float or ndarray
        The same angles in (-pi, pi]; a new array (the input is untouched).
    """
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    # mod maps +pi to -pi: the interval is half-open on the other side, so flip it.
    w = np.where(w <= -np.pi, w + 2.0 * np.pi, w)
    return w if np.ndim(w) else float(w)


def wrap_scalar(a: float) -> float:
    """:func:`wrap_angle` of one float, without numpy: Python's float ``%`` is numpy's ``mod``
    (the result takes the divisor's sign), so the value is the same, bit for bit."""
    w = (a + math.pi) % _TWO_PI - math.pi
    return w + _TWO_PI if w <= -math.pi else w


_TWO_PI = 2.0 * math.pi
