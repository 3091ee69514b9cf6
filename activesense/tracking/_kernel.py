"""Compiled Algorithm 1 and the whole GSR ring of Algorithm 2 (numba), no obstacles.

This module is the fast path of :func:`activesense.tracking.single.solve_single` (and so of
:func:`~activesense.tracking.optimal_single`, which the distributed runtime calls on each
robot's turn) and of :func:`~activesense.tracking.gsr`; both go through the same compiled
:func:`single_core`, so in-process GSR and a distributed run agree to rounding. It computes
what the numpy reference (``single._solve_single_numpy`` and the ring
``multi._gsr_ring_numpy``, kept as the test oracle and as the path for obstacles) computes,
case for case, with the same candidates in the same order:

* the conditional priors of Eq. (3.82) from running information sums, re-summed once per
  sweep with an exact math.fsum (:func:`_fsum`), Lemma 7's rotation in closed form, the case
  split of Algorithm 1 (Cases I-IV, r = 0), the stopping rule of
  :func:`~activesense.tracking.gsr_converged`; blind sensors (Remark 6) are placed at their
  nearest feasible point by the caller and keep it;
* the critical points along the disk circle: the closed-form Laurent coefficients of
  :func:`~activesense.tracking.stationary.laurent_numerator` (derived symbolically by
  ``_gen/gen_circle_poly.py``), turned into the real polynomial in t = tan(phi / 2) of degree
  10 (6 for bearing-only), then ALL its real roots on the arc |t| <= tmax of Lemma 13, by
  Descartes' rule of signs on the Bernstein coefficients with de Casteljau bisection (an
  interval with no sign change holds no root, one sign change exactly one simple root, refined
  by safeguarded Newton-bisection), instead of the 10x10 companion eigenproblem. An interval
  still holding two or more sign changes at width 2 tmax / 2^24 (a double or near-double
  root, where the objective is flat to O(width^3)) gives its midpoint as a candidate: the
  candidates' objective, not the root count, decides, as in the reference;
* the candidate choice with the same tie rule (objective within 1e-9, then nearest the
  target, then nearest c).

Where the two may differ: roots are computed differently (to rounding for simple roots; for
an ill-conditioned polynomial, e.g. nearly equal eigenvalues, the point may move by ~1e-6 at
an objective equal to ~1e-11), and exact mirror-image ties (c on an eigen-axis, Remark 15)
may be resolved to the other mirror point, as the reference's order of eigenvalues is
arbitrary there. One deliberate difference: the reference drops polynomial coefficients
below 1e-13 of the largest, which, when the disk nearly touches the target (||c|| - r a few
percent of ||c||), can drop the low coefficients that carry the critical point next to D,
missing the arc's minimum by up to tens of percent; the kernel compares them on the arc's
own scale (t / tmax) and keeps them. Still, in that regime (and worst with nearly touching
disks, ||c|| - r < 1% of ||c||, with very anisotropic priors) the expanded coefficients
themselves lose accuracy, and both paths can be off (the kernel sometimes worse than the
reference); evaluating the stationarity numerator directly along the circle would cure it.
With rho > 0 (the experiments: rho = 2 m, r = 1.2 m) Case I has ||c|| - r >= rho and this
does not arise. Obstacles (Section 3.5.6) stay on the numpy path.

Dependency note: the dependency rule of docs/architecture.md lets the numerical packages import
numpy, scipy, the standard library and, for their compiled kernels only, numba: it is pure
computation (no I/O, no clocks, no messaging); its only side effect is the on-disk cache of
compiled machine code (``cache=True``, in ``__pycache__`` beside this file), which spares later
processes the compilation (about 10 s of CPU, once per machine and source version; loading the
cache takes about 0.5 s, numba's import included). The kernels are compiled with
:func:`activesense._jit.kernel`, whose cache key also follows ``activesense/_poly.py`` (the
shared root refinement), ``estimation/bernstein.py`` and ``stationary.py`` (constants compiled
in). This module is imported on first use, not by ``import activesense.tracking``.

References
----------
Chapter 3, Section 3.5 (Lemmas 7 and 13, Cases I-IV, Remark 15), Algorithm 1, Section 3.6,
Eqs. (3.81)-(3.82), Algorithm 2, Appendix A.
"""

from __future__ import annotations

import math

import numpy as np

from activesense import _poly
from activesense._jit import kernel
from activesense._poly import refine
from activesense.estimation import bernstein
from activesense.estimation.bernstein import bernstein_of_powers
from activesense.tracking import stationary
from activesense.tracking.stationary import _BASIS

# compiled in: _poly's functions, the constants _BASIS and _CB (see activesense._jit)
_jit = kernel(_poly, bernstein, stationary)

#: Case codes returned by :func:`single_core`, indices into :data:`CASE_NAMES`.
CASE_I, CASE_II, CASE_III, CASE_IV, CASE_R0 = 0, 1, 2, 3, 4
CASE_NAMES = ("I", "II", "III", "IV", "r=0")

_TIE = 1e-9  # as single._TIE
_DEPTH = 24  # bisection depth of the root isolation (width 2 tmax / 2^24)
_CAND = 64  # candidate buffer
_ROOTS = 40  # root buffer (at most 10 roots; leaves of near-double roots beyond)

_BR = np.ascontiguousarray(_BASIS.real)
_BI = np.ascontiguousarray(_BASIS.imag)


_CB = bernstein_of_powers(10)  # _CB[n, i, j]: see activesense.estimation.bernstein


@_jit
def objective_at(x, y, l1, l2, a, b):
    """f0 of Eq. (3.49) at (x, y) of the Lemma 7 frame (as stationary.objective_at)."""
    d = x * x + y * y
    if d == 0.0:
        return math.inf
    w = b / d
    e = (a - w) / d
    m11 = l1 + e * x * x + w
    m22 = l2 + e * y * y + w
    m12 = e * x * y
    return (m11 + m22) / (m11 * m22 - m12 * m12)


@_jit
def _eig_info(p11, p12, p22):
    tr = p11 + p22
    half_diff = 0.5 * (p11 - p22)
    rad = math.hypot(half_diff, p12)
    lam1 = 0.5 * tr + rad
    det = p11 * p22 - p12 * p12
    lam2 = det / lam1
    phi0 = 0.5 * math.atan2(p12, half_diff) if rad > 0.0 else 0.0
    return 1.0 / lam1, 1.0 / lam2, math.cos(phi0), math.sin(phi0), rad <= 1e-12 * tr


@_jit
def _case_of(cn, r, rho):
    if r <= 0.0:
        return CASE_R0
    if rho <= cn - r:
        return CASE_I
    if rho >= cn + r:
        return CASE_IV
    if rho * rho >= cn * cn - r * r:
        return CASE_II
    return CASE_III


@_jit
def circle_poly(mx, my, R, l1, l2, a, b, poly):
    """Coefficients (ascending in t) of the stationarity polynomial along |s - m| = R.

    phi = 0 (t = 0) is the circle's point nearest the origin, as in
    stationary.critical_points_on_circle. Writes ``poly`` (11,); returns (constant, rx, ry):
    constant is True when the numerator vanishes identically (Appendix A.11).
    """
    nm = math.hypot(mx, my)
    if nm > 0.0:
        ux, uy = -mx / nm, -my / nm
    else:
        ux, uy = 1.0, 0.0
    rx, ry = R * ux, R * uy
    m = complex(mx, my)
    Rc = complex(rx, ry)
    mb = m.conjugate()
    Rb = Rc.conjugate()
    D0 = (m * mb).real + (Rc * Rb).real
    D1 = mb * Rc
    D1b = D1.conjugate()
    E0 = D0 * D0 + 2.0 * (D1 * D1b).real
    E1 = 2.0 * D0 * D1
    E2 = D1 * D1
    Q0 = (m * m).real
    Q1 = m * Rc
    Q2 = 0.5 * Rc * Rc
    QD0 = Q0 * D0 + 2.0 * (Q1 * D1b).real
    QD1 = Q0 * D1 + Q1 * D0 + Q2 * D1b
    QD2 = Q1 * D1 + Q2 * D0
    QD3 = Q2 * D1
    sb = 0.5 * (l1 + l2)
    dl = 0.5 * (l2 - l1)
    Ah = l1 + l2 + a
    Ag = l1 * l2 + a * sb
    Bg = b * (a + sb)
    h0 = Ah * E0 + b * D0
    h1 = Ah * E1 + b * D1
    h2 = Ah * E2
    g0 = Ag * E0 + Bg * D0 + dl * (a * QD0 - b * Q0)
    g1 = Ag * E1 + Bg * D1 + dl * (a * QD1 - b * Q1)
    g2 = Ag * E2 + dl * (a * QD2 - b * Q2)
    g3 = dl * a * QD3
    hm1 = h1.conjugate()
    hm2 = h2.conjugate()
    gm1 = g1.conjugate()
    gm2 = g2.conjugate()
    # N_k = i sum_j (2 j - k) h_j g_{k-j} (the Laurent form of h' g - h g', as
    # stationary._CONV), written out for k = 0..5
    acc0 = -4.0 * hm2 * g2 - 2.0 * hm1 * g1 + 2.0 * h1 * gm1 + 4.0 * h2 * gm2
    acc1 = -5.0 * hm2 * g3 - 3.0 * hm1 * g2 - h0 * g1 + h1 * g0 + 3.0 * h2 * gm1
    acc2 = -4.0 * hm1 * g3 - 2.0 * h0 * g2 + 2.0 * h2 * g0
    acc3 = -3.0 * h0 * g3 - h1 * g2 + h2 * g1
    acc4 = -2.0 * h1 * g3
    acc5 = -h2 * g3
    scale = (abs(h0) + 2 * abs(h1) + 2 * abs(h2)) * (abs(g0) + 2 * (abs(g1) + abs(g2) + abs(g3)))
    nmax = max(max(abs(acc0), abs(acc1)), max(max(abs(acc2), abs(acc3)), max(abs(acc4), abs(acc5))))
    if not nmax > 1e-12 * scale:
        return True, rx, ry
    # Re(N_k row_k): row k holds i^j times a real number at t^j, so that even powers take
    # Re N_k = -Im(acc_k) and odd powers Im N_k = Re(acc_k)
    nr = (-acc0.imag, -acc1.imag, -acc2.imag, -acc3.imag, -acc4.imag, -acc5.imag)
    ni = (acc0.real, acc1.real, acc2.real, acc3.real, acc4.real, acc5.real)
    for j in range(0, 11, 2):
        acc = 0.0
        for k in range(6):
            acc += nr[k] * _BR[k, j]
        poly[j] = acc
    for j in range(1, 11, 2):
        acc = 0.0
        for k in range(6):
            acc -= ni[k] * _BI[k, j]
        poly[j] = acc
    return False, rx, ry


@_jit
def real_roots_in(p, T, roots, work):
    """All real roots of p (ascending, degree <= 10) in [-T, T]; returns how many.

    Leading and trailing coefficients at or below 1e-13 of the largest are dropped (roots
    at infinity and at t = 0, whose points the callers add anyway; p is deflated in place),
    compared, unlike stationary's companion path, in the scaled variable t / T: near D
    (t = 0) the low coefficients decide, however small next to the high ones, and dropping
    them there loses true critical points (the reference's miss, see the module notes).
    ``work`` is a (_DEPTH + 4, 16) scratch array.
    """
    # The arc in u = t / T: q_j = p_j T^j, the coefficients of p on |u| <= 1, where all of
    # them matter at their own scale (T < 1 shrinks the high ones; the low ones rule near D)
    q = work[_DEPTH + 2]
    tmp = work[_DEPTH + 3]
    qmax = 0.0
    Tj = 1.0
    for j in range(11):
        q[j] = p[j] * Tj
        qmax = max(qmax, abs(q[j]))
        Tj *= T
    thr = 1e-13 * qmax
    n = 10
    while n > 0 and abs(q[n]) <= thr:
        n -= 1
    lo0 = 0  # and trailing ones: roots within ~1e-13 T of t = 0 (D, a candidate anyway)
    while lo0 < n and abs(q[lo0]) <= thr:
        lo0 += 1
    n -= lo0
    if n <= 0:
        return 0
    if lo0 > 0:  # deflate by t^lo0 (p in place, for the refinement)
        for j in range(n + 1):
            p[j] = p[j + lo0]
        for j in range(n + 1, 11):
            p[j] = 0.0
        Tj = 1.0
        for j in range(n + 1):
            q[j] = p[j] * Tj
            Tj *= T
    # Bernstein coefficients on [0, 1] of q(u) = p(-T + 2 T u) = sum_j q_j (2 u - 1)^j
    for i in range(n + 1):
        acc = 0.0
        for j in range(n + 1):
            acc += _CB[n, i, j] * q[j]
        work[0, i] = acc
    h = 2.0 * T
    tol = 4.0 * 2.2e-16 * T
    nr = 0
    if work[0, n] == 0.0:  # root at the right end (the intervals' other ends are left ends)
        roots[nr] = T
        nr += 1
    # depth-first stack of intervals, left halves first: in row k, Bernstein coefficients in
    # columns 0..n on [u0, u0 + width], u0 in column 11, width in 12, depth in 13, and in 14
    # whether it is a right half: a zero left-end coefficient is a root at u0, counted on the
    # whole interval and on right halves only (a left half shares its parent's left end).
    # Rows are indexed in place (no array views: each would cost a reference count).
    work[0, 11] = 0.0
    work[0, 12] = 1.0
    work[0, 13] = 0.0
    work[0, 14] = 1.0
    top = 1
    while top > 0:
        top -= 1
        u0 = work[top, 11]
        wdt = work[top, 12]
        d = work[top, 13]
        if work[top, 0] == 0.0 and work[top, 14] != 0.0 and nr < _ROOTS:
            roots[nr] = -T + h * u0
            nr += 1
        # sign changes, zeros skipped (Descartes' rule of signs in the Bernstein basis)
        v = 0
        first = 0.0
        last = 0.0
        ilast = 0
        ucross = 0.5 * n
        for i in range(n + 1):
            ci = work[top, i]
            if ci != 0.0:
                if last != 0.0 and (ci > 0.0) != (last > 0.0):
                    v += 1
                    ucross = ilast + (i - ilast) * last / (last - ci)
                if first == 0.0:
                    first = ci
                last = ci
                ilast = i
        if v == 0:
            continue
        if v == 1:
            if nr < _ROOTS:
                # start: where the control polygon crosses zero
                lo = -T + h * u0
                hi = -T + h * (u0 + wdt)
                roots[nr] = refine(p, n, lo, hi, first, lo + (hi - lo) * (ucross / n), tol, True)
                nr += 1
            continue
        if d >= _DEPTH:  # (near-)multiple root: the objective is flat here
            if nr < _ROOTS:
                roots[nr] = -T + h * (u0 + 0.5 * wdt)
                nr += 1
            continue
        # de Casteljau at 1/2: left half to row top + 1 (popped next), right half to row top
        k1 = top + 1
        for i in range(n + 1):
            tmp[i] = work[top, i]
        work[k1, 0] = tmp[0]
        for k in range(1, n + 1):
            for i in range(n - k + 1):
                tmp[i] = 0.5 * (tmp[i] + tmp[i + 1])
            work[k1, k] = tmp[0]
            work[top, n - k] = tmp[n - k]
        work[top, 11] = u0 + 0.5 * wdt
        work[top, 12] = 0.5 * wdt
        work[top, 13] = d + 1.0
        work[top, 14] = 1.0
        work[k1, 11] = u0
        work[k1, 12] = 0.5 * wdt
        work[k1, 13] = d + 1.0
        work[k1, 14] = 0.0
        top += 2
    return nr


@_jit
def _circle_points(mx, my, R, l1, l2, a, b, T, xs, ys, n, poly, roots, work):
    """Critical points on |s - m| = R with |t| <= T, then the nearest and farthest points."""
    const, rx, ry = circle_poly(mx, my, R, l1, l2, a, b, poly)
    if not const:
        k = real_roots_in(poly, T, roots, work)
        for j in range(k):
            t = roots[j]
            den = 1.0 + t * t
            zr = (1.0 - t * t) / den
            zi = 2.0 * t / den
            xs[n] = mx + rx * zr - ry * zi
            ys[n] = my + rx * zi + ry * zr
            n += 1
    xs[n] = mx + rx
    ys[n] = my + ry
    xs[n + 1] = mx - rx
    ys[n + 1] = my - ry
    return n + 2


@_jit
def _tangent_points(c1, c2, cn, r, xs, ys, n):
    tau = math.sqrt(max(cn * cn - r * r, 0.0))
    phic = math.atan2(c2, c1)
    om = math.asin(min(1.0, r / cn))
    xs[n] = tau * math.cos(phic - om)
    ys[n] = tau * math.sin(phic - om)
    xs[n + 1] = tau * math.cos(phic + om)
    ys[n + 1] = tau * math.sin(phic + om)
    return n + 2


@_jit
def _disk_circle_points(c1, c2, cn, r, l1, l2, a, b, equal, T, xs, ys, n, poly, roots, work):
    """As single._disk_circle_points (finite tmax), appended to xs, ys from n."""
    ux, uy = c1 / cn, c2 / cn
    if equal or b == 0.0:
        xs[n] = c1 - r * ux
        ys[n] = c2 - r * uy
        xs[n + 1] = c1 + r * ux
        ys[n + 1] = c2 + r * uy
        n += 2
        if equal:
            return n
        if cn > r:
            n = _tangent_points(c1, c2, cn, r, xs, ys, n)
        if abs(c2) <= r:
            q = math.sqrt(r * r - c2 * c2)
            xs[n], ys[n] = c1 - q, 0.0
            xs[n + 1], ys[n + 1] = c1 + q, 0.0
            n += 2
        if abs(c1) <= r:
            q = math.sqrt(r * r - c1 * c1)
            xs[n], ys[n] = 0.0, c2 - q
            xs[n + 1], ys[n + 1] = 0.0, c2 + q
            n += 2
        return n
    return _circle_points(c1, c2, r, l1, l2, a, b, T, xs, ys, n, poly, roots, work)


@_jit
def _pick(xs, ys, n0, n, c1, c2, l1, l2, a, b, fs):
    """Index of the candidate of least objective (ties as single._pick), -1 if none."""
    best = math.inf
    for i in range(n0, n):
        f = objective_at(xs[i], ys[i], l1, l2, a, b)
        if f != f:
            f = math.inf
        fs[i] = f
        if f < best:
            best = f
    if best == math.inf:
        return -1
    lim = best + _TIE * abs(best)
    ntie = 0
    only = -1
    nmin = math.inf
    nmax = -math.inf
    for i in range(n0, n):
        if fs[i] <= lim:
            ntie += 1
            only = i
            nn = math.hypot(xs[i], ys[i])
            nmin = min(nmin, nn)
            nmax = max(nmax, nn)
    if ntie == 1:
        return only
    lim_n = nmin + _TIE * (1.0 + nmax)
    k = -1
    dk = math.inf
    for i in range(n0, n):
        if fs[i] <= lim and math.hypot(xs[i], ys[i]) <= lim_n:
            dc = math.hypot(xs[i] - c1, ys[i] - c2)
            if dc < dk:  # the first of equals, as min() does
                k = i
                dk = dc
    return k


@_jit
def _arc_tmax(r, cn):
    beta = math.acos(min(1.0, r / cn))
    return math.tan(0.5 * min(beta + 1e-6, math.pi - 1e-9)) * (1.0 + 1e-9) + 1e-12


@_jit
def _solve_cases(case, c1, c2, cn, r, rho, l1, l2, a, b, equal, xs, ys, fs, poly, roots, work):
    """As single._solve_cases for Cases I-III, in the Lemma 7 frame."""
    tol = 1e-10 * (cn + r + rho)
    if case == CASE_I:
        if equal:
            k = (cn - r) / cn
            return c1 * k, c2 * k
        T = _arc_tmax(r, cn)
        n = _disk_circle_points(c1, c2, cn, r, l1, l2, a, b, equal, T, xs, ys, 0, poly, roots, work)
        i = _pick(xs, ys, 0, n, c1, c2, l1, l2, a, b, fs)
        if i < 0:
            k = (cn - r) / cn
            return c1 * k, c2 * k
        return xs[i], ys[i]
    r_tol = r + tol
    n = 0
    g = rho / cn
    rx = (rho, -rho, 0.0, 0.0, c1 * g)
    ry = (0.0, 0.0, rho, -rho, c2 * g)
    for j in range(5):
        if math.hypot(rx[j] - c1, ry[j] - c2) <= r_tol:
            xs[n] = rx[j]
            ys[n] = ry[j]
            n += 1
    cw = (rho * rho + cn * cn - r * r) / (2.0 * rho * cn)
    w = math.acos(max(-1.0, min(1.0, cw)))
    phic = math.atan2(c2, c1)
    xs[n] = rho * math.cos(phic - w)
    ys[n] = rho * math.sin(phic - w)
    xs[n + 1] = rho * math.cos(phic + w)
    ys[n + 1] = rho * math.sin(phic + w)
    n += 2
    last = n - 1
    if case == CASE_III:
        rho_tol = rho - tol
        n0 = n
        m = _disk_circle_points(
            c1, c2, cn, r, l1, l2, a, b, equal, _arc_tmax(r, cn), xs, ys, n0, poly, roots, work
        )
        m = _tangent_points(c1, c2, cn, r, xs, ys, m)
        for j in range(n0, m):
            if math.hypot(xs[j], ys[j]) >= rho_tol:
                xs[n] = xs[j]
                ys[n] = ys[j]
                n += 1
    i = _pick(xs, ys, 0, n, c1, c2, l1, l2, a, b, fs)
    if i < 0:
        i = last
    return xs[i], ys[i]


@_jit
def single_core(p11, p12, p22, c1, c2, cn, r, rho, a, b, xs, ys, fs, poly, roots, work):
    """Algorithm 1 without obstacles (as single._solve_single_numpy): x, y, case, objective.

    cn = ||c|| comes from the caller's math.hypot (CPython's, correctly rounded): numba's
    hypot (the C library's) can differ by an ulp, and the case split of Algorithm 1 compares
    cn exactly, so the reference and the kernel would part at the case boundaries.
    """
    l1, l2, co, si, equal = _eig_info(p11, p12, p22)
    sc1 = co * c1 + si * c2
    sc2 = -si * c1 + co * c2
    if r > cn:
        r = cn
    case = _case_of(cn, r, rho)
    if case == CASE_R0 or case == CASE_IV:
        if cn == 0.0:
            x, y = c1, c2
        else:
            k = (cn + r) / cn
            x, y = c1 * k, c2 * k
        return x, y, case, objective_at(co * x + si * y, -si * x + co * y, l1, l2, a, b)
    sx, sy = _solve_cases(
        case, sc1, sc2, cn, r, rho, l1, l2, a, b, equal, xs, ys, fs, poly, roots, work
    )
    fval = objective_at(sx, sy, l1, l2, a, b)
    return co * sx - si * sy, si * sx + co * sy, case, fval


@_jit
def single(p11, p12, p22, c1, c2, cn, r, rho, a, b):
    """:func:`single_core` with its own scratch buffers (one robot's turn)."""
    xs = np.empty(_CAND)
    ys = np.empty(_CAND)
    fs = np.empty(_CAND)
    poly = np.empty(11)
    roots = np.empty(_ROOTS)
    work = np.empty((_DEPTH + 4, 16))
    return single_core(p11, p12, p22, c1, c2, cn, r, rho, a, b, xs, ys, fs, poly, roots, work)


@_jit
def _info_adj(p11, p12, p22, ps, a, b, skip):
    """:func:`activesense.tracking.conditional.conditional_prior_adj` on arrays, with the same
    operations in the same order: (q11, q12, q22, det, ok), ok False off its domain (a
    nonpositive prior or information, a sensor on the target, a non-finite value)."""
    det0 = p11 * p22 - p12 * p12
    if not (p11 > 0.0 and p22 > 0.0 and det0 > 0.0 and math.isfinite(det0)):
        return 0.0, 0.0, 0.0, 0.0, False
    s11, s12, s22 = p22 / det0, -p12 / det0, p11 / det0
    for j in range(ps.shape[0]):
        if j == skip:
            continue
        x = ps[j, 0]
        y = ps[j, 1]
        d = x * x + y * y
        if not (d > 0.0 and math.isfinite(d)):
            return 0.0, 0.0, 0.0, 0.0, False
        w = b[j] / d
        e = (a[j] - w) / d
        s11 += e * x * x + w
        s22 += e * y * y + w
        s12 += e * x * y
    det = s11 * s22 - s12 * s12
    if not (s11 > 0.0 and det > 0.0 and math.isfinite(det)):
        return 0.0, 0.0, 0.0, 0.0, False
    return s22, -s12, s11, det, True


#: :func:`ring_turn`'s status: done; the prior off its domain (nothing written); s_t
#: written but the objective off its domain
TURN_OK, TURN_OFF_PRIOR, TURN_OFF_OBJECTIVE = 0, 1, 2


@_jit
def ring_turn(P, ss, c1, c2, cn, t, r, rho, a, b, evaluate):
    """Robot t's turn of the ring in one call: Eq. (3.82)'s prior without robot t (from P's
    symmetrized position block and the proposals ``ss``, (m, 2)), Algorithm 1 on it
    (:func:`single`, c = (c1, c2), cn = math.hypot(c1, c2) from the caller), s_t written
    into ``ss`` (the caller's copy) and, with ``evaluate``, the objective of Eq. (3.26) on
    the new proposals: (x, y, objective, status), status one of ``TURN_*``.

    The same numbers as the scalar path of :mod:`activesense.tracking.conditional` (its
    ``best_response_scalar`` and ``objective_scalar``): the same operations in the same order.
    """
    p11 = P[0, 0]
    p12 = 0.5 * (P[0, 1] + P[1, 0])
    p22 = P[1, 1]
    q11, q12, q22, det, ok = _info_adj(p11, p12, p22, ss, a, b, t)
    if not ok or not (math.isfinite(c1) and math.isfinite(c2)):
        return 0.0, 0.0, math.nan, TURN_OFF_PRIOR
    x, y, _, _ = single(q11 / det, q12 / det, q22 / det, c1, c2, cn, r, rho, a[t], b[t])
    ss[t, 0] = x
    ss[t, 1] = y
    if not evaluate:
        return x, y, math.nan, TURN_OK
    q11, _, q22, det, ok = _info_adj(p11, p12, p22, ss, a, b, -1)
    if not ok:
        return x, y, math.nan, TURN_OFF_OBJECTIVE
    return x, y, (q11 + q22) / det, TURN_OK


@_jit
def nearest(c1, c2, r, rho):
    """As single._nearest without obstacles: the feasible point nearest the target."""
    cn = math.hypot(c1, c2)
    r = min(r, cn)
    if cn == 0.0 or r == 0.0:
        return c1, c2
    if cn - r >= rho:
        k = (cn - r) / cn
    elif rho < cn + r:
        k = rho / cn
    else:
        k = (cn + r) / cn
    return c1 * k, c2 * k


@_jit
def _fsum(v, partials):
    """math.fsum of v (finite values): Shewchuk's exact partials, then CPython's rounding.

    The same correctly rounded sum as the reference's math.fsum, so that both re-sum the
    sweep's information identically.
    """
    n = 0
    for k in range(v.shape[0]):
        x = v[k]
        i = 0
        for j in range(n):
            y = partials[j]
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                partials[i] = lo
                i += 1
            x = hi
        partials[i] = x
        n = i + 1
    hi = 0.0
    if n > 0:
        n -= 1
        hi = partials[n]
        lo = 0.0
        while n > 0:
            x = hi
            n -= 1
            y = partials[n]
            hi = x + y
            yr = hi - x
            lo = y - yr
            if lo != 0.0:
                break
        # round half to even, as CPython does when the rest would tip the last bit
        if n > 0 and ((lo < 0.0 and partials[n - 1] < 0.0) or (lo > 0.0 and partials[n - 1] > 0.0)):
            y = lo * 2.0
            x = hi + y
            yr = x - hi
            if y == yr:
                hi = x
    return hi


@_jit
def gsr_ring(y11, y12, y22, cs, cns, rs, rhos, a, b, ps, max_sweeps, rtol, hist):
    """At most ``max_sweeps`` sweeps of Algorithm 2 from the positions ps (M, 2) (in/out).

    As multi._gsr_ring_numpy without obstacles: sensors with a = b = 0 (blind, Remark 6)
    keep their given position; cns[i] = math.hypot(*cs[i]) (see :func:`single_core`).
    Writes hist[:sweeps], the sweeps' objectives; returns (sweeps, objective at the given
    positions, converged).
    """
    M = cs.shape[0]
    I11 = np.empty(M)
    I12 = np.empty(M)
    I22 = np.empty(M)
    partials = np.empty(M + 2)  # fsum's partials never outnumber the terms
    for i in range(M):
        x, y = ps[i, 0], ps[i, 1]
        d = x * x + y * y
        w = b[i] / d
        e = (a[i] - w) / d
        I11[i], I12[i], I22[i] = e * x * x + w, e * x * y, e * y * y + w
    S11 = y11 + _fsum(I11, partials)
    S12 = y12 + _fsum(I12, partials)
    S22 = y22 + _fsum(I22, partials)
    cx = np.empty(_CAND)
    cy = np.empty(_CAND)
    fs = np.empty(_CAND)
    poly = np.empty(11)
    roots = np.empty(_ROOTS)
    work = np.empty((_DEPTH + 4, 16))
    prev = (S11 + S22) / (S11 * S22 - S12 * S12)
    start = prev
    nsw = 0
    converged = False
    for _sweep in range(max_sweeps):
        for i in range(M):
            if a[i] == 0.0 and b[i] == 0.0:
                continue
            o11, o12, o22 = S11 - I11[i], S12 - I12[i], S22 - I22[i]  # Eq. (3.82)
            det = o11 * o22 - o12 * o12
            x, y, _, _ = single_core(
                o22 / det,
                -o12 / det,
                o11 / det,
                cs[i, 0],
                cs[i, 1],
                cns[i],
                rs[i],
                rhos[i],
                a[i],
                b[i],
                cx,
                cy,
                fs,
                poly,
                roots,
                work,
            )
            ps[i, 0], ps[i, 1] = x, y
            d = x * x + y * y
            w = b[i] / d
            e = (a[i] - w) / d
            I11[i], I12[i], I22[i] = e * x * x + w, e * x * y, e * y * y + w
            S11, S12, S22 = o11 + I11[i], o12 + I12[i], o22 + I22[i]
        S11 = y11 + _fsum(I11, partials)
        S12 = y12 + _fsum(I12, partials)
        S22 = y22 + _fsum(I22, partials)
        obj = (S11 + S22) / (S11 * S22 - S12 * S12)
        hist[nsw] = obj
        nsw += 1
        dd = abs(prev - obj)
        if dd == 0.0 or dd < rtol * abs(prev):  # gsr_converged
            converged = True
            break
        prev = obj
    return nsw, start, converged
