"""Compiled RAM (numba): the whole of :func:`~activesense.formation.ram` in one call.

:func:`ram_core` is the fast path of :func:`~activesense.formation.ram` and
:func:`~activesense.formation.ram_solve`. It solves the problem the numpy reference
(``solvers._ram_solve_numpy``, kept as the test oracle) solves, by the same route:

* the input checks of ``problem._check_cov`` / ``_check_slot`` / ``_check_sigma`` (finite,
  symmetric to the same tolerance, positive semi-definite by a Cholesky factorisation of
  P + tau I that accepts only what the reference's eigenvalue test accepts; anything else
  returns a status and the caller runs the reference, which raises the same ValueError);
* the coefficients of Eq. (2.14) in units of d0, scaled as ``solvers._normalised`` does;
* zeta_i, gamma_j of Eqs. (2.21)-(2.22) and the resultants R_u (Eq. 2.23) and R_c
  (Eqs. 2.29-2.31) from the generated closed forms of ``_coeffs.py`` (``stationarity_forms``,
  ``inactive_form_at``, ``active_form_at``; ``_gen/derive.py`` writes them), evaluated at
  fixed angles. Both resultants carry the exact factor (c^2 + s^2)^2 (checked in exact
  arithmetic by the generator), so on the unit circle they are forms of degree 7 and 6, and
  8 and 7 values give their coefficients (interpolation matrices of condition about 10);
* ALL real zeros of those forms on the circle, in the two charts t = tan and t = cot
  (|t| <= 1.02 each, the overlap covers the chart boundary), by Descartes' rule of signs on
  the Bernstein coefficients with de Casteljau bisection: an interval with no sign change
  holds no root, one sign change exactly one simple root, which safeguarded Newton-bisection
  refines. This replaces the four companion eigenproblems. Where the rounding of the
  coefficients turns close real roots into a complex pair (near-singular priors make R_u
  tiny and noisy; symmetric ones give double roots of R_c, e.g. at t = 0, the first split
  point), a bisection that loses two sign changes (the pair's footprint) gives the extrema
  of the polynomial there (Newton on p' from the split point and from the smallest
  Bernstein coefficient) as seeds, and an interval still holding two or more sign changes
  at width 2 T / 2^40 gives its midpoint: the reference's seeds from the real parts of
  near-real complex eigenvalues, here from the sign pattern. Seeds are candidate directions
  like the roots: spurious ones give feasible points, evaluated and harmless;
* the candidates: each direction's two d of F_d = 0 (inactive, kept when inside the disk) and
  of g = 0 (active, put back on the circle); the antipodal direction gives the same points
  (F_d and g change sign with it), so it is not repeated. Every candidate is evaluated with
  the direct objective of Eq. (2.13);
* the best candidate of each case is polished by Newton's method with analytic derivatives,
  on grad f = 0 (interior) or df/dpsi = 0 along the circle (active), and the smaller value
  wins (the reference polishes the overall best only). Both in w = 1/z (z = x + i y): there
  h of Eq. (2.11) is [Im w, Re w, -1], so f = -N / D with N, D quadratic in w, and the disk
  maps to a disk (the circle to a circle). A polished iterate replaces the candidate only
  when it is feasible and better, as in the reference;
* the degenerate cases of the reference, with the same reports: R_u identically zero
  (P12 = 0; unlike the reference, a tiny R_u with P12 != 0 is still searched), R_c
  identically zero (f stationary on the circle: 64 points of the circle stand for all), a
  vanishing objective (P = 0, reported by the caller as the same ValueError).

Dependency note: the dependency rule of docs/architecture.md lets the numerical packages import
numpy, scipy, the standard library and, for their compiled kernels only, numba (as
``tracking/_kernel.py`` does): it is pure computation (no I/O, no clocks, no messaging); its
only side effect is the on-disk cache of compiled machine code (``cache=True``, in
``__pycache__`` beside this file), which spares later processes the compilation (seconds, once
per machine and source version). numba keys that cache on this file only; the kernels here are
compiled with :func:`activesense._jit.kernel`, which adds the hash of ``_coeffs.py`` (and of
``activesense/_poly.py``, ``estimation/bernstein.py``) to the cache files' names, so a
regenerated ``_coeffs.py`` recompiles them instead of loading a stale cache.

References
----------
Dissertation (shared/seed), Chapter 2, Sections 2.4.1-2.4.3, Eqs. (2.11)-(2.34).
"""

from __future__ import annotations

import math

import numpy as np

from activesense import _poly
from activesense._jit import kernel
from activesense._poly import refine
from activesense.estimation import bernstein
from activesense.estimation.bernstein import bernstein_of_powers
from activesense.formation import _coeffs

# compiled in: _poly's functions, _coeffs' formulas and degrees, the constant _CB (see
# activesense._jit: a regenerated _coeffs.py gives new cache files, so no stale kernel)
_jit = kernel(_poly, bernstein, _coeffs)

#: status codes of :func:`ram_core`
OK, BAD_P, BAD_SLOT, BAD_SIGMA, VANISHING, NO_CANDIDATE = 0, 1, 2, 3, 4, 5
#: bits of the ``flags`` of :func:`ram_core`
NOTE_P12, NOTE_CIRCLE = 1, 2

_ZERO = 1e-12  # as solvers._ZERO
_T = 1.02  # chart half-width (|tan| or |cot|)
_NMAX = 8  # largest degree of the root isolation
_DEPTH = 40  # bisection depth (width 2 T / 2^40)
_ROOTS = 96  # root and seed buffer, both charts
_NEWTON = 4  # Newton polishing iterations (at most)
_CIRCLE_SAMPLES = 64  # as solvers._active_candidates
_BUF = 98 + 3 * _ROOTS + (_DEPTH + 2) * (_NMAX + 4)  # scratch of ram_core
#: offsets and degrees of zeta_2, zeta_1, zeta_0, gamma_3 .. gamma_0 in the 23 numbers
_OFF = np.array([0, 2, 5, 9, 11, 14, 18])
_DEG = np.array([1, 2, 3, 1, 2, 3, 4])
_NU = _coeffs.INACTIVE_CIRCLE_DEGREE  # 7
_NC = _coeffs.ACTIVE_CIRCLE_DEGREE  # 6

if max(_NU, _NC) > _NMAX or _NU > 7 or _NC > 8:  # the scratch layout of ram_core below
    raise RuntimeError(f"circle degrees {_NU}, {_NC} exceed the kernel's buffers")

_stationarity_forms = _jit(_coeffs.stationarity_forms)
_inactive_form_at = _jit(_coeffs.inactive_form_at)
_active_form_at = _jit(_coeffs.active_form_at)


def _samples(n: int):
    """Angles pi (k + 1/2) / (n + 1), k = 0..n; monomials c^j s^(m-j) there (m <= 4); V^-1.

    A form of degree n is fixed by its values at n + 1 directions of a half circle; V (the
    monomials of degree n at those angles) maps coefficients to values.
    """
    th = np.pi * (np.arange(n + 1) + 0.5) / (n + 1)
    c, s = np.cos(th), np.sin(th)
    E = np.zeros((5, n + 1, 5))
    for m in range(5):
        for j in range(m + 1):
            E[m, :, j] = c**j * s ** (m - j)
    V = c[:, None] ** np.arange(n + 1) * s[:, None] ** (n - np.arange(n + 1))
    return np.ascontiguousarray(c), np.ascontiguousarray(s), E, np.linalg.inv(V)


_CU, _SU, _EU, _VU = _samples(_NU)
_CC, _SC, _EC, _VC = _samples(_NC)


_CB = bernstein_of_powers(_NMAX)  # _CB[n, i, j]: see activesense.estimation.bernstein


# --- real roots of a polynomial on an interval -------------------------------------------


@_jit
def _extremum(p, n, lo, hi, x):
    """A zero of p' in [lo, hi] by Newton's method from x, kept in the interval (the local
    extremum of p where a pair of roots went complex)."""
    for _ in range(8):
        # p' and p'' by Horner
        d1 = n * p[n]
        d2 = 0.0
        for j in range(n - 1, 0, -1):
            d2 = d2 * x + d1
            d1 = d1 * x + j * p[j]
        if d2 == 0.0:
            break
        xn = min(max(x - d1 / d2, lo), hi)
        if abs(xn - x) <= 1e-15 * (1.0 + abs(x)):
            return xn
        x = xn
    return x


@_jit
def _sign_changes(c, n):
    """Sign changes of c[0..n] (zeros skipped), the first nonzero entry, and where the control
    polygon first crosses zero (fraction of the interval)."""
    v = 0
    first = 0.0
    last = 0.0
    ulast = 0.0
    ucross = 0.5
    for i in range(n + 1):
        ci = c[i]
        if ci != 0.0:
            ui = i / n
            if last != 0.0 and (ci > 0.0) != (last > 0.0):
                if v == 0:
                    ucross = ulast + (ui - ulast) * last / (last - ci)
                v += 1
            if first == 0.0:
                first = ci
            last = ci
            ulast = ui
    return v, first, ucross


@_jit
def real_roots(p, n, T, roots, nr, work, meta, tmp):
    """Append every real root of p (ascending, degree n <= 8) in [-T, T] to roots[nr:].

    Returns the new count. Seeds for near-double roots are appended too (module docstring).
    ``work`` (_DEPTH + 2, _NMAX + 1), ``meta`` (_DEPTH + 2, 3) and ``tmp`` (_NMAX + 1) are
    scratch arrays.
    """
    cap = roots.shape[0]
    pmax = 0.0
    for j in range(n + 1):
        pmax = max(pmax, abs(p[j]))
    if pmax == 0.0 or n == 0:
        return nr
    # Bernstein coefficients on [0, 1] of p(-T + 2 T u) = sum_j p_j T^j (2 u - 1)^j
    Tj = 1.0 / pmax
    for j in range(n + 1):
        tmp[j] = p[j] * Tj
        Tj *= T
    for i in range(n + 1):
        acc = 0.0
        for j in range(n + 1):
            acc += _CB[n, i, j] * tmp[j]
        work[0, i] = acc
    A = -T
    h = 2.0 * T
    tol = 4.0 * 2.2e-16 * T
    if work[0, 0] == 0.0 and nr < cap:
        roots[nr] = A
        nr += 1
    if work[0, n] == 0.0 and nr < cap:
        roots[nr] = T
        nr += 1
    meta[0, 0] = 0.0  # left end u0
    meta[0, 1] = 1.0  # width
    meta[0, 2] = 0.0  # depth
    top = 1
    while top > 0:
        top -= 1
        c = work[top]
        u0 = meta[top, 0]
        wdt = meta[top, 1]
        d = meta[top, 2]
        v, first, ucross = _sign_changes(c, n)
        if v == 0:
            continue
        lo = A + h * u0
        hi = A + h * (u0 + wdt)
        if v == 1:
            if nr < cap:
                roots[nr] = refine(p, n, lo, hi, first, lo + (hi - lo) * ucross, tol, False)
                nr += 1
            continue
        if d >= _DEPTH:  # (near-)multiple root: the objective is flat here
            if nr < cap:
                roots[nr] = 0.5 * (lo + hi)
                nr += 1
            continue
        # de Casteljau at 1/2: left half to row top + 1 (popped next), right half to row top
        imin = 0
        for i in range(n + 1):
            tmp[i] = c[i]
            if abs(c[i]) < abs(c[imin]):
                imin = i
        left = work[top + 1]
        left[0] = tmp[0]
        c[n] = tmp[n]
        for k in range(1, n + 1):
            for i in range(n - k + 1):
                tmp[i] = 0.5 * (tmp[i] + tmp[i + 1])
            left[k] = tmp[0]
            c[n - k] = tmp[n - k]
        mid_zero = c[0] == 0.0
        if mid_zero and nr < cap:  # a root exactly at the split, counted by neither half
            roots[nr] = A + h * (u0 + 0.5 * wdt)
            nr += 1
        vl = _sign_changes(left, n)[0]
        vr = _sign_changes(c, n)[0]
        if vl + vr + (1 if mid_zero else 0) < v and nr + 1 < cap:
            # a pair of complex roots is lost: near the real axis, only right above the split
            # (the halves' circles of Descartes' one-circle rule touch there), higher up
            # anywhere over the interval; seeds at the extremum of p from the split point and
            # from the smallest control point
            mid = A + h * (u0 + 0.5 * wdt)
            roots[nr] = _extremum(p, n, lo, hi, mid)
            roots[nr + 1] = _extremum(p, n, lo, hi, A + h * (u0 + wdt * imin / n))
            nr += 2
        meta[top, 0] = u0 + 0.5 * wdt
        meta[top, 1] = 0.5 * wdt
        meta[top, 2] = d + 1.0
        meta[top + 1, 0] = u0
        meta[top + 1, 1] = 0.5 * wdt
        meta[top + 1, 2] = d + 1.0
        top += 2
    return nr


@_jit
def _chart_directions(R, n, cs, ss, work, meta, tmp, poly, troots):
    """Unit directions (cs[i], ss[i]) of the real zeros of the form R (degree n) in both
    charts, one of each antipodal pair; returns how many."""
    m = 0
    for chart in range(2):
        for j in range(n + 1):
            # chart 0: R / c^n = sum_k R_k t^(n-k), t = s / c; chart 1: R / s^n, t = c / s
            poly[j] = R[n - j] if chart == 0 else R[j]
        nt = real_roots(poly, n, _T, troots, 0, work, meta, tmp)
        for i in range(nt):
            t = troots[i]
            inv = 1.0 / math.sqrt(1.0 + t * t)
            if m < cs.shape[0]:
                cs[m] = inv if chart == 0 else t * inv
                ss[m] = t * inv if chart == 0 else inv
                m += 1
    return m


# --- the objective ----------------------------------------------------------------------


@_jit
def _objective(S, d0sq, sb2, x, y):
    """f_beta of Eq. (2.13) at p = (x, y), as problem.objective."""
    d2 = x * x + y * y
    h0 = -y / d2
    h1 = x / d2
    ph0 = h0 * S[0, 0] + h1 * S[1, 0] - S[2, 0]
    ph1 = h0 * S[0, 1] + h1 * S[1, 1] - S[2, 1]
    ph2 = h0 * S[0, 2] + h1 * S[1, 2] - S[2, 2]
    num = ph0 * ph0 + ph1 * ph1 + d0sq * ph2 * ph2
    den = h0 * ph0 + h1 * ph1 - ph2 + sb2
    return -num / den


@_jit
def _q_derivatives(a, b, S, M, sb2):
    """q = N / D = -f in w-coordinates (h = [a, b, -1]), its gradient and Hessian in (a, b).

    N = h^T M h with M = P W^2 P, D = h^T P h + sigma_beta^2 (Eq. 2.13).
    """
    m0 = M[0, 0] * a + M[0, 1] * b - M[0, 2]
    m1 = M[1, 0] * a + M[1, 1] * b - M[1, 2]
    m2 = M[2, 0] * a + M[2, 1] * b - M[2, 2]
    s0 = S[0, 0] * a + S[0, 1] * b - S[0, 2]
    s1 = S[1, 0] * a + S[1, 1] * b - S[1, 2]
    s2 = S[2, 0] * a + S[2, 1] * b - S[2, 2]
    N = a * m0 + b * m1 - m2
    D = a * s0 + b * s1 - s2 + sb2
    q = N / D
    Na, Nb, Da, Db = 2.0 * m0, 2.0 * m1, 2.0 * s0, 2.0 * s1
    qa = (Na - q * Da) / D
    qb = (Nb - q * Db) / D
    qaa = (2.0 * M[0, 0] - q * 2.0 * S[0, 0] - 2.0 * qa * Da) / D
    qab = (2.0 * M[0, 1] - q * 2.0 * S[0, 1] - qa * Db - qb * Da) / D
    qbb = (2.0 * M[1, 1] - q * 2.0 * S[1, 1] - 2.0 * qb * Db) / D
    return qa, qb, qaa, qab, qbb


# --- Newton polishing ---------------------------------------------------------------------


@_jit
def _polish_interior(S, M, d0, sb2, X0, Y0, r_feas, x, y, f):
    """Newton on grad f = 0 from (x, y) in w = 1/z; the best feasible iterate and its f."""
    d0sq = d0 * d0
    d2 = x * x + y * y
    a = -y / d2
    b = x / d2
    for _ in range(_NEWTON):
        qa, qb, qaa, qab, qbb = _q_derivatives(a, b, S, M, sb2)
        det = qaa * qbb - qab * qab
        sa = -(qbb * qa - qab * qb) / det
        sb = -(qaa * qb - qab * qa) / det
        if not (math.isfinite(sa) and math.isfinite(sb)):
            break
        # Newton is local: a step longer than a tenth of the slot distance is not taken
        # (|dz| = |dw| |z|^2 to first order)
        if math.hypot(sa, sb) >= 0.1 * d0 * (a * a + b * b):
            break
        a += sa
        b += sb
        ww = a * a + b * b
        X = b / ww
        Y = -a / ww
        if math.hypot(X - X0, Y - Y0) <= r_feas:
            fn = _objective(S, d0sq, sb2, X, Y)
            if fn < f:
                x, y, f = X, Y, fn
        if math.hypot(sa, sb) <= 1e-15 * math.hypot(a, b):
            break
    return x, y, f


@_jit
def _polish_circle(S, M, d0, sb2, X0, Y0, r, r_feas, x, y, f):
    """Newton on df/dpsi = 0 along the circle from (x, y), in w = 1/z; best iterate, its f.

    The circle |z - p0| = r maps to the circle of centre conj(p0) / (d0^2 - r^2) and radius
    r / (d0^2 - r^2): w = centre + rw [cos psi, sin psi] in (Re w, Im w).
    """
    d0sq = d0 * d0
    den = d0sq - r * r
    cb = X0 / den
    ca = -Y0 / den
    rw = r / den
    d2 = x * x + y * y
    psi = math.atan2(-y / d2 - ca, x / d2 - cb)
    for _ in range(_NEWTON):
        cp = math.cos(psi)
        sp = math.sin(psi)
        qa, qb, qaa, qab, qbb = _q_derivatives(ca + rw * sp, cb + rw * cp, S, M, sb2)
        da = rw * cp  # d a / d psi
        db = -rw * sp  # d b / d psi
        g1 = qa * da + qb * db
        g2 = qaa * da * da + 2.0 * qab * da * db + qbb * db * db - qa * rw * sp - qb * rw * cp
        stp = g1 / g2
        if not (math.isfinite(stp) and abs(stp) < 0.2):
            break
        psi -= stp
        b = cb + rw * math.cos(psi)
        a = ca + rw * math.sin(psi)
        ww = a * a + b * b
        ox = b / ww - X0
        oy = -a / ww - Y0
        nrm = math.hypot(ox, oy)
        if nrm > 0.0:
            # back onto the circle exactly
            X = X0 + ox * (r / nrm)
            Y = Y0 + oy * (r / nrm)
            if math.hypot(X - X0, Y - Y0) <= r_feas:
                fn = _objective(S, d0sq, sb2, X, Y)
                if fn < f:
                    x, y, f = X, Y, fn
        if abs(stp) <= 1e-15:
            break
    return x, y, f


# --- the solver ---------------------------------------------------------------------------


@_jit
def _cov_ok(P):
    """problem._check_cov's conditions; True only where that check passes."""
    amax = 0.0
    dmax = 0.0
    for i in range(3):
        for j in range(3):
            if not math.isfinite(P[i, j]):
                return False
            amax = max(amax, abs(P[i, j]))
            dmax = max(dmax, abs(P[i, j] - P[j, i]))
    if dmax > 1e-9 * max(1e-3, amax):
        return False
    # the reference accepts lambda_min >= -1e-12 max(1, lambda_max); P + tau I with
    # tau = 1e-12 max(1, max diag) / 2 <= that bound is positive definite only if it does
    s00 = P[0, 0]
    s11 = P[1, 1]
    s22 = P[2, 2]
    s01 = 0.5 * (P[0, 1] + P[1, 0])
    s02 = 0.5 * (P[0, 2] + P[2, 0])
    s12 = 0.5 * (P[1, 2] + P[2, 1])
    tau = 0.5e-12 * max(1.0, max(s00, max(s11, s22)))
    d1 = s00 + tau
    if not d1 > 0.0:
        return False
    l10 = s01 / d1
    l20 = s02 / d1
    d2 = s11 + tau - l10 * s01
    if not d2 > 0.0:
        return False
    e21 = s12 - l20 * s01
    d3 = s22 + tau - l20 * s02 - e21 * e21 / d2
    return d3 > 0.0


@_jit
def _quadratic_roots(a, b, c):
    """Both roots of a x^2 + b x + c as solvers._quadratic_roots (nan for a missing one)."""
    scale = max(max(abs(a), abs(b)), abs(c))
    if scale == 0.0:
        scale = 1.0
    a, b, c = a / scale, b / scale, c / scale
    sq = math.sqrt(max(b * b - 4.0 * a * c, 0.0))
    qq = -0.5 * (b + (sq if b >= 0.0 else -sq))
    if abs(a) <= 1e-14:
        return -c / b, math.nan
    return qq / a, c / qq


@_jit
def _form_at(z, k, c, s):
    """Form k of the 23 numbers z (zeta_2 .. gamma_0) at the direction (c, s)."""
    off = _OFF[k]
    m = _DEG[k]
    acc = 0.0
    cj = 1.0
    for j in range(m + 1):
        sp = 1.0
        for _ in range(m - j):
            sp *= s
        acc += z[off + j] * cj * sp
        cj *= c
    return acc


@_jit
def _form_sample(z, k, E, i):
    """Form k of z at sample angle i of the table E (see _samples)."""
    off = _OFF[k]
    m = _DEG[k]
    acc = 0.0
    for j in range(m + 1):
        acc += z[off + j] * E[m, i, j]
    return acc


@_jit
def _circle_factor_max(R, n):
    """max |coefficient| of (c^2 + s^2)^2 R, R a form of degree n (the reference's zero test
    looks at the resultant with that factor)."""
    out = 0.0
    for j in range(n + 5):
        acc = 0.0
        if j <= n:
            acc += R[j]
        if 2 <= j <= n + 2:
            acc += 2.0 * R[j - 2]
        if 4 <= j:
            acc += R[j - 4]
        out = max(out, abs(acc))
    return out


@_jit
def circle_resultants(z, x0, y0, q, Ru, Rc, vals):
    """R_u (Eq. 2.23) and R_c (Eqs. 2.29-2.31) on the unit circle, into Ru (8,) and Rc (7,).

    Both divided by their exact factor (c^2 + s^2)^2: the forms of degree 7 and 6 equal to
    them on the circle (coefficient k of c^k s^(n-k)), interpolated from their values at 8 and
    7 fixed angles. z: the 23 numbers of zeta_2 .. gamma_0; (x0, y0), q = x0^2 + y0^2 - rr^2:
    the disk in units of d0. ``vals`` (>= 8,) is scratch.
    """
    for i in range(_NU + 1):
        vals[i] = _inactive_form_at(
            _form_sample(z, 0, _EU, i),
            _form_sample(z, 1, _EU, i),
            _form_sample(z, 2, _EU, i),
            _form_sample(z, 3, _EU, i),
            _form_sample(z, 4, _EU, i),
            _form_sample(z, 5, _EU, i),
            _form_sample(z, 6, _EU, i),
        )
    for i in range(_NU + 1):
        acc = 0.0
        for j in range(_NU + 1):
            acc += _VU[i, j] * vals[j]
        Ru[i] = acc
    for i in range(_NC + 1):
        c = _CC[i]
        s = _SC[i]
        z2 = _form_sample(z, 0, _EC, i)
        z1 = _form_sample(z, 1, _EC, i)
        z0 = _form_sample(z, 2, _EC, i)
        g3 = _form_sample(z, 3, _EC, i)
        g2 = _form_sample(z, 4, _EC, i)
        g1 = _form_sample(z, 5, _EC, i)
        g0 = _form_sample(z, 6, _EC, i)
        w = x0 * s - y0 * c
        p1 = -2.0 * (x0 * c + y0 * s)
        # Q = (d g / d theta) F_d - (d g / d d) F_theta, Eq. (2.29), by powers of d
        Q4 = -2.0 * g3
        Q3 = 2.0 * w * z2 - 2.0 * g2 - p1 * g3
        Q2 = 2.0 * w * z1 - 2.0 * g1 - p1 * g2
        Q1 = 2.0 * w * z0 - 2.0 * g0 - p1 * g1
        Q0 = -p1 * g0
        vals[i] = _active_form_at(Q4, Q3, Q2, Q1, Q0, p1, q)
    for i in range(_NC + 1):
        acc = 0.0
        for j in range(_NC + 1):
            acc += _VC[i, j] * vals[j]
        Rc[i] = acc


@_jit
def ram_core(P, p0, r, sigma_beta, check):
    """RAM for P (3, 3), p0 (2,), r, sigma_beta (metres, rad); see the module docstring.

    Returns
    -------
    status : int
        OK, or BAD_P / BAD_SLOT / BAD_SIGMA (``check`` on: an input the reference refuses, or
        a borderline one), VANISHING (P gives f = 0), NO_CANDIDATE (not expected).
    px, py, f : float
        The minimiser (metres) and f_beta there (Eq. 2.13).
    active : bool
        Minimiser from the active case (on the circle).
    n_inactive, n_active : int
        Candidates of the inactive case inside the disk, of the active case.
    flags : int
        NOTE_P12 | NOTE_CIRCLE, the degenerate cases met (as RamResult.degenerate).
    """
    nan = math.nan
    if check:
        if not _cov_ok(P):
            return BAD_P, nan, nan, nan, False, 0, 0, 0
        if not (math.isfinite(p0[0]) and math.isfinite(p0[1])):
            return BAD_SLOT, nan, nan, nan, False, 0, 0, 0
        if not (math.isfinite(r) and r > 0.0 and r < math.hypot(p0[0], p0[1])):
            return BAD_SLOT, nan, nan, nan, False, 0, 0, 0
        if not (math.isfinite(sigma_beta) and sigma_beta > 0.0):
            return BAD_SIGMA, nan, nan, nan, False, 0, 0, 0
    # one scratch allocation, cut into views
    buf = np.empty(_BUF)
    S = buf[0:9].reshape((3, 3))
    M = buf[9:18].reshape((3, 3))
    uv = buf[18:30]
    z = buf[30:53]
    vals = buf[53:62]
    Ru = buf[62 : 63 + _NU]
    Rc = buf[71 : 72 + _NC]
    tmp = buf[80:89]
    poly = buf[89:98]
    troots = buf[98 : 98 + _ROOTS]
    cs = buf[98 + _ROOTS : 98 + 2 * _ROOTS]
    ss = buf[98 + 2 * _ROOTS : 98 + 3 * _ROOTS]
    o = 98 + 3 * _ROOTS
    work = buf[o : o + (_DEPTH + 2) * (_NMAX + 1)].reshape((_DEPTH + 2, _NMAX + 1))
    o += (_DEPTH + 2) * (_NMAX + 1)
    meta = buf[o : o + (_DEPTH + 2) * 3].reshape((_DEPTH + 2, 3))
    for i in range(3):
        for j in range(3):
            S[i, j] = 0.5 * (P[i, j] + P[j, i])
    X0 = p0[0]
    Y0 = p0[1]
    d0 = math.hypot(X0, Y0)
    d0sq = d0 * d0
    sb2 = sigma_beta * sigma_beta

    # Eq. (2.14) in units of d0, u- and v-parts scaled to max 1 (solvers._normalised)
    uv[0] = S[0, 0] * S[0, 0] + S[0, 1] * S[1, 0] + d0sq * (S[0, 2] * S[0, 2])
    uv[1] = S[0, 0] * S[0, 1] + S[0, 1] * S[1, 1] + d0sq * (S[0, 2] * S[1, 2])
    uv[2] = S[1, 0] * S[0, 1] + S[1, 1] * S[1, 1] + d0sq * (S[1, 2] * S[1, 2])
    uv[3] = -((S[0, 0] + d0sq * S[2, 2]) * S[0, 2] + S[0, 1] * S[1, 2]) * d0
    uv[4] = -(S[1, 0] * S[0, 2] + (S[1, 1] + d0sq * S[2, 2]) * S[1, 2]) * d0
    uv[5] = (S[0, 2] * S[0, 2] + S[1, 2] * S[1, 2] + d0sq * S[2, 2] * S[2, 2]) * d0 * d0
    uv[6] = S[0, 0]
    uv[7] = S[0, 1]
    uv[8] = S[1, 1]
    uv[9] = -S[0, 2] * d0
    uv[10] = -S[1, 2] * d0
    uv[11] = (S[2, 2] + sb2) * d0 * d0
    su = 0.0
    sv = 0.0
    for k in range(6):
        su = max(su, abs(uv[k]))
        sv = max(sv, abs(uv[6 + k]))
    if su == 0.0 or sv == 0.0:
        return VANISHING, nan, nan, nan, False, 0, 0, 0
    for k in range(6):
        uv[k] /= su
        uv[6 + k] /= sv
    zt = _stationarity_forms(
        uv[0], uv[1], uv[2], uv[3], uv[4], uv[5], uv[6], uv[7], uv[8], uv[9], uv[10], uv[11]
    )
    zscale = 0.0
    for k in range(23):
        z[k] = zt[k]
        zscale = max(zscale, abs(zt[k]))
    x0 = X0 / d0
    y0 = Y0 / d0
    rr = r / d0
    q = x0 * x0 + y0 * y0 - rr * rr

    # R_u and R_c on the unit circle: values at fixed angles, then coefficients
    circle_resultants(z, x0, y0, q, Ru, Rc, vals)
    pmax = 0.0
    for i in range(3):
        for j in range(3):
            pmax = max(pmax, abs(S[i, j]))
    p12_zero = max(abs(S[0, 2]), abs(S[1, 2])) <= _ZERO * max(1.0, pmax)
    # R_u vanishes identically for P12 = 0 only; with P12 != 0 a tiny R_u (near-singular P
    # makes it tiny, e.g. 1e-13 zscale^5, yet accurate enough to seed Newton) is searched,
    # where the reference skips it: more candidates, never a worse result
    in_zero = p12_zero and _circle_factor_max(Ru, _NU) <= _ZERO * zscale**5
    ac_zero = _circle_factor_max(Rc, _NC) <= _ZERO * zscale**2

    in_f = math.inf  # best inactive candidate
    in_x = nan
    in_y = nan
    ac_f = math.inf  # best active candidate
    ac_x = nan
    ac_y = nan
    r_feas = r * (1.0 + 1e-12)

    # inactive case, Section 2.4.1: F_d = 0 along each critical direction of R_u
    n_raw = 0
    n_in = 0
    if not in_zero:
        m = _chart_directions(Ru, _NU, cs, ss, work, meta, tmp, poly, troots)
        for i in range(m):
            c = cs[i]
            s = ss[i]
            r1, r2 = _quadratic_roots(
                _form_at(z, 0, c, s), _form_at(z, 1, c, s), _form_at(z, 2, c, s)
            )
            for k in range(2):
                dd = r1 if k == 0 else r2
                px = dd * c
                py = dd * s
                if not (math.isfinite(px) and math.isfinite(py)):
                    continue
                n_raw += 1
                X = px * d0
                Y = py * d0
                if math.hypot(X - X0, Y - Y0) > r_feas:
                    continue
                f = _objective(S, d0sq, sb2, X, Y)
                if not math.isfinite(f):
                    continue
                n_in += 1
                if f < in_f:
                    in_f, in_x, in_y = f, X, Y
    flags = 0
    if n_raw == 0 and p12_zero:
        flags |= NOTE_P12

    # active case, Section 2.4.2: g = 0 along each critical direction of R_c
    n_ac = 0
    if ac_zero:
        flags |= NOTE_CIRCLE
        step = 2.0 * math.pi / _CIRCLE_SAMPLES
        for k in range(_CIRCLE_SAMPLES):
            phi = k * step
            X = (x0 + rr * math.cos(phi)) * d0
            Y = (y0 + rr * math.sin(phi)) * d0
            n_ac += 1
            f = _objective(S, d0sq, sb2, X, Y)
            if f < ac_f:
                ac_f, ac_x, ac_y = f, X, Y
    else:
        m = _chart_directions(Rc, _NC, cs, ss, work, meta, tmp, poly, troots)
        for i in range(m):
            c = cs[i]
            s = ss[i]
            mm = x0 * c + y0 * s  # g = d^2 - 2 d m + q = 0, Eq. (2.28)
            disc = mm * mm - q
            if disc < -1e-9:
                continue
            sq = math.sqrt(max(disc, 0.0))
            for k in range(2):
                dd = mm + sq if k == 0 else mm - sq
                ox = dd * c - x0
                oy = dd * s - y0
                nrm = math.hypot(ox, oy)
                if not nrm > 0.0:
                    continue
                # back onto the circle exactly (the roots carry rounding errors)
                X = (x0 + ox * (rr / nrm)) * d0
                Y = (y0 + oy * (rr / nrm)) * d0
                n_ac += 1
                f = _objective(S, d0sq, sb2, X, Y)
                if f < ac_f:
                    ac_f, ac_x, ac_y = f, X, Y
    if not min(in_f, ac_f) < math.inf:
        return NO_CANDIDATE, nan, nan, nan, False, n_in, n_ac, flags

    # Newton polishing of the best candidate of each case, then the smaller value (inactive
    # first on a tie, as the reference's argmin)
    wsq = (1.0, 1.0, d0sq)  # W^2
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += S[i, k] * wsq[k] * S[k, j]
            M[i, j] = acc
    if in_f < math.inf:
        in_x, in_y, in_f = _polish_interior(S, M, d0, sb2, X0, Y0, r_feas, in_x, in_y, in_f)
    if ac_f < math.inf:
        ac_x, ac_y, ac_f = _polish_circle(S, M, d0, sb2, X0, Y0, r, r_feas, ac_x, ac_y, ac_f)
    if ac_f < in_f:
        return OK, ac_x, ac_y, ac_f, True, n_in, n_ac, flags
    return OK, in_x, in_y, in_f, False, n_in, n_ac, flags
