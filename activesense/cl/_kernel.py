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

Above the per-step kernels, the whole loop of Algorithm 6 is compiled as one function
(:func:`mhqr`; ``activesense.cl.qr._mhqr`` drives the same steps from Python and is its
reference), and so is the measurement side of the QR-compressed update (:func:`cl_whiten`:
blocks, residuals, NIS, gate, whitening), so that ``cl_update(method="qr-modified")`` at the
team sizes of the runtime (N = 3..20) is a handful of calls instead of a few hundred.

Dependency note (shared with ``tracking/_kernel.py`` and ``formation/_kernel.py``): the
dependency rule of docs/architecture.md lets the numerical packages import numpy, scipy, the
standard library and, for their compiled kernels only, numba. numba is pure computation (no
I/O, no clocks, no messaging); its only side effect is the on-disk cache of compiled machine
code (``cache=True``, in ``__pycache__`` beside this file; :func:`activesense._jit.kernel` keys
it on ``estimation/angles.py`` too, whose ``wrap_scalar`` is compiled in). All arithmetic is
float64, no ``fastmath``: the results agree with the generic CSR path to round-off (only the
summation order differs).

References
----------
Dissertation (shared/seed), Chapter 5, Eqs. (5.4)-(5.6), (5.48), (5.51), Algorithm 6.
"""

from __future__ import annotations

import numpy as np

from activesense._jit import kernel
from activesense.estimation import angles

# compiled in: angles.wrap_scalar (see activesense._jit)
_jit = kernel(angles)


@_jit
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


@_jit
def _scatter(W, p, ia, ib, v0, v1, y):
    w = W[p]
    y[ia] += w[0] * v0 + w[6] * v1
    y[ia + 1] += w[1] * v0 + w[7] * v1
    y[ia + 2] += w[2] * v0 + w[8] * v1
    y[ib] += w[3] * v0 + w[9] * v1
    y[ib + 1] += w[4] * v0 + w[10] * v1
    y[ib + 2] += w[5] * v0 + w[11] * v1


@_jit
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


@_jit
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


@_jit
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


@_jit
def _rel_pair(D, o, gax, gay, h, gbx, gby):
    u0 = D[o] * (gbx - gax) + D[o + 1] * (gby - gay) + D[o + 2] * h
    u1 = D[o + 3] * (gbx - gax) + D[o + 4] * (gby - gay) + D[o + 5] * h
    return u0, u1


@_jit
def _rel_scatter(D, o, ia, ib, v0, v1, y):
    tx = D[o] * v0 + D[o + 3] * v1
    ty = D[o + 1] * v0 + D[o + 4] * v1
    y[ib] += tx
    y[ib + 1] += ty
    y[ia] -= tx
    y[ia + 1] -= ty
    y[ia + 2] += D[o + 2] * v0 + D[o + 5] * v1


@_jit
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


_EPS = np.finfo(np.float64).eps
_RECOMPUTE = np.sqrt(_EPS)  # xLAQP2's tol3z, as in activesense.cl.qr


@_jit
def relative_form(a, b, W, n):
    """The arrays of :func:`fused_step_rel` built from the blocks, or ``ok = False``.

    Compiled form of ``activesense.cl.qr._BlockKernels._relative_form``: applies when every
    pair is a relative measurement (``B = [-A[:, :2], 0]`` exactly) or a landmark one
    (``B = 0``, observed robot replaced by the dummy robot ``n / 3``). Head: the first
    ``min(P, (n - 1) // 2 + 1)`` pairs in row order; tail: the rest, stably sorted by observer
    (a counting sort), in runs ``ptr[r]:ptr[r + 1]`` of observer ``obs[r]``.

    Returns ``(ok, ha, hb, hD, ptr, obs, tb, tD)``.
    """
    P = a.shape[0]
    landmark = np.empty(P, dtype=np.bool_)  # B = 0 (and not also a relative one)
    for p in range(P):
        w = W[p]
        lm = w[3] == 0.0 and w[4] == 0.0 and w[5] == 0.0
        lm = lm and w[9] == 0.0 and w[10] == 0.0 and w[11] == 0.0
        rel = w[5] == 0.0 and w[11] == 0.0 and w[3] == -w[0] and w[4] == -w[1]
        rel = rel and w[9] == -w[6] and w[10] == -w[7]
        if not (lm or rel):
            e = np.zeros(0, dtype=np.int64)
            return False, e, e, np.zeros(0), np.zeros(1, dtype=np.int64), e, e, np.zeros(0)
        landmark[p] = lm and not rel
    a3 = np.empty(P, dtype=np.int64)
    b3 = np.empty(P, dtype=np.int64)
    D = np.empty(6 * P)
    for p in range(P):
        w = W[p]
        a3[p] = 3 * a[p]
        b3[p] = n if landmark[p] else 3 * b[p]
        o = 6 * p
        D[o] = -w[0]
        D[o + 1] = -w[1]
        D[o + 2] = w[2]
        D[o + 3] = -w[6]
        D[o + 4] = -w[7]
        D[o + 5] = w[8]
    ph = min(P, (n - 1) // 2 + 1)
    nr = n // 3
    count = np.zeros(nr + 1, dtype=np.int64)
    for p in range(ph, P):
        count[a3[p] // 3 + 1] += 1
    runs = 0
    for r in range(nr):
        if count[r + 1]:
            runs += 1
        count[r + 1] += count[r]
    obs = np.empty(runs, dtype=np.int64)
    ptr = np.empty(runs + 1, dtype=np.int64)
    q = 0
    for r in range(nr):
        if count[r + 1] > count[r]:
            obs[q] = 3 * r
            ptr[q] = count[r]
            q += 1
    ptr[runs] = P - ph
    nt = P - ph
    tb = np.empty(nt, dtype=np.int64)
    tD = np.empty(6 * nt)
    for p in range(ph, P):
        r = a3[p] // 3
        d = count[r]
        count[r] += 1
        tb[d] = b3[p]
        for i in range(6):
            tD[6 * d + i] = D[6 * p + i]
    return True, a3[:ph].copy(), b3[:ph].copy(), D[: 6 * ph].copy(), ptr, obs, tb, tD


@_jit
def _top_dense(a, b, W, n, top):
    """Rows ``0 .. top - 1`` of ``H``, dense (``top`` x ``n``), duplicate columns summed."""
    out = np.zeros((top, n))
    for r in range(top):
        p = r // 2
        o = 6 * (r % 2)
        ia = 3 * a[p]
        ib = 3 * b[p]
        w = W[p]
        for t in range(3):
            out[r, ia + t] += w[o + t]
            out[r, ib + t] += w[o + 3 + t]
    return out


@_jit
def _tail_sq(a, b, W, g, k):
    """``||(H g)[k + 1:]||^2`` without forming ``H g``."""
    s = 0.0
    for p in range((k + 1) // 2, a.shape[0]):
        ia = 3 * a[p]
        ib = 3 * b[p]
        w = W[p]
        for q in range(2):
            if 2 * p + q <= k:
                continue
            o = 6 * q
            u = (
                w[o] * g[ia]
                + w[o + 1] * g[ia + 1]
                + w[o + 2] * g[ia + 2]
                + w[o + 3] * g[ib]
                + w[o + 4] * g[ib + 1]
                + w[o + 5] * g[ib + 2]
            )
            s += u * u
    return s


@_jit
def _flush(G, Gp, Dp, t, rows, lo):
    """Apply the pending rank-one updates: ``G[:rows, lo:] -= Gp[:t, :rows]^T Dp[:t, lo:]``.

    The product is one BLAS ``dgemm`` (as in the Python loop): a rank-``t`` update written
    as loops runs 4-8 times slower at N = 1000 (about 55 ms against 7 ms per flush).
    """
    if rows == 0 or lo >= G.shape[1]:
        return
    A = np.ascontiguousarray(Gp[:t, :rows].T)
    B = np.ascontiguousarray(Dp[:t, lo:])
    C = np.dot(A, B)
    n = G.shape[1]
    for i in range(rows):
        for j in range(lo, n):
            G[i, j] -= C[i, j - lo]


@_jit
def _gamma_t_x(G, X0, X1, b0, b1, k):
    """``[b0, b1][k + 1:] = G[:k, k + 1:]^T [X0, X1][:k]``, four rows of ``G`` per pass (the
    accumulators are read and written once per four rows: faster than BLAS dgemm here)."""
    n = G.shape[1]
    for j in range(k + 1, n):
        b0[j] = 0.0
        b1[j] = 0.0
    i = 0
    while i + 3 < k:
        p0, p1, p2, p3 = X0[i], X0[i + 1], X0[i + 2], X0[i + 3]
        q0, q1, q2, q3 = X1[i], X1[i + 1], X1[i + 2], X1[i + 3]
        for j in range(k + 1, n):
            g0 = G[i, j]
            g1 = G[i + 1, j]
            g2 = G[i + 2, j]
            g3 = G[i + 3, j]
            b0[j] += (g0 * p0 + g1 * p1) + (g2 * p2 + g3 * p3)
            b1[j] += (g0 * q0 + g1 * q1) + (g2 * q2 + g3 * q3)
        i += 4
    while i < k:
        x0 = X0[i]
        x1 = X1[i]
        for j in range(k + 1, n):
            b0[j] += G[i, j] * x0
            b1[j] += G[i, j] * x1
        i += 1


@_jit
def mhqr(a, b, W, n, tol, block):
    """Algorithm 6 on the 2 x 3 blocks, the whole loop compiled.

    The same steps, in the same order, as ``activesense.cl.qr._mhqr`` with the block kernels
    (its reference): Businger-Golub pivoting on the downdated norms (Line 7), ``u_1`` and
    the fused pass ``H^T v`` (Eqs. 5.48, 5.51), ``delta`` and the row ``s`` of ``R`` (Eqs.
    5.51-5.52) with the rank-one updates of ``Gamma`` (Eq. 5.56) queued ``block`` at a time,
    the norm downdate (Lines 13-15) and xLAQP2's recomputation. Only the summation order of
    the dense products differs (loops instead of BLAS).

    Parameters
    ----------
    a, b : (P,) int32 ndarray
        Robots of the blocks (:class:`~activesense.cl.qr.PairBlocks`), ``2 P >= n``.
    W : (P, 12) ndarray
        The blocks, ``[A[0], B[0], A[1], B[1]]`` per pair.
    n : int
        Columns of ``H`` (a multiple of 3).
    tol : float
        Column-norm threshold; negative: the default ``max(m, n) eps max(1, max_j ||h_j||)``.
    block : int
        Pending rank-one updates of ``Gamma`` applied together (>= 1).

    Returns
    -------
    RPt : (n, n) ndarray
        ``R Pi^T``: the rows of ``R`` with the columns in ``H``'s order (``R =
        RPt[:rank][:, perm]``, ``H[:, perm] = Q R``), rows ``rank..`` zero; the update of
        Eq. (5.14) uses it as it is.
    perm : (n,) int64 ndarray
    rank, recomputed : int
    tol : float
        The threshold used.
    """
    m = 2 * a.shape[0]
    c = col_norms_sq(a, b, W, n)
    ok, ha, hb, hD, ptr, obs, tb, tD = relative_form(a, b, W, n)
    if tol < 0.0:
        cmax = 0.0
        for j in range(n):
            cmax = max(cmax, c[j])
        tol = max(m, n) * _EPS * max(np.sqrt(cmax), 1.0)
    tol2 = tol * tol
    c_exact = c.copy()
    top = min(m, n)
    Htop = _top_dense(a, b, W, n, top)
    perm = np.arange(n)
    G = np.zeros((n, n))
    Gp = np.zeros((block, n))
    Dp = np.zeros((block, n))
    t = 0
    lo = n
    Rfull = np.zeros((n, n))
    g = np.zeros(n + 3)  # the last 3: the dummy robot of the landmark rows, always 0
    y = np.zeros(n + 3)
    yp = np.zeros(n)
    gamma = np.zeros(n)
    X0 = np.zeros(n)
    X1 = np.zeros(n)
    b0 = np.zeros(n)
    b1 = np.zeros(n)
    recomputed = 0
    rank = 0
    for k in range(n):
        p = k
        best = c[k]
        for j in range(k + 1, n):
            if c[j] > best:
                best = c[j]
                p = j
        if not np.sqrt(max(c[p], 0.0)) > tol:
            break
        if p != k:  # Line 7
            perm[k], perm[p] = perm[p], perm[k]
            c[k], c[p] = c[p], c[k]
            c_exact[k], c_exact[p] = c_exact[p], c_exact[k]
            for i in range(k):
                G[i, k], G[i, p] = G[i, p], G[i, k]
            for tt in range(t):
                Dp[tt, k], Dp[tt, p] = Dp[tt, p], Dp[tt, k]
            lo = min(lo, k)
        for i in range(k):
            gamma[i] = G[i, k]
        for tt in range(t):
            d = Dp[tt, k]
            if d != 0.0:
                for i in range(k):
                    gamma[i] -= Gp[tt, i] * d
        # Line 8, Eq. (5.48): g = [gamma; 1] in H's column order; u_1 = row k of H g.
        for i in range(k):
            g[perm[i]] = gamma[i]
        g[perm[k]] = 1.0
        u1 = row_dot(a, b, W, g, k)
        # Line 9, Eqs. (5.24), (5.26)
        cstar = c[k]
        norm = np.sqrt(cstar)
        r = -norm if u1 >= 0.0 else norm
        beta = 1.0 / (cstar + abs(u1) * norm)
        v1 = u1 - r
        Rfull[k, perm[k]] = r
        rank = k + 1
        if k + 1 == n:
            break
        # Line 10, Eq. (5.51): one fused pass, y = H^T v.
        if ok:
            fused_step_rel(ha, hb, hD, ptr, obs, tb, tD, g, k, v1, y)
        else:
            fused_step(a, b, W, g, k, v1, y)
        for i in range(k + 1):
            g[perm[i]] = 0.0
        for j in range(n):
            yp[j] = beta * y[perm[j]]
        if k:
            # Eqs. (5.51)-(5.52): Gamma_bar^T [delta_1, rho_1 - v1 delta_1], pending applied.
            for i in range(k):
                X0[i] = yp[i]
                X1[i] = Htop[k, perm[i]] - v1 * yp[i]
            _gamma_t_x(G, X0, X1, b0, b1, k)
            for tt in range(t):
                z0 = 0.0
                z1 = 0.0
                for i in range(k):
                    z0 += Gp[tt, i] * X0[i]
                    z1 += Gp[tt, i] * X1[i]
                for j in range(k + 1, n):
                    b0[j] -= Dp[tt, j] * z0
                    b1[j] -= Dp[tt, j] * z1
            # Line 12, Eq. (5.56): the rank-one modification gamma delta^T, queued.
            for i in range(k):
                Gp[t, i] = gamma[i]
            for i in range(k, n):
                Gp[t, i] = 0.0
            for j in range(k + 1):
                Dp[t, j] = 0.0
            for j in range(k + 1, n):
                delta = yp[j] + b0[j]
                s = Htop[k, perm[j]] - v1 * yp[j] + b1[j]
                Dp[t, j] = delta
                G[k, j] = -delta  # Eq. (5.56): last row of Gamma^(l)
                Rfull[k, perm[j]] = s  # Line 11
                c[j] -= s * s  # Lines 13-15
            t += 1
            lo = min(lo, k + 1)
        else:
            for j in range(k + 1, n):
                s = Htop[k, perm[j]] - v1 * yp[j]
                G[k, j] = -yp[j]
                Rfull[k, perm[j]] = s
                c[j] -= s * s
        if t == block:
            _flush(G, Gp, Dp, t, k, lo)
            t = 0
            lo = n
        # xLAQP2: recompute norms that lost accuracy to downdating (see activesense.cl.qr).
        for j in range(k + 1, n):
            if c[j] <= _RECOMPUTE * c_exact[j] and c_exact[j] > tol2:
                if t:
                    _flush(G, Gp, Dp, t, k, lo)
                    t = 0
                    lo = n
                for i in range(k + 1):
                    g[perm[i]] = G[i, j]
                g[perm[j]] = 1.0
                c[j] = _tail_sq(a, b, W, g, k)
                c_exact[j] = c[j]
                for i in range(k + 1):
                    g[perm[i]] = 0.0
                g[perm[j]] = 0.0
                recomputed += 1
    return Rfull, perm, rank, recomputed, tol


# activesense.estimation.angles.wrap_scalar compiled (numba's float % is Python's: the same
# value, bit for bit)
_wrap = _jit(angles.wrap_scalar)


@_jit
def cl_whiten(x, P, obs, tgt, n_rel, lm_pos, z, Rn, thr):
    """The measurement side of the QR-compressed CL update, one pass over the measurements.

    Per measurement ``k`` (relative ones ``k < n_rel``: robot ``obs[k]`` sees robot
    ``tgt[k]``; landmark ones: robot ``obs[k]`` sees the point ``lm_pos[k - n_rel]``): the
    blocks ``Psi``, ``Upsilon`` of Eqs. (5.4)-(5.5) at the prior (``Upsilon = 0`` for a
    landmark), the residual ``z - h`` with the bearing wrapped (Eq. 5.2), the NIS
    ``r^T (H_k P H_k^T + C_k)^{-1} r`` against the prior and the gate ``nis <= thr``; for an
    accepted one the whitening by ``L_k^{-1}``, ``C_k = L_k L_k^T`` (Cholesky), with the
    relative identity ``Psi_w[:, :2] = -Upsilon_w[:, :2]`` kept exact. The same quantities as
    the numpy path of ``activesense.cl.update.cl_update`` (its reference in the tests).

    Returns
    -------
    ok : bool
        False if a measurement joins two coincident positions (nothing else is valid then).
    nis : (M,) ndarray
    accepted : (M,) bool ndarray
    a, b : (Pp,) int32 ndarray; W : (Pp, 12) ndarray
        The accepted whitened blocks as :class:`~activesense.cl.qr.PairBlocks` arrays
        (landmark rows: ``b = a``, ``B = 0``), zero pairs appended up to ``2 Pp >= n`` rows.
    rw : (2 K,) ndarray
        The accepted whitened residuals.
    Htr : (n,) ndarray
        ``H_w^T r_w`` (Eq. 5.15).
    """
    n = x.shape[0]
    M = obs.shape[0]
    nis = np.zeros(M)
    acc = np.zeros(M, dtype=np.bool_)
    blk = np.zeros((M, 12))
    res = np.zeros((M, 2))
    ok = True
    K = 0
    for k in range(M):
        ia = 3 * obs[k]
        rel = k < n_rel
        if rel:
            ib = 3 * tgt[k]
            tx = x[ib]
            ty = x[ib + 1]
        else:
            ib = ia
            tx = lm_pos[k - n_rel, 0]
            ty = lm_pos[k - n_rel, 1]
        dx = tx - x[ia]
        dy = ty - x[ia + 1]
        r2 = dx * dx + dy * dy
        if not r2 > 0.0:
            ok = False
            break
        r = np.sqrt(r2)
        e0 = dx / r
        e1 = dy / r
        q0 = -dy / r2
        q1 = dx / r2
        res[k, 0] = z[k, 0] - np.hypot(dx, dy)
        res[k, 1] = _wrap(z[k, 1] - _wrap(np.arctan2(dy, dx) - x[ia + 2]))
        # H_k (2 x 6 on the columns [ia..ia+2, ib..ib+2]) and S = H_k P_sub H_k^T + C_k.
        h = blk[k]
        h[0] = -e0
        h[1] = -e1
        h[6] = -q0
        h[7] = -q1
        h[8] = -1.0
        if rel:
            h[3] = e0
            h[4] = e1
            h[9] = q0
            h[10] = q1
        T = np.zeros((2, 6))
        for q in range(2):
            for j in range(6):
                cj = ia + j if j < 3 else ib + j - 3
                acc_ = 0.0
                for i in range(6):
                    ci = ia + i if i < 3 else ib + i - 3
                    acc_ += h[6 * q + i] * P[ci, cj]
                T[q, j] = acc_
        S00 = Rn[k, 0, 0]
        S01 = Rn[k, 0, 1]
        S10 = Rn[k, 1, 0]
        S11 = Rn[k, 1, 1]
        for j in range(6):
            S00 += T[0, j] * h[j]
            S01 += T[0, j] * h[6 + j]
            S10 += T[1, j] * h[j]
            S11 += T[1, j] * h[6 + j]
        det = S00 * S11 - S01 * S10
        r0 = res[k, 0]
        r1 = res[k, 1]
        nis[k] = (r0 * (S11 * r0 - S01 * r1) + r1 * (S00 * r1 - S10 * r0)) / det
        acc[k] = nis[k] <= thr
        K += acc[k]
    Pp = max(K, (n + 1) // 2)
    a_out = np.zeros(Pp, dtype=np.int32)
    b_out = np.zeros(Pp, dtype=np.int32)
    W = np.zeros((Pp, 12))
    rw = np.zeros(2 * K)
    Htr = np.zeros(n)
    if not ok:
        return False, nis, acc, a_out, b_out, W, rw, Htr
    p = 0
    for k in range(M):
        if not acc[k]:
            continue
        ia = 3 * obs[k]
        rel = k < n_rel
        ib = 3 * tgt[k] if rel else ia
        # C_k = L L^T, L^{-1} = [[l0, 0], [l1, l2]].
        c00 = np.sqrt(Rn[k, 0, 0])
        c10 = Rn[k, 1, 0] / c00
        c11 = np.sqrt(Rn[k, 1, 1] - c10 * c10)
        l0 = 1.0 / c00
        l1 = -c10 / (c00 * c11)
        l2 = 1.0 / c11
        h = blk[k]
        w = W[p]
        for j in range(6):
            w[j] = l0 * h[j]
            w[6 + j] = l1 * h[j] + l2 * h[6 + j]
        if rel:
            w[0] = -w[3]
            w[1] = -w[4]
            w[6] = -w[9]
            w[7] = -w[10]
        else:
            for j in range(3, 6):
                w[j] = 0.0
                w[6 + j] = 0.0
        v0 = l0 * res[k, 0]
        v1 = l1 * res[k, 0] + l2 * res[k, 1]
        rw[2 * p] = v0
        rw[2 * p + 1] = v1
        for j in range(3):
            Htr[ia + j] += w[j] * v0 + w[6 + j] * v1
            if rel:
                Htr[ib + j] += w[3 + j] * v0 + w[9 + j] * v1
        a_out[p] = obs[k]
        b_out[p] = ib // 3
        p += 1
    return True, nis, acc, a_out, b_out, W, rw, Htr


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
    a2 = np.array([0, 0], dtype=np.int32)
    b2 = np.array([1, 1], dtype=np.int32)
    W2 = np.zeros((2, 12))
    W2[:, 0] = W2[:, 8] = 1.0
    W2[:, 3] = -1.0
    mhqr(a2, b2, W2, 6, -1.0, 32)  # the relative form
    W2[:, 5] = 1.0
    mhqr(a2, b2, W2, 6, -1.0, 32)  # the general one (the same compiled code)
    x = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    i1 = np.zeros(2, dtype=np.int64)
    i1[1] = 1
    Rn = np.zeros((2, 2, 2))
    Rn[:, 0, 0] = Rn[:, 1, 1] = 1.0
    cl_whiten(x, np.eye(6), i1, i1[::-1].copy(), 1, np.ones((1, 2)), np.ones((2, 2)), Rn, np.inf)


@_jit
def propagate_ticks(pose, cov, phi, v, omega, dt, Q):
    """Every odometry tick of one robot's own block at once: the loop of
    :func:`activesense.cl.motion.propagate_robot` (its reference in the tests), Eq. (5.1).

    Per tick, with ``Phi = [[1, 0, -v dt s], [0, 1, v dt c], [0, 0, 1]]`` and
    ``G = [[dt c, 0], [dt s, 0], [0, dt]]`` at the tick's start heading:
    ``P <- sym(Phi P Phi^T + G Q G^T)``, ``Phi_acc <- Phi Phi_acc``, and the pose moves by
    ``v dt (c, s)`` with its heading wrapped after ``+ omega dt``. Returns new arrays."""
    p = pose.copy()
    P = cov.copy()
    A = phi.copy()
    F = np.eye(3)
    G = np.zeros((3, 2))
    for j in range(v.shape[0]):
        vj, wj, dj = v[j], omega[j], dt[j]
        c, s = np.cos(p[2]), np.sin(p[2])
        F[0, 2] = -vj * dj * s
        F[1, 2] = vj * dj * c
        G[0, 0] = dj * c
        G[1, 0] = dj * s
        G[2, 1] = dj
        P = F @ P @ F.T + G @ Q @ G.T
        P = 0.5 * (P + P.T)
        A = F @ A
        p = np.array([p[0] + vj * dj * c, p[1] + vj * dj * s, _wrap(p[2] + wj * dj)])
    return p, P, A
