"""Exact change-of-basis tables for Bernstein-form real-root isolation.

The compiled root finders of the tracking and formation kernels (Descartes' rule of signs on
Bernstein coefficients with de Casteljau bisection) map a polynomial in ``x = 2 u - 1`` on
``[-1, 1]`` to its Bernstein coefficients on ``u in [0, 1]``; this is the one table both use.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np


def bernstein_of_powers(nmax: int) -> np.ndarray:
    """Bernstein coefficients of the powers of ``2 u - 1``, computed in exact arithmetic.

    Parameters
    ----------
    nmax : int
        Largest degree, >= 0.

    Returns
    -------
    (nmax + 1, nmax + 1, nmax + 1) ndarray
        ``out[n, i, j]``: coefficient ``i`` of ``(2 u - 1)^j`` in the degree-``n`` Bernstein
        basis on ``[0, 1]`` (zero for ``j > n``).
    """
    if int(nmax) != nmax or nmax < 0:
        raise ValueError(f"nmax must be a non-negative integer, got {nmax!r}")
    nmax = int(nmax)
    out = np.zeros((nmax + 1, nmax + 1, nmax + 1))
    for n in range(nmax + 1):
        for j in range(n + 1):
            # (2 u - 1)^j = sum_m C(j, m) 2^m (-1)^(j - m) u^m; u^m has Bernstein coefficients
            # C(i, m) / C(n, m), i >= m
            for i in range(n + 1):
                acc = Fraction(0)
                for m in range(min(i, j) + 1):
                    acc += Fraction(
                        math.comb(j, m) * 2**m * (-1) ** (j - m) * math.comb(i, m),
                        math.comb(n, m),
                    )
                out[n, i, j] = float(acc)
    return out
