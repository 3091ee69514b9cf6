"""Compiled sparse products of Algorithm 6 on the 2 x 3 block structure of the CL Jacobian.

The CL measurement matrix of Eq. (5.6) is a stack of row pairs; row pair ``p`` (rows ``2p``,
``2p+1``) is ``[0 .. A_p .. B_p .. 0]`` with the 2 x 3 block ``A_p`` at the columns
``3 a_p .. 3 a_p + 2`` of robot ``a_p`` and ``B_p`` at those of robot ``b_p`` (``Psi`` and
``Upsilon`` of Eqs. 5.4-5.5, whitened or not; a landmark measurement has ``B_p = 0``). The
blocks are held contiguously as ``W[p] = [A_p[0], B_p[0], A_p[1], B_p[1]]`` (12 floats), and
the two sparse products of one step of Algorithm 6 (Eqs. 5.48 and 5.51) become one pass over
the pairs (:func:`fused_step`): the pair's two entries of ``u = H g`` are formed in registers,
turned into those of ``v`` (zero above the pivot row, ``v_1`` on it) and scattered into
``H^T v`` at once, so the m-vector ``u`` is never stored and ``H`` is read once per step.
Relative and landmark measurements take the compact form of :func:`fused_step_rel` (6 floats
and one index per pair, 56 bytes, against about 230 bytes and two passes for the two CSR
products of the generic path: at N = 1000, about 10 ms per step instead of about 28 ms).

Dependency note (documented deviation, shared with ``tracking/_kernel.py`` and
``formation/_kernel.py``): ARCHITECTURE.md lets the numerical packages import only numpy, scipy
and the standard library. numba is pure computation (no I/O, no clocks, no messaging); its only
side effect is the on-disk cache of compiled machine code (``cache=True``, in ``__pycache__``
beside this file). All arithmetic is float64, no ``fastmath``: the results agree with the
generic CSR path to round-off (only the summation order differs).

References
----------
Dissertation (shared/seed), Chapter 5, Eqs. (5.4)-(5.6), (5.48), (5.51), Algorithm 6.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**_JIT)
def row_dot(a, b, W, g, k):
    """Row ``k`` of ``H`` times ``g``."""
    p = k // 2
    o = 6 * (k % 2)
    ia = 3 * a[p]
    ib = 3 * b[p]
    w = W[p]
    return (
        w[o] * g[ia]
        + w[o + 1] * g[ia + 1]
        + w[o + 2] * g[ia + 2]
        + w[o + 3] * g[ib]
        + w[o + 4] * g[ib + 1]
        + w[o + 5] * g[ib + 2]
    )


@njit(**_JIT)
def _scatter(W, p, ia, ib, v0, v1, y):
    w = W[p]
    y[ia] += w[0] * v0 + w[6] * v1
    y[ia + 1] += w[1] * v0 + w[7] * v1
    y[ia + 2] += w[2] * v0 + w[8] * v1
    y[ib] += w[3] * v0 + w[9] * v1
    y[ib + 1] += w[4] * v0 + w[10] * v1
    y[ib + 2] += w[5] * v0 + w[11] * v1


@njit(**_JIT)
def fused_step(a, b, W, g, k, vk, y):
    """``y = H^T v`` with ``v = [0 (rows < k); vk (row k); (H g) rows > k]``.

    ``y`` (n,) is overwritten. One pass over the pairs from the one holding row ``k``.
    """
    y[:] = 0.0
    P = a.shape[0]
    p0 = k // 2
    if p0 >= P:
        return
    ia = 3 * a[p0]
    ib = 3 * b[p0]
    if k % 2 == 0:
        w = W[p0]
        u1 = (
            w[6] * g[ia]
            + w[7] * g[ia + 1]
            + w[8] * g[ia + 2]
            + w[9] * g[ib]
            + w[10] * g[ib + 1]
            + w[11] * g[ib + 2]
        )
        _scatter(W, p0, ia, ib, vk, u1, y)
    else:
        _scatter(W, p0, ia, ib, 0.0, vk, y)
    for p in range(p0 + 1, P):
        ia = 3 * a[p]
        ib = 3 * b[p]
        ga0 = g[ia]
        ga1 = g[ia + 1]
        ga2 = g[ia + 2]
        gb0 = g[ib]
        gb1 = g[ib + 1]
        gb2 = g[ib + 2]
        w = W[p]
        u0 = w[0] * ga0 + w[1] * ga1 + w[2] * ga2 + w[3] * gb0 + w[4] * gb1 + w[5] * gb2
        u1 = w[6] * ga0 + w[7] * ga1 + w[8] * ga2 + w[9] * gb0 + w[10] * gb1 + w[11] * gb2
        y[ia] += w[0] * u0 + w[6] * u1
        y[ia + 1] += w[1] * u0 + w[7] * u1
        y[ia + 2] += w[2] * u0 + w[8] * u1
        y[ib] += w[3] * u0 + w[9] * u1
        y[ib + 1] += w[4] * u0 + w[10] * u1
        y[ib + 2] += w[5] * u0 + w[11] * u1


@njit(**_JIT)
def matvec(a, b, W, g, out):
    """``out = H g`` (out of shape (2P,), overwritten)."""
    for p in range(a.shape[0]):
        ia = 3 * a[p]
        ib = 3 * b[p]
        w = W[p]
        out[2 * p] = (
            w[0] * g[ia]
            + w[1] * g[ia + 1]
            + w[2] * g[ia + 2]
            + w[3] * g[ib]
            + w[4] * g[ib + 1]
            + w[5] * g[ib + 2]
        )
        out[2 * p + 1] = (
            w[6] * g[ia]
            + w[7] * g[ia + 1]
            + w[8] * g[ia + 2]
            + w[9] * g[ib]
            + w[10] * g[ib + 1]
            + w[11] * g[ib + 2]
        )


@njit(**_JIT)
def col_norms_sq(a, b, W, n):
    """Squared column norms of ``H``, shape (n,)."""
    c = np.zeros(n)
    for p in range(a.shape[0]):
        ia = 3 * a[p]
        ib = 3 * b[p]
        w = W[p]
        for t in range(3):
            if ia == ib:  # both blocks on the same columns: their sum is the entry
                e0 = w[t] + w[3 + t]
                e1 = w[6 + t] + w[9 + t]
                c[ia + t] += e0 * e0 + e1 * e1
            else:
                c[ia + t] += w[t] * w[t] + w[6 + t] * w[6 + t]
                c[ib + t] += w[3 + t] * w[3 + t] + w[9 + t] * w[9 + t]
    return c


@njit(**_JIT)
def _rel_pair(D, o, gax, gay, h, gbx, gby):
    u0 = D[o] * (gbx - gax) + D[o + 1] * (gby - gay) + D[o + 2] * h
    u1 = D[o + 3] * (gbx - gax) + D[o + 4] * (gby - gay) + D[o + 5] * h
    return u0, u1


@njit(**_JIT)
def _rel_scatter(D, o, ia, ib, v0, v1, y):
    tx = D[o] * v0 + D[o + 3] * v1
    ty = D[o + 1] * v0 + D[o + 4] * v1
    y[ib] += tx
    y[ib + 1] += ty
    y[ia] -= tx
    y[ia + 1] -= ty
    y[ia + 2] += D[o + 2] * v0 + D[o + 5] * v1


@njit(**_JIT)
def fused_step_rel(ha, hb, hD, ptr, obs, tb, tD, g, k, vk, y):
    """:func:`fused_step` for the relative form of the blocks, head/tail split.

    Relative form: row pair ``p`` is ``u_p = D_p (g_b - g_a)[:2] + c_p g_a[2]`` (the blocks of
    Eqs. 5.4-5.5, whitened or not: ``Upsilon = [-Psi[:, :2], 0]``; a landmark has ``b`` the
    dummy robot whose entries of ``g`` are 0), ``D``/``c`` stored as 6 floats
    ``[D00, D01, c0, D10, D11, c1]``; robot indices pre-multiplied by 3. The head (the first
    pairs, which hold every row a pivot can sit on) is read in row order with the rows
    above ``k`` masked; the tail, never masked, is sorted by observer (runs
    ``ptr[r]:ptr[r+1]`` of observer ``obs[r]``), so the observer's three entries of ``y``
    accumulate in registers. ``y`` (n + 3,) is overwritten.
    """
    y[:] = 0.0
    P = ha.shape[0]
    p0 = k // 2
    if p0 < P:
        ia = ha[p0]
        ib = hb[p0]
        o = 6 * p0
        if k % 2 == 0:
            u0, u1 = _rel_pair(hD, o, g[ia], g[ia + 1], g[ia + 2], g[ib], g[ib + 1])
            _rel_scatter(hD, o, ia, ib, vk, u1, y)
        else:
            _rel_scatter(hD, o, ia, ib, 0.0, vk, y)
    for p in range(p0 + 1, P):
        ia = ha[p]
        ib = hb[p]
        o = 6 * p
        u0, u1 = _rel_pair(hD, o, g[ia], g[ia + 1], g[ia + 2], g[ib], g[ib + 1])
        _rel_scatter(hD, o, ia, ib, u0, u1, y)
    for r in range(obs.shape[0]):
        ia = obs[r]
        gax = g[ia]
        gay = g[ia + 1]
        h = g[ia + 2]
        sx = 0.0
        sy = 0.0
        sh = 0.0
        for p in range(ptr[r], ptr[r + 1]):
            ib = tb[p]
            o = 6 * p
            d00 = tD[o]
            d01 = tD[o + 1]
            c0 = tD[o + 2]
            d10 = tD[o + 3]
            d11 = tD[o + 4]
            c1 = tD[o + 5]
            dx = g[ib] - gax
            dy = g[ib + 1] - gay
            u0 = d00 * dx + d01 * dy + c0 * h
            u1 = d10 * dx + d11 * dy + c1 * h
            tx = d00 * u0 + d10 * u1
            ty = d01 * u0 + d11 * u1
            y[ib] += tx
            y[ib + 1] += ty
            sx += tx
            sy += ty
            sh += c0 * u0 + c1 * u1
        y[ia] -= sx
        y[ia + 1] -= sy
        y[ia + 2] += sh


def warm_up():
    """Compile (or load from the cache) every kernel on a tiny problem."""
    a = np.zeros(1, dtype=np.int32)
    b = np.ones(1, dtype=np.int32)
    W = np.ones((1, 12))
    g = np.ones(6)
    y = np.zeros(6)
    row_dot(a, b, W, g, 0)
    fused_step(a, b, W, g, 0, 1.0, y)
    matvec(a, b, W, g, np.zeros(2))
    col_norms_sq(a, b, W, 6)
    i3 = np.zeros(1, dtype=np.int64)
    D = np.ones(6)
    y = np.zeros(9)
    g = np.ones(9)
    fused_step_rel(i3, i3 + 3, D, np.array([0, 1]), i3, i3 + 3, D, g, 0, 1.0, y)
