"""Derive, once and symbolically, the univariate polynomials of Section 2.4 (Eqs. 2.21-2.34).

Run from the repository root (sympy is needed here only, never at run time)::

    python activesense/formation/_gen/derive.py

It writes ``activesense/formation/_coeffs.py`` (then ``ruff format``s it), plain Python:

``stationarity_forms(Au11, Au12, Au22, bu1, bu2, cu, Av11, Av12, Av22, bv1, bv2, cv)``
    the coefficients of zeta_2, zeta_1, zeta_0 of F_d (Eq. 2.21) and gamma_3 ... gamma_0 of
    F_theta (Eq. 2.22) as binary forms in (c, s) = (cos theta, sin theta): zeta_i has degree
    3 - i, gamma_j degree 4 - j, 23 numbers in all (coefficient of c^k s^(deg-k), k = 0..deg).
    Common subexpressions eliminated.
``inactive_form(z2, z1, z0, g3, g2, g1, g0, mul=convolve)``
    R_u = Res(F_d, F_theta; d) of Eq. (2.23): the 5 x 5 Sylvester determinant, expanded (13
    terms) with forms as arrays; a form of degree 11.
``active_form(Q4, Q3, Q2, Q1, Q0, p1, q2, mul=convolve)``
    Res(g, Q; d) of Eqs. (2.30)-(2.31) for g = d^2 + p1 d + q2 (Eq. 2.28 with q homogenised on
    the circle as q (c^2 + s^2)) and Q = sum Q_i d^i (Eq. 2.29); a form of degree 10.

With ``mul=numpy.multiply`` the same two formulas evaluate the resultants pointwise from the
forms' values at sample angles (what the numpy reference does).

``inactive_form_at(z2, ..., g0)``, ``active_form_at(Q4, ..., q2)``
    the same two formulas with products written ``*``: the resultants' values at one angle
    from the forms' values there, plain scalar arithmetic that the compiled kernel
    (``formation/_kernel.py``) compiles with numba as it stands.

Facts checked here in exact rational arithmetic on random instances (and written out as
INACTIVE_SIGMA_DEGREE, ACTIVE_SIGMA_DEGREE): eliminating cos with cos^2 = 1 - sin^2 (Eq. 2.25)
gives polynomials even in sin, i.e. in sigma = sin^2 theta, whose degree for the coefficients
that Eq. (2.14) actually produces is 7 (Eq. 2.26; R_u carries the exact factor
(c^2 + s^2)^2, so delta_8 = ... = delta_11 = 0) and 6 (Eq. 2.34); the dissertation's 11 and 8
count arbitrary zeta_i, gamma_j. Both R_u and R_c are divisible by (c^2 + s^2)^2 exactly (also
checked here): on the unit circle they are forms of degree 7 and 6 (INACTIVE_CIRCLE_DEGREE,
ACTIVE_CIRCLE_DEGREE), which the compiled kernel interpolates from 8 and 7 values.

References
----------
Dissertation (shared/seed), Chapter 2, Section 2.4, Eqs. (2.14), (2.20)-(2.34).
"""

# ruff: noqa: E501  (generated text and progress messages)

from __future__ import annotations

import random
import subprocess
import sys
import time
from pathlib import Path

import sympy as sp

HERE = Path(__file__).resolve().parent
OUT = HERE.parent / "_coeffs.py"

c, s, d = sp.symbols("c s d")
x0, y0, q = sp.symbols("x0 y0 q")
PARAM_NAMES = "Au11 Au12 Au22 bu1 bu2 cu Av11 Av12 Av22 bv1 bv2 cv".split()
PARAMS = sp.symbols(" ".join(PARAM_NAMES))
DEGREES = {"z2": 1, "z1": 2, "z0": 3, "g3": 1, "g2": 2, "g1": 3, "g0": 4}
Z = {k: sp.symbols(f"{k}_0:{deg + 1}") for k, deg in DEGREES.items()}
ZFLAT = [sym for k in DEGREES for sym in Z[k]]


def theta_derivative(expr):
    """d/dtheta of a polynomial in (c, s) = (cos(theta), sin(theta))."""
    return sp.diff(expr, c) * (-s) + sp.diff(expr, s) * c


def stationarity(params):
    """F_d and F_theta of Eqs. (2.21)-(2.22) from f = -u / v of Eq. (2.14).

    F_d = (u_d v - u v_d) / 2 and F_theta = (u_theta v - u v_theta) / 2: the dissertation's
    expressions up to one common sign (grad f = -2 [F_d, F_theta] / v^2 there, +2 here).
    """
    Au11, Au12, Au22, bu1, bu2, cu, Av11, Av12, Av22, bv1, bv2, cv = params
    a1, a2 = -s, c  # alpha = [-sin, cos]
    u = cu * d**2 + 2 * (bu1 * a1 + bu2 * a2) * d + Au11 * a1**2 + 2 * Au12 * a1 * a2 + Au22 * a2**2
    v = cv * d**2 + 2 * (bv1 * a1 + bv2 * a2) * d + Av11 * a1**2 + 2 * Av12 * a1 * a2 + Av22 * a2**2
    Fd = sp.expand((sp.diff(u, d) * v - u * sp.diff(v, d)) / 2)
    Ft = sp.expand((theta_derivative(u) * v - u * theta_derivative(v)) / 2)
    return Fd, Ft


def form_coeffs(expr, deg):
    poly = sp.Poly(expr, c, s)
    out = [sp.expand(poly.coeff_monomial(c**k * s ** (deg - k))) for k in range(deg + 1)]
    if sp.expand(expr - sum(o * c**k * s ** (deg - k) for k, o in enumerate(out))) != 0:
        raise RuntimeError(f"not a form of degree {deg}: {expr}")
    return out


def stationarity_coeffs(params):
    """The 23 coefficients of zeta_i and gamma_j, in the order of ZFLAT."""
    Fd, Ft = stationarity(params)
    pd, pt = sp.Poly(Fd, d), sp.Poly(Ft, d)
    out = []
    for k, deg in DEGREES.items():
        poly = pd if k[0] == "z" else pt
        out += form_coeffs(poly.coeff_monomial(d ** int(k[1])), deg)
    return out


def generic_forms():
    return {
        k: sum(Z[k][i] * c**i * s ** (deg - i) for i in range(deg + 1))
        for k, deg in DEGREES.items()
    }


def inactive_resultant(forms):
    """R_u(c, s): det of the 5 x 5 Sylvester matrix of Section 2.4.1."""
    z2, z1, z0 = forms["z2"], forms["z1"], forms["z0"]
    g3, g2, g1, g0 = forms["g3"], forms["g2"], forms["g1"], forms["g0"]
    M = sp.Matrix(
        [
            [z2, z1, z0, 0, 0],
            [0, z2, z1, z0, 0],
            [0, 0, z2, z1, z0],
            [g3, g2, g1, g0, 0],
            [0, g3, g2, g1, g0],
        ]
    )
    A, B, C, D, E, F, G = sp.symbols("A B C D E F G")
    generic = sp.Matrix(
        [[A, B, C, 0, 0], [0, A, B, C, 0], [0, 0, A, B, C], [D, E, F, G, 0], [0, D, E, F, G]]
    ).det()
    del M
    return sp.expand(
        generic.subs({A: z2, B: z1, C: z0, D: g3, E: g2, F: g1, G: g0}, simultaneous=True)
    )


def active_resultant(forms):
    """R_c(c, s) = Res(Q, g; d), Eqs. (2.29)-(2.31)."""
    Fd = forms["z2"] * d**2 + forms["z1"] * d + forms["z0"]
    Ft = forms["g3"] * d**3 + forms["g2"] * d**2 + forms["g1"] * d + forms["g0"]
    g = d**2 - 2 * d * (x0 * c + y0 * s) + q  # Eq. (2.15) in polar form
    # (J grad g)^T (grad f + lambda grad g) = 0 eliminates lambda, Eq. (2.29); the positive
    # factor 2 / v^2 of grad f is dropped.
    Q = sp.expand(theta_derivative(g) * Fd - sp.diff(g, d) * Ft)
    rem = sp.rem(sp.Poly(Q, d), sp.Poly(g, d))
    A, B = rem.coeff_monomial(d), rem.coeff_monomial(1)
    p1 = -2 * (x0 * c + y0 * s)
    # g = d^2 + p1 d + q is monic: Res(g, A d + B) = A^2 q - A B p1 + B^2 = Q(d1) Q(d2).
    return sp.expand(A**2 * q - A * B * p1 + B**2)


def sigma_polynomial(expr):
    """Eliminate c from expr(c, s) and c^2 + s^2 - 1 (Eq. 2.25); returns a Poly in s."""
    red = sp.Poly(sp.rem(sp.Poly(expr, c), sp.Poly(c**2 + s**2 - 1, c)).as_expr(), c)
    O, E = red.coeff_monomial(c), red.coeff_monomial(1)
    return sp.Poly(sp.expand(E**2 - (1 - s**2) * O**2), s)


def circle_degree(expr, deg):
    """Degree of the form expr(c, s) of degree deg once every factor c^2 + s^2 is divided out."""
    t = sp.symbols("t")
    if not sp.Poly(expr, c, s).is_homogeneous or sp.Poly(expr, c, s).total_degree() != deg:
        raise RuntimeError(f"not a form of degree {deg}")
    poly = sp.Poly(sp.expand(expr.subs({c: 1, s: t})), t)  # dehomogenised: c^2 + s^2 -> 1 + t^2
    k = 0
    while True:
        quo, rem = sp.div(poly, sp.Poly(1 + t**2, t))
        if not rem.is_zero:
            return deg - 2 * k
        poly, k = quo, k + 1


def structural_degrees(ri_expr, rc_expr, trials=3):
    """Degrees in sigma of Eqs. (2.26) and (2.34) for the coefficients of Eq. (2.14), exactly,
    and the degrees of R_u, R_c on the unit circle (factors c^2 + s^2 divided out)."""
    rnd = random.Random(7)
    out = []
    circ = []
    for _ in range(trials):
        vals = {p: sp.Rational(rnd.randint(-90, 90), rnd.randint(1, 20)) for p in PARAMS}
        zvals = dict(zip(ZFLAT, [e.subs(vals) for e in stationarity_coeffs(PARAMS)], strict=True))
        geo = {
            x0: sp.Rational(rnd.randint(-9, 9), 4),
            y0: sp.Rational(rnd.randint(1, 9), 4),
            q: sp.Rational(rnd.randint(1, 9), 3),
        }
        Su = sigma_polynomial(ri_expr.subs(zvals))
        Sc = sigma_polynomial(rc_expr.subs(zvals).subs(geo))
        for S in (Su, Sc):
            odd = [S.coeff_monomial(s**k) for k in range(1, S.degree() + 1, 2)]
            if any(o != 0 for o in odd):
                raise RuntimeError("odd power of sin in the eliminated polynomial")
        out.append((Su.degree() // 2, Sc.degree() // 2))
        circ.append(
            (
                circle_degree(ri_expr.subs(zvals), 11),
                # as the run time does: g homogenised on the circle, q -> q (c^2 + s^2)
                circle_degree(rc_expr.subs(zvals).subs(q, q * (c**2 + s**2)).subs(geo), 10),
            )
        )
    return (
        max(o[0] for o in out),
        max(o[1] for o in out),
        max(o[0] for o in circ),
        max(o[1] for o in circ),
    )


def emit(name, args, exprs, doc):
    subs, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("t"), optimizations="basic")
    lines = [f"def {name}({', '.join(args)}):", f'    """{doc}"""']
    for sym, ex in subs:
        lines.append(f"    {sym} = {sp.pycode(ex)}")
    lines.append("    return (")
    for ex in reduced:
        lines.append(f"        {sp.pycode(ex)},")
    lines.append("    )")
    return "\n".join(lines)


def form_code(expr, scalar=False) -> str:
    """Python for an expression whose symbols stand for binary forms (numpy coefficient arrays,
    index k = power of cos): products are convolutions ``_m``, sums of equal-degree forms are
    array sums, integer factors scale. ``mul`` defaults to numpy.convolve (coefficients); with
    numpy.multiply the same code evaluates the resultant pointwise from the forms' values at
    sample angles. ``scalar``: products as ``*`` instead (values at one angle)."""

    def mul(a, b):
        return f"({a} * {b})" if scalar else f"mul({a}, {b})"

    if expr.is_Symbol:
        return str(expr)
    if expr.is_Integer:
        raise RuntimeError("bare number in a form expression")
    if expr.is_Add:
        return "(" + " + ".join(form_code(a, scalar) for a in expr.args) + ")"
    if expr.is_Pow:
        base, e = expr.args
        out = form_code(base, scalar)
        for _ in range(int(e) - 1):
            out = mul(out, form_code(base, scalar))
        return out
    if expr.is_Mul:
        coef, rest = expr.as_coeff_Mul()
        factors = sp.Mul.make_args(rest)
        out = form_code(factors[0], scalar)
        for f in factors[1:]:
            out = mul(out, form_code(f, scalar))
        if coef != 1:
            out = f"{sp.pycode(coef)} * {out}"
        return out
    raise RuntimeError(f"unexpected node {expr!r}")


def emit_forms(name, args, expr, doc, scalar=False):
    subs, (reduced,) = sp.cse([expr], symbols=sp.numbered_symbols("f"), optimizations="basic")
    sig = ", ".join(args) if scalar else f"{', '.join(args)}, mul=_m"
    lines = [f"def {name}({sig}):", f'    """{doc}"""']
    for sym, ex in subs:
        lines.append(f"    {sym} = {form_code(ex, scalar)}")
    lines.append(f"    return {form_code(reduced, scalar)}")
    return "\n".join(lines)


def generic_inactive():
    """Res(F_d, F_theta; d) for symbolic zeta_i, gamma_j: the 5 x 5 Sylvester determinant."""
    z2, z1, z0, g3, g2, g1, g0 = sp.symbols("z2 z1 z0 g3 g2 g1 g0")
    M = sp.Matrix(
        [
            [z2, z1, z0, 0, 0],
            [0, z2, z1, z0, 0],
            [0, 0, z2, z1, z0],
            [g3, g2, g1, g0, 0],
            [0, g3, g2, g1, g0],
        ]
    )
    return ["z2", "z1", "z0", "g3", "g2", "g1", "g0"], sp.expand(M.det())


def generic_active():
    """Res(g, Q; d) for g = d^2 + p1 d + q2 and Q = Q4 d^4 + ... + Q0, symbolic (Eq. 2.30-2.31)."""
    Q4, Q3, Q2, Q1, Q0, p1, q2 = sp.symbols("Q4 Q3 Q2 Q1 Q0 p1 q2")
    g = d**2 + p1 * d + q2
    Q = Q4 * d**4 + Q3 * d**3 + Q2 * d**2 + Q1 * d + Q0
    return ["Q4", "Q3", "Q2", "Q1", "Q0", "p1", "q2"], sp.expand(sp.resultant(g, Q, d))


def main() -> int:
    t0 = time.time()
    zc = stationarity_coeffs(PARAMS)
    ia, iexpr = generic_inactive()
    aa, aexpr = generic_active()
    print(
        f"generic resultants: {len(iexpr.args)} and {len(aexpr.args)} terms ({time.time() - t0:.1f} s)"
    )
    forms = generic_forms()
    di, da, ci, ca = structural_degrees(inactive_resultant(forms), active_resultant(forms))
    print(
        f"degrees in sigma = sin^2: inactive {di} (Eq. 2.26 counts 11), active {da} (Eq. 2.34 counts 8)"
    )
    print(f"degrees on the unit circle ((c^2 + s^2) divided out): inactive {ci}, active {ca}")
    header = (
        '"""GENERATED by activesense/formation/_gen/derive.py -- do not edit by hand.\n\n'
        "Binary forms in (c, s) = (cos theta, sin theta) are numpy arrays a with a[k] the coefficient\n"
        "of c^k s^(n-k); their product is a convolution (mul=numpy.multiply evaluates the same\n"
        "formulas pointwise on values at sample angles). stationarity_forms gives zeta_i, gamma_j of\n"
        "Eqs. (2.21)-(2.22); inactive_form is R_u = Res(F_d, F_theta; d) of Eq. (2.23), a form of\n"
        "degree 11; active_form is Res(g, Q; d) of Eqs. (2.29)-(2.31) with g homogenised on the\n"
        "circle (q -> q (c^2 + s^2)), a form of degree 10. inactive_form_at and active_form_at are the\n"
        "same formulas with products as * (values at one angle; compiled by formation/_kernel.py).\n\n"
        "References\n----------\nDissertation (shared/seed), Chapter 2, Eqs. (2.14), (2.21)-(2.34).\n"
        '"""\n\n'
        "# ruff: noqa\n\n"
        "from numpy import convolve as _m\n\n"
        "#: degree in sigma = sin^2(theta) of Eq. (2.26) for Eq. (2.14) coefficients (11 generic)\n"
        f"INACTIVE_SIGMA_DEGREE = {di}\n"
        "#: degree in sigma of Eq. (2.34) for Eq. (2.14) coefficients (8 in the dissertation)\n"
        f"ACTIVE_SIGMA_DEGREE = {da}\n"
        "#: degree of R_u on the unit circle: R_u = (c^2 + s^2)^2 R_7 exactly (11 as a form)\n"
        f"INACTIVE_CIRCLE_DEGREE = {ci}\n"
        "#: degree of R_c on the unit circle: R_c = (c^2 + s^2)^2 R_6 exactly (10 as a form)\n"
        f"ACTIVE_CIRCLE_DEGREE = {ca}\n\n\n"
    )
    body = emit(
        "stationarity_forms",
        PARAM_NAMES,
        zc,
        "zeta_2, zeta_1, zeta_0, gamma_3 .. gamma_0 (Eqs. 2.21-2.22) as forms in (c, s), 23 numbers.",
    )
    body += "\n\n\n" + emit_forms(
        "inactive_form",
        ia,
        iexpr,
        "R_u = Res(F_d, F_theta; d), Eq. (2.23): the 5 x 5 Sylvester determinant, form of degree 11.",
    )
    body += "\n\n\n" + emit_forms(
        "active_form",
        aa,
        aexpr,
        "Res(g, Q; d), Eqs. (2.30)-(2.31), g = d^2 + p1 d + q2, Q = Q4 d^4 + ... + Q0: degree 10.",
    )
    body += "\n\n\n" + emit_forms(
        "inactive_form_at",
        ia,
        iexpr,
        "R_u at one angle from the forms' values there (inactive_form with products as *).",
        scalar=True,
    )
    body += "\n\n\n" + emit_forms(
        "active_form_at",
        aa,
        aexpr,
        "Res(g, Q; d) at one angle from the values of Q4 .. Q0, p1, q2 there (active_form, *).",
        scalar=True,
    )
    OUT.write_text(header + body + "\n")
    # the committed file is ruff-formatted; keep regeneration byte-identical to it
    subprocess.run(["ruff", "format", "--quiet", str(OUT)], check=False)
    print(f"wrote {OUT} ({time.time() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
