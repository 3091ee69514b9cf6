"""Polynomial helpers shared by the compiled kernels of tracking and formation (numba).

One copy of Horner's rule and of the safeguarded Newton-bisection that refines a bracketed
simple root: both kernels isolate the real roots of a stationarity polynomial by Descartes'
rule on Bernstein coefficients (``tracking/_kernel.py``, Chapter 3, Lemma 13;
``formation/_kernel.py``, Chapter 2, Section 2.4) and refine each isolated root with
:func:`refine`. A kernel importing this module lists it in its :func:`activesense._jit.kernel`
dependencies, so that an edit here recompiles it instead of loading a stale cache.
"""

from __future__ import annotations

from activesense._jit import kernel


@kernel()
def horner(p, n, x):
    """p(x) and p'(x) of the polynomial p[0] + p[1] x + ... + p[n] x^n (ascending)."""
    f = p[n]
    df = 0.0
    for j in range(n - 1, -1, -1):
        df = df * x + f
        f = f * x + p[j]
    return f, df


@kernel()
def refine(p, n, lo, hi, flo, x, tol, final_step):
    """The one simple root of p (ascending, degree n) in (lo, hi), starting from x.

    Newton's method safeguarded by bisection (rtsafe): a Newton step that leaves the
    bracket, or does not halve the step before it, is replaced by a bisection; each evaluated
    sign shrinks the bracket.

    Parameters
    ----------
    p : (>= n + 1,) float64 array
    n : int
    lo, hi : float
        The bracket.
    flo : float
        A value of the sign of p just right of lo.
    x : float
        Start (the bracket's middle if outside it).
    tol : float
        Bracket width, or Newton step, at which to stop.
    final_step : bool
        When the Newton step falls below ``tol``: True returns the point after that step
        (if inside the bracket; the tracking kernel), False the point before it (the
        formation kernel). Both kernels were tested against their references so; the flag
        keeps their results bit for bit.

    Returns
    -------
    float
    """
    up = flo > 0.0
    if not (lo < x < hi):
        x = 0.5 * (lo + hi)
    dxold = hi - lo
    dx = dxold
    for _ in range(100):
        f, df = horner(p, n, x)
        if f == 0.0:
            return x
        if (f > 0.0) == up:
            lo = x
        else:
            hi = x
        if hi - lo <= tol:
            return 0.5 * (lo + hi)
        xn = lo - 1.0
        if df != 0.0:
            step = f / df
            xn = x - step
            if abs(step) <= tol:
                return xn if final_step and lo <= xn <= hi else x
        if not (lo < xn < hi) or abs(2.0 * f) > abs(dxold * df):
            xn = 0.5 * (lo + hi)
        dxold = dx
        dx = xn - x
        x = xn
        if abs(dx) <= tol:
            return x
    return x  # pragma: no cover - 100 halvings exhaust any float interval
