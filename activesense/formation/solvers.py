"""The follower's next sensing position: RAM (Section 2.4) and the baselines of Section 2.5.

* :func:`ram` -- the relaxed algebraic method: every KKT point of Pi_2 (Eqs. 2.14-2.15), for
  the inactive (Section 2.4.1) and the active (Section 2.4.2) constraint, then the best of both
  (Section 2.4.3).
* :func:`gbs` -- grid search of the disk; :func:`mtf` -- keep the slot; :func:`crm` -- a random
  point of the disk; :func:`mme` -- the periodic perturbation of Mariottini et al. (form below).

How RAM works. ``_gen/derive.py`` (sympy, run once) derives F_d (Eq. 2.21) and F_theta
(Eq. 2.22) from the twelve numbers of Eq. (2.14) as binary forms in (c, s) = (cos, sin) and the
Sylvester resultants that eliminate d: R_u = Res(F_d, F_theta; d) (Eq. 2.23, a form of degree
11) and R_c = Res(g, Q; d) (Eqs. 2.29-2.31, g homogenised on the circle: a form of degree 10);
it writes them as closed-form code in ``_coeffs.py``. It also checks, in exact arithmetic, that
eliminating cos as in Eq. (2.25) gives polynomials in sigma = sin^2(theta) of degree 7 and 6 for
the coefficients Eq. (2.14) produces (the dissertation's 11 and 8 count arbitrary zeta_i,
gamma_j; the difference is the exact factor (c^2 + s^2)^2 of R_u, and of R_c). Those
polynomials are :func:`inactive_polynomial` (Eq. 2.26) and :func:`active_polynomial` (Eq. 2.34).

Backends: with ``backend="numba"`` (the default) :func:`ram` and :func:`ram_solve` run the
compiled kernel ``_kernel.ram_core`` (one call, a few microseconds; its docstring gives the
method: the same candidates, with the real roots isolated by Descartes' rule on Bernstein
coefficients instead of companion eigenvalues, and Newton polishing with analytic
derivatives); with ``backend="numpy"`` the numpy implementation below, ``_ram_solve_numpy``,
the kernel's reference and test oracle. The kernel checks its input itself and hands back
what it refuses: invalid input then raises the reference's ValueError; input its Cholesky test
finds borderline (positive semi-definite to the reference's eigenvalue tolerance only) is
solved by the reference, and :attr:`RamResult.backend` says ``"numpy"``.

The reference uses an equivalent univariate formulation (:func:`form_roots`): the zeros
of the forms R_u, R_c on the unit circle, from companion matrices in the two charts t = tan and
t = cot (|t| <= 1 each). They are the same critical directions -- the roots of Eqs. (2.26) /
(2.34) are their sin^2, which the tests check -- but the squaring of Eq. (2.25) merges each root
near theta = 0 or pi/2 with its mirror image into a badly conditioned pair in sigma, and loses
roots there in floating point; the charts do not. Each direction gives at most two d (F_d = 0
inactive, g = 0 active), as in the dissertation; candidates inside the disk are evaluated with
the direct objective of Eq. (2.13). The best one is Newton-polished on the original
stationarity condition (rounding of the roots) and kept if better; the smallest value wins.
Spurious candidates of the elimination are harmless: they are feasible points, evaluated like
the others. The forms are evaluated from values at fixed angles (products of forms are
pointwise products), which is the same closed form, faster than convolving coefficients.

References
----------
Dissertation (shared/seed), Chapter 2, Sections 2.4 and 2.5, Eqs. (2.13)-(2.34).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numpy.polynomial import polynomial as npoly

from activesense._compile import Backend, check_backend
from activesense.formation import _coeffs, _kernel
from activesense.formation.problem import (
    _check_cov,
    _check_sigma,
    _check_slot,
    objective,
    polar_coefficients,
)

#: a polynomial whose coefficients are all below this, relative to the scale of the zeta_i and
#: gamma_j it is made of, is taken as identically zero
_ZERO = 1e-12
#: roots with |imag| below this, and real parts in [-tol, 1 + tol], seed candidates (their real
#: parts, clipped to [0, 1]): clustered roots of Eqs. (2.26) / (2.34) (near-singular priors) come
#: out of the companion matrix as complex pairs; Newton polishing on the original stationarity
#: conditions then pulls each seed onto the critical point it approximates
_IMAG_TOL = 0.1
_REAL_TOL = 0.05
#: Newton polishing: iterations and relative central-difference step
_NEWTON_ITERS = 3
_FD_STEP = 1e-5
_NOTE_P12 = "P12 = 0: no interior critical point off the leader, inactive case skipped"
_NOTE_CIRCLE = "active polynomial vanishes identically: f stationary on the circle"


@dataclass(frozen=True)
class RamResult:
    """What :func:`ram_solve` found.

    Attributes
    ----------
    p : (2,) ndarray
        The global minimiser of Eq. (2.13) over ||p - p0|| <= r, metres, leader frame.
    objective : float
        f_beta(p) of Eq. (2.13); the posterior weighted trace is tr(W P W) + objective.
    active : bool
        True when the minimiser lies on the circle (Section 2.4.2), False when interior.
    n_inactive : int
        Candidates of the inactive case inside the disk.
    n_active : int
        Candidates of the active case (on the circle).
    degenerate : tuple of str
        Degenerate cases met and how they were handled (empty in the regular case), e.g.
        ``"P12 = 0: no interior critical point off the leader, inactive case skipped"``.
    backend : {"numba", "numpy"}
        The implementation that solved it (module docstring: the kernel hands borderline
        input to the numpy reference).
    """

    p: npt.NDArray[np.float64]
    objective: float
    active: bool
    n_inactive: int
    n_active: int
    degenerate: tuple[str, ...] = ()
    backend: Backend = "numpy"


def _elimination_maps(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Linear maps r -> e(sigma), r -> o(sigma) of :func:`_s_polynomial` for forms of degree n."""
    size = n // 2 + 1
    Me = np.zeros((size, n + 1))
    Mo = np.zeros((size, n + 1))
    for k in range(n + 1):
        # c^k s^(n-k) = c^(k mod 2) (1 - sigma)^(k // 2) s^((n-k) mod 2) sigma^((n-k) // 2)
        term = _times_sigma(npoly.polypow([1.0, -1.0], k // 2), (n - k) // 2)
        (Me if k % 2 == 0 else Mo)[: len(term), k] = term
    return Me, Mo


_MAPS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _s_polynomial(r: np.ndarray, degree: int) -> np.ndarray:
    """Eliminate cos from the form sum_k r_k c^k s^(n-k) and c^2 + s^2 = 1, as in Eq. (2.25).

    Returns the coefficients (lowest first) of S(sigma), sigma = sin^2(theta): Eq. (2.26) for
    the inactive form, Eq. (2.34) for the active one, truncated to ``degree`` (the coefficients
    above it vanish identically, see ``_gen/derive.py``; numerically they are rounding noise).
    """
    n = len(r) - 1
    if n not in _MAPS:
        _MAPS[n] = _elimination_maps(n)
    Me, Mo = _MAPS[n]
    e = Me @ r
    o = Mo @ r
    oo = np.convolve([1.0, -1.0], np.convolve(o, o))  # (1 - sigma) o^2
    ee = np.convolve(e, e)
    # n odd: form = s e + c o, so sigma e^2 = (1 - sigma) o^2 on the circle;
    # n even: form = e + c s o, so e^2 = sigma (1 - sigma) o^2.
    S = np.zeros(len(oo) + 1)
    if n % 2 == 1:
        S[1 : len(ee) + 1] += ee
        S[: len(oo)] -= oo
    else:
        S[: len(ee)] += ee
        S[1 : len(oo) + 1] -= oo
    return S[: degree + 1]


def _times_sigma(poly: np.ndarray, power: int) -> np.ndarray:
    if power <= 0:
        return poly
    return np.concatenate([np.zeros(power), poly])


def _roots_unit(S: np.ndarray) -> np.ndarray:
    """Real roots of S (lowest coefficient first) in [0, 1], clipped; companion matrix."""
    S = np.asarray(S, dtype=float)
    scale = np.abs(S).max()
    if scale == 0.0:
        return np.zeros(0)
    S = S / scale
    keep = np.nonzero(np.abs(S) > 1e-15)[0]
    S = S[: keep[-1] + 1]
    if len(S) < 2:
        return np.zeros(0)
    roots = np.roots(S[::-1])
    ok = np.abs(roots.imag) <= _IMAG_TOL
    re = roots.real[ok]
    re = re[(re >= -_REAL_TOL) & (re <= 1.0 + _REAL_TOL)]
    return np.clip(re, 0.0, 1.0)


def _angles(sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cos, sin) of the four theta of every sigma = sin^2 theta: shapes (4 m,)."""
    sn = np.sqrt(sigma)
    cs = np.sqrt(1.0 - sigma)
    c = np.concatenate([cs, cs, -cs, -cs])
    s = np.concatenate([sn, -sn, sn, -sn])
    return c, s


def _eval_form(a: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """sum_k a_k c^k s^(n-k) at the angles (c, s)."""
    n = len(a) - 1
    k = np.arange(n + 1)
    return (a[None, :] * c[:, None] ** k * s[:, None] ** (n - k)).sum(axis=1)


def _normalised(
    P: np.ndarray, p0: np.ndarray, r: float, sigma_beta: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Coefficients of Eq. (2.14) in units of d0 (p = d0 p~), u- and v-parts scaled to max 1.

    f changes by a positive factor only, so the minimiser is the same; the polynomials then have
    coefficients of order one whatever the units of P.
    """
    d0 = float(np.hypot(p0[0], p0[1]))
    co = polar_coefficients(P, d0, sigma_beta)
    u = np.array(
        [co.Au[0, 0], co.Au[0, 1], co.Au[1, 1], co.bu[0] * d0, co.bu[1] * d0, co.cu * d0 * d0]
    )
    v = np.array(
        [co.Av[0, 0], co.Av[0, 1], co.Av[1, 1], co.bv[0] * d0, co.bv[1] * d0, co.cv * d0 * d0]
    )
    su, sv = np.abs(u).max(), np.abs(v).max()
    if su == 0.0 or sv == 0.0:
        raise ValueError(f"P gives a vanishing objective (P = {np.asarray(P).tolist()})")
    return u / su, v / sv, d0


def stationarity(
    u: Sequence[float] | npt.NDArray[np.float64], v: Sequence[float] | npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], ...]:
    """zeta_2, zeta_1, zeta_0, gamma_3, gamma_2, gamma_1, gamma_0 of Eqs. (2.21)-(2.22).

    Parameters
    ----------
    u : (6,) array_like
        (A_u11, A_u12, A_u22, b_u1, b_u2, c_u) of Eq. (2.14).
    v : (6,) array_like
        (A_v11, A_v12, A_v22, b_v1, b_v2, c_v).

    Returns
    -------
    tuple of 7 ndarrays
        Binary forms in (cos, sin), element k the coefficient of cos^k sin^(deg-k), degrees
        1, 2, 3 (zeta_2..zeta_0) and 1, 2, 3, 4 (gamma_3..gamma_0). The sign is the opposite
        of the dissertation's listing (both F_d and F_theta), which changes no root.

    References
    ----------
    Dissertation, Chapter 2, Eqs. (2.20)-(2.22).
    """
    z = np.array(_coeffs.stationarity_forms(*u, *v), dtype=float)
    cuts = np.cumsum([0, 2, 3, 4, 2, 3, 4, 5])
    return tuple(z[cuts[i] : cuts[i + 1]] for i in range(7))


def inactive_polynomial(
    u: Sequence[float] | npt.NDArray[np.float64], v: Sequence[float] | npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """delta_j of Eq. (2.26), lowest first, up to the structural degree 7 (delta_8..11 = 0).

    References
    ----------
    Dissertation, Chapter 2, Eqs. (2.23)-(2.26).
    """
    R = _coeffs.inactive_form(*stationarity(u, v))
    return _s_polynomial(R, _coeffs.INACTIVE_SIGMA_DEGREE)


def active_polynomial(
    u: Sequence[float] | npt.NDArray[np.float64],
    v: Sequence[float] | npt.NDArray[np.float64],
    x0: float,
    y0: float,
    r: float,
) -> npt.NDArray[np.float64]:
    """eta_j of Eq. (2.34), lowest first, up to the structural degree 6 (eta_7, eta_8 = 0).

    Parameters as for :func:`inactive_polynomial`, plus the disk in units of d0: centre
    (x0, y0) and radius r.

    References
    ----------
    Dissertation, Chapter 2, Eqs. (2.27)-(2.34).
    """
    R, _ = _active_form(stationarity(u, v), x0, y0, r)
    return _s_polynomial(R, _coeffs.ACTIVE_SIGMA_DEGREE)


def form_roots(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Real zeros of the binary form sum_k r_k c^k s^(n-k) on the unit circle, one per +-pair.

    Two charts keep every root well conditioned: t = s / c (|t| <= 1, roots of
    sum_k r_k t^(n-k)) and t' = c / s (|t'| <= 1, roots of sum_k r_k t'^k). This is the
    univariate formulation the solver uses; it is equivalent to Eqs. (2.26) / (2.34) -- their
    roots are sigma = sin^2 of these angles, see :func:`inactive_polynomial` -- but avoids the
    squaring of Eq. (2.25), which merges every root near theta = 0 or pi/2 with its mirror image
    into an ill-conditioned pair in sigma. The exact factors (c^2 + s^2) show up as roots +-i
    and are dropped with every complex root.

    Returns
    -------
    c, s : (m,) ndarray
        cos and sin of one angle of each zero (the other is its antipode).
    """
    r = np.asarray(r, dtype=float)
    scale = np.abs(r).max()
    if scale == 0.0:
        return np.zeros(0), np.zeros(0)
    r = r / scale
    out_c, out_s = [], []
    for chart in (0, 1):
        coef = r if chart == 0 else r[::-1]  # highest power first for np.roots
        # leading zeros are roots at infinity (the other chart has them); trailing zeros are
        # roots at t = 0 and stay (np.roots returns them)
        nz = np.nonzero(np.abs(coef) > 1e-14)[0]
        if len(nz) == 0 or nz[0] == len(coef) - 1:
            continue
        roots = np.roots(coef[nz[0] :])
        ok = (np.abs(roots.imag) <= _IMAG_TOL) & (np.abs(roots.real) <= 1.0 + _REAL_TOL)
        tt = roots.real[ok]
        nrm = np.sqrt(1.0 + tt * tt)
        if chart == 0:  # t = s / c  (from sum_k r_k c^k s^(n-k) = c^n sum_k r_k t^(n-k))
            out_c.append(1.0 / nrm)
            out_s.append(tt / nrm)
        else:  # t' = c / s
            out_c.append(tt / nrm)
            out_s.append(1.0 / nrm)
    if not out_c:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(out_c), np.concatenate(out_s)


class _Samples:
    """Fixed angles at which forms are evaluated, and the inverse of the interpolation matrix.

    Products of forms are pointwise products of their values, so the generated resultant
    formulas (``_coeffs``, with ``mul=numpy.multiply``) give a form's values at n + 1 angles;
    V^-1 turns them back into its n + 1 coefficients (cond(V) is about 3e2 for n = 11). It is the
    same closed form as the convolution path, evaluated in about a fifth of the time.
    """

    def __init__(self, n: int) -> None:
        th = np.pi * (np.arange(n + 1) + 0.5) / (n + 1)
        self.c, self.s = np.cos(th), np.sin(th)
        self.mono = {
            m: self.c[:, None] ** np.arange(m + 1) * self.s[:, None] ** (m - np.arange(m + 1))
            for m in range(0, n + 1)
        }
        self.Vinv = np.linalg.inv(self.mono[n])

    def values(self, form: np.ndarray) -> np.ndarray:
        return self.mono[len(form) - 1] @ form


_S11 = _Samples(11)
_S10 = _Samples(10)


def _inactive_form_fast(forms: Sequence[np.ndarray]) -> np.ndarray:
    """Coefficients of R_u (Eq. 2.23), degree 11, via values at 12 angles."""
    vals = [_S11.values(f) for f in forms]
    return _S11.Vinv @ _coeffs.inactive_form(*vals, mul=np.multiply)  # type: ignore[misc]


def _active_form_fast(forms: Sequence[np.ndarray], x0: float, y0: float, r: float) -> np.ndarray:
    """Coefficients of Res(g, Q; d) (Eqs. 2.29-2.31), degree 10, via values at 11 angles."""
    z2, z1, z0, g3, g2, g1, g0 = (_S10.values(f) for f in forms)
    c, s = _S10.c, _S10.s
    w = x0 * s - y0 * c
    p1 = -2.0 * (x0 * c + y0 * s)
    q2 = np.full_like(c, x0 * x0 + y0 * y0 - r * r)
    Q4 = -2.0 * g3
    Q3 = 2.0 * w * z2 - 2.0 * g2 - p1 * g3
    Q2 = 2.0 * w * z1 - 2.0 * g1 - p1 * g2
    Q1 = 2.0 * w * z0 - 2.0 * g0 - p1 * g1
    Q0 = -p1 * g0
    return _S10.Vinv @ _coeffs.active_form(Q4, Q3, Q2, Q1, Q0, p1, q2, mul=np.multiply)


def _chart_roots_batch(forms: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`form_roots` for several forms at once: one batched companion eigensolve.

    Every chart polynomial is padded to the largest degree by factors t (extra roots t = 0 are
    extra candidate angles, harmless); a chart whose leading coefficient is negligible (a root
    near infinity, held by the other chart) goes through :func:`numpy.roots` instead.
    """
    n = max(len(f) for f in forms) - 1
    polys, owner, slow = [], [], []
    for i, f in enumerate(forms):
        f = np.asarray(f, dtype=float)
        f = f / np.abs(f).max()
        for chart, coef in ((0, f), (1, f[::-1])):
            coef = np.concatenate([coef, np.zeros(n + 1 - len(coef))])
            if abs(coef[0]) < 1e-10:
                slow.append((i, chart, coef))
            else:
                polys.append(coef / coef[0])
                owner.append((i, chart))
    roots: list[list[tuple[int, np.ndarray]]] = [[] for _ in forms]
    if polys:
        A = np.zeros((len(polys), n, n))
        A[:, 0, :] = -np.asarray(polys)[:, 1:]
        A[:, np.arange(1, n), np.arange(n - 1)] = 1.0
        ev = np.linalg.eigvals(A)
        for (i, chart), e in zip(owner, ev, strict=True):
            roots[i].append((chart, e))
    for i, chart, coef in slow:
        nz = np.nonzero(np.abs(coef) > 1e-14)[0]
        if len(nz) and nz[0] < len(coef) - 1:
            roots[i].append((chart, np.roots(coef[nz[0] :])))
    out = []
    for rs in roots:
        cs, ss = [], []
        for chart, e in rs:
            ok = (np.abs(e.imag) <= _IMAG_TOL) & (np.abs(e.real) <= 1.0 + _REAL_TOL)
            tt = e.real[ok]
            nrm = np.sqrt(1.0 + tt * tt)
            cs.append(1.0 / nrm if chart == 0 else tt / nrm)
            ss.append(tt / nrm if chart == 0 else 1.0 / nrm)
        out.append((np.concatenate(cs), np.concatenate(ss)) if cs else (np.zeros(0), np.zeros(0)))
    return out


def _both_ways(c: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.concatenate([c, -c]), np.concatenate([s, -s])


def _inactive_candidates(
    forms: Sequence[np.ndarray], roots: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """Points p~ (units of d0) with F_d = F_theta = 0, Section 2.4.1; shape (m, 2).

    ``roots``: the (cos, sin) zeros of R_u if already computed (batched), else computed here.
    """
    if roots is None:
        R = _inactive_form_fast(forms)
        zscale = max(np.abs(f).max() for f in forms)  # R is of degree 5 in them
        if np.abs(R).max() <= _ZERO * zscale**5:
            return np.zeros((0, 2))
        roots = form_roots(R)
    c, s = _both_ways(*roots)
    if len(c) == 0:
        return np.zeros((0, 2))
    z2, z1, z0 = forms[:3]
    d = _quadratic_roots(_eval_form(z2, c, s), _eval_form(z1, c, s), _eval_form(z0, c, s))
    pts = (d[..., None] * np.stack([c, s], axis=-1)[None, :, :]).reshape(-1, 2)
    return pts[np.all(np.isfinite(pts), axis=1)]


def _quadratic_roots(a: npt.ArrayLike, b: npt.ArrayLike, c: npt.ArrayLike) -> np.ndarray:
    """Real parts of both roots of a x^2 + b x + c, stable form; shape (2, m)."""
    a, b, c = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float), np.asarray(c, float))
    scale = np.maximum(np.maximum(np.abs(a), np.abs(b)), np.abs(c))
    scale = np.where(scale == 0.0, 1.0, scale)
    a, b, c = a / scale, b / scale, c / scale
    disc = b * b - 4.0 * a * c
    # a slightly negative discriminant (the angle seed carries errors) gives the vertex
    disc = np.maximum(disc, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(disc)
        qq = -0.5 * (b + np.where(b >= 0.0, sq, -sq))
        lin = np.abs(a) <= 1e-14
        x1 = np.where(lin, -c / b, qq / a)
        x2 = np.where(lin, np.nan, c / qq)
    return np.stack([x1, x2])


def _active_form(
    forms: Sequence[np.ndarray], x0: float, y0: float, r: float
) -> tuple[np.ndarray, float]:
    """Res(g, Q; d) of Eqs. (2.29)-(2.31) as a form of degree 10, and the scale of its inputs."""
    z2, z1, z0, g3, g2, g1, g0 = forms
    cv_ = np.convolve
    w = np.array([x0, -y0])  # x0 s - y0 c  (d g / d theta = 2 d w)
    p1 = np.array([-2.0 * y0, -2.0 * x0])  # -2 (x0 c + y0 s)  (d g / d d = 2 d + p1)
    q = x0 * x0 + y0 * y0 - r * r
    q2 = np.array([q, 0.0, q])  # q (c^2 + s^2): g homogenised on the circle
    # Q = (d g/d theta) F_d - (d g/d d) F_theta, Eq. (2.29), by powers of d
    Q4 = -2.0 * g3
    Q3 = 2.0 * cv_(w, z2) - 2.0 * g2 - cv_(p1, g3)
    Q2 = 2.0 * cv_(w, z1) - 2.0 * g1 - cv_(p1, g2)
    Q1 = 2.0 * cv_(w, z0) - 2.0 * g0 - cv_(p1, g1)
    Q0 = -cv_(p1, g0)
    zscale = max(np.abs(f).max() for f in (z2, z1, z0, g3, g2, g1, g0))
    return _coeffs.active_form(Q4, Q3, Q2, Q1, Q0, p1, q2), zscale


def _active_candidates(
    forms: Sequence[np.ndarray],
    x0: float,
    y0: float,
    rr: float,
    roots: tuple[np.ndarray, np.ndarray] | str | None = None,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Points p~ on the circle where Q = g = 0, Section 2.4.2; shape (m, 2).

    ``roots``: the (cos, sin) zeros of R_c if already computed (batched); ``"zero"`` when R_c
    vanishes identically.
    """
    if roots is None:
        R = _active_form_fast(forms, x0, y0, rr)
        zscale = max(np.abs(f).max() for f in forms)
        roots = "zero" if np.abs(R).max() <= _ZERO * zscale**2 else form_roots(R)
    if isinstance(roots, str):  # R_c is of degree 2 in the zeta_i, gamma_j; it vanished
        # f is stationary along the whole circle (e.g. constant there): every point of the
        # circle is a KKT point; a sample of them stands for all.
        phi = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
        pts = np.stack([x0 + rr * np.cos(phi), y0 + rr * np.sin(phi)], axis=-1)
        return pts, (_NOTE_CIRCLE,)
    c, s = _both_ways(*roots)
    q = x0 * x0 + y0 * y0 - rr * rr
    m = x0 * c + y0 * s  # g = d^2 - 2 d m + q = 0, Eq. (2.28)
    disc = m * m - q
    ok = disc >= -1e-9
    sq = np.sqrt(np.maximum(disc[ok], 0.0))
    d = np.concatenate([m[ok] + sq, m[ok] - sq])
    cc = np.concatenate([c[ok], c[ok]])
    ss = np.concatenate([s[ok], s[ok]])
    pts = d[:, None] * np.stack([cc, ss], axis=-1)
    # back onto the circle exactly (the roots carry rounding errors)
    centre = np.array([x0, y0])
    off = pts - centre
    nrm = np.hypot(off[:, 0], off[:, 1])
    good = nrm > 0.0
    return centre + off[good] * (rr / nrm[good])[:, None], ()


def _polish_interior(P: np.ndarray, pts: np.ndarray, sigma_beta: float, d0: float) -> np.ndarray:
    """Newton steps on grad f = 0 (central differences of Eq. 2.13) from each point; (m, 2)."""
    h = _FD_STEP * d0
    E = np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h], [h, h], [-h, -h]])
    x = pts.copy()
    for _ in range(_NEWTON_ITERS):
        f = objective(P, x[:, None, :] + E[None], sigma_beta, d0)  # (m, 7)
        g = np.stack([(f[:, 1] - f[:, 2]) / (2 * h), (f[:, 3] - f[:, 4]) / (2 * h)], axis=-1)
        hxx = (f[:, 1] - 2 * f[:, 0] + f[:, 2]) / h**2
        hyy = (f[:, 3] - 2 * f[:, 0] + f[:, 4]) / h**2
        hxy = (f[:, 5] - f[:, 1] - f[:, 3] + 2 * f[:, 0] - f[:, 2] - f[:, 4] + f[:, 6]) / (2 * h**2)
        det = hxx * hyy - hxy * hxy
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.stack([hyy * g[:, 0] - hxy * g[:, 1], hxx * g[:, 1] - hxy * g[:, 0]], -1)
            step = step / det[:, None]
        step = np.where(np.isfinite(step), step, 0.0)
        # Newton is local: a step longer than a tenth of the slot distance is not taken
        step = np.where(np.hypot(step[:, 0], step[:, 1])[:, None] < 0.1 * d0, step, 0.0)
        x = x - step
    return x


def _polish_circle(
    P: np.ndarray, pts: np.ndarray, p0: np.ndarray, r: float, sigma_beta: float, d0: float
) -> np.ndarray:
    """Newton steps on df/dphi = 0 along the circle p0 + r [cos phi, sin phi]; (m, 2)."""
    phi = np.arctan2(pts[:, 1] - p0[1], pts[:, 0] - p0[0])
    h = 1e-4
    dphi = np.array([0.0, h, -h])
    for _ in range(_NEWTON_ITERS):
        a = phi[:, None] + dphi[None]
        q = p0 + r * np.stack([np.cos(a), np.sin(a)], axis=-1)
        f = objective(P, q, sigma_beta, d0)
        g = (f[:, 1] - f[:, 2]) / (2 * h)
        H = (f[:, 1] - 2 * f[:, 0] + f[:, 2]) / h**2
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(np.abs(H) > 0, g / H, 0.0)
        step = np.where(np.abs(step) < 0.2, step, 0.0)
        phi = phi - step
    return p0 + r * np.stack([np.cos(phi), np.sin(phi)], axis=-1)


def _ram_solve_numpy(P: npt.ArrayLike, p0: npt.ArrayLike, r: float, sigma_beta: float) -> RamResult:
    """The numpy reference of :func:`ram_solve` (companion eigenproblems, finite-difference
    Newton); the test oracle of the compiled kernel and its fallback for inputs it refuses.
    Same parameters, results and errors as :func:`ram_solve`."""
    P = _check_cov(P)
    p0, d0 = _check_slot(p0, r)
    sigma_beta = _check_sigma(sigma_beta)
    u, v, d0 = _normalised(P, p0, r, sigma_beta)
    x0, y0, rr = p0[0] / d0, p0[1] / d0, float(r) / d0
    notes: list[str] = []

    forms = stationarity(u, v)
    zscale = max(np.abs(f).max() for f in forms)
    R_in = _inactive_form_fast(forms)  # degree 5 in the zeta_i, gamma_j
    R_ac = _active_form_fast(forms, x0, y0, rr)  # degree 2 in them
    in_zero = np.abs(R_in).max() <= _ZERO * zscale**5
    ac_zero = np.abs(R_ac).max() <= _ZERO * zscale**2
    live = [R for R, z in ((R_in, in_zero), (R_ac, ac_zero)) if not z]
    batch = _chart_roots_batch(live) if live else []  # both vanish: f constant (P = diag(0, 0, *))
    roots_in = None if in_zero else batch.pop(0)
    roots_ac = "zero" if ac_zero else batch.pop(0)
    pin = np.zeros((0, 2)) if in_zero else _inactive_candidates(forms, roots_in)
    if len(pin) == 0 and np.abs(P[:2, 2]).max() <= _ZERO * max(1.0, np.abs(P).max()):
        notes.append(_NOTE_P12)
    pin = pin[np.hypot(pin[:, 0] - x0, pin[:, 1] - y0) <= 1.5 * rr] * d0
    pac, note = _active_candidates(forms, x0, y0, rr, roots_ac)
    notes.extend(note)
    pac = pac * d0
    r = float(r)

    def best(pts: np.ndarray) -> np.ndarray:
        f = objective(P, pts, sigma_beta, d0) if len(pts) else np.zeros(0)
        return np.where(np.isfinite(f), f, np.inf)

    # the seeds inside the disk are feasible points already; the best one is then
    # Newton-polished on the original stationarity condition of its case (rounding in the
    # roots) and replaced by the polished point only if that is feasible and better
    fin = best(pin)
    feasible = np.hypot(pin[:, 0] - p0[0], pin[:, 1] - p0[1]) <= r * (1.0 + 1e-12)
    fin = np.where(feasible, fin, np.inf)
    fac = best(pac)
    cand = np.concatenate([pin, pac])
    f = np.concatenate([fin, fac])
    if len(f) == 0 or not np.isfinite(f).any():  # pragma: no cover - the circle has a minimiser
        raise RuntimeError(f"RAM found no candidate for P={P.tolist()}, p0={p0.tolist()}, r={r}")
    i = int(np.argmin(f))
    on_circle = i >= len(pin)
    if on_circle:
        pol = _polish_circle(P, cand[i : i + 1], p0, r, sigma_beta, d0)
    else:
        pol = _polish_interior(P, cand[i : i + 1], sigma_beta, d0)
    f_pol = best(pol)
    if np.hypot(*(pol[0] - p0)) <= r * (1.0 + 1e-12) and f_pol[0] < f[i]:
        cand = np.concatenate([cand, pol])
        f = np.concatenate([f, f_pol])
        i = len(f) - 1
    n_in = int(np.isfinite(fin).sum())
    return RamResult(
        p=cand[i].copy(),
        objective=float(f[i]),
        active=bool(on_circle),
        n_inactive=n_in,
        n_active=len(pac),
        degenerate=tuple(notes),
    )


def _ram_kernel(
    P: npt.ArrayLike, p0: npt.ArrayLike, r: float, sigma_beta: float
) -> tuple[float, float, float, bool, int, int, int] | None:
    """The kernel's (x, y, f, active, n_inactive, n_active, flags), or None for an input it
    hands back to the reference (module docstring).

    None for anything the kernel does not take as it stands (ill-shaped or unconvertible
    input, an input the checks refuse or find borderline, a vanishing objective): the numpy
    reference then raises its ValueError, or solves (and says so in ``RamResult.backend``).
    """
    try:
        P = np.asarray(P, dtype=np.float64)
        p0 = np.asarray(p0, dtype=np.float64)
        r = float(r)
        sigma_beta = float(sigma_beta)
    except (TypeError, ValueError):
        return None
    if P.shape != (3, 3) or p0.shape != (2,):
        return None
    if not P.flags.c_contiguous:
        P = np.ascontiguousarray(P)
    if not p0.flags.c_contiguous:
        p0 = np.ascontiguousarray(p0)
    out = _kernel.ram_core(P, p0, r, sigma_beta, True)
    return out[1:] if out[0] == _kernel.OK else None


def ram_solve(
    P: npt.ArrayLike, p0: npt.ArrayLike, r: float, sigma_beta: float, backend: Backend = "numba"
) -> RamResult:
    """Global minimiser of Pi_1 (Eq. 2.13) over the disk ||p - p0|| <= r, with diagnostics.

    Parameters
    ----------
    P : (3, 3) ndarray
        Prior covariance P_{k+1|k} of [x, y, phi], approximated at the slot (Section 2.3.4).
    p0 : (2,) ndarray
        The formation slot (desired relative position), metres, not the origin.
    r : float
        Radius of the disk, metres, 0 < r < ||p0||.
    sigma_beta : float
        Bearing noise standard deviation, rad.
    backend : {"numba", "numpy"}
        The compiled kernel or the numpy reference (module docstring).

    Returns
    -------
    RamResult
        Its ``backend`` is the implementation that solved it.

    Raises
    ------
    ValueError
        Non-finite or ill-shaped input, P not symmetric positive semi-definite, p0 at the
        origin, r outside (0, ||p0||), sigma_beta <= 0; backend not "numba" or "numpy".

    Notes
    -----
    Degenerate priors: with P12 = 0 the objective along every ray from the leader is a ratio of
    two linear functions of d^2, hence monotone or constant, so no interior point off the
    leader is a strict critical point (and a flat ray reaches the circle with the same value):
    the inactive polynomial vanishes identically and only the active case is searched; this is
    reported in ``degenerate``. Equal eigenvalues and isotropic P11 need no special case (the
    polynomials stay well defined; they are tested against a dense grid).

    References
    ----------
    Dissertation, Chapter 2, Section 2.4 (Eqs. 2.16-2.34) and Section 2.4.3.
    """
    out = _ram_kernel(P, p0, r, sigma_beta) if check_backend(backend) == "numba" else None
    if out is None:
        return _ram_solve_numpy(P, p0, r, sigma_beta)
    x, y, f, active, n_in, n_ac, flags = out
    notes: list[str] = []
    if flags & _kernel.NOTE_P12:
        notes.append(_NOTE_P12)
    if flags & _kernel.NOTE_CIRCLE:
        notes.append(_NOTE_CIRCLE)
    return RamResult(
        p=np.array([x, y]),
        objective=f,
        active=active,
        n_inactive=n_in,
        n_active=n_ac,
        degenerate=tuple(notes),
        backend="numba",
    )


def ram(
    P: npt.ArrayLike, p0: npt.ArrayLike, r: float, sigma_beta: float, backend: Backend = "numba"
) -> npt.NDArray[np.float64]:
    """RAM: the global minimiser of Eq. (2.13) over ||p - p0|| <= r, shape (2,).

    See :func:`ram_solve` for parameters (``backend`` too), errors and degenerate cases; it
    also reports which backend solved a given input.

    References
    ----------
    Dissertation, Chapter 2, Section 2.4.
    """
    out = _ram_kernel(P, p0, r, sigma_beta) if check_backend(backend) == "numba" else None
    if out is None:
        return _ram_solve_numpy(P, p0, r, sigma_beta).p
    return np.array([out[0], out[1]])


def _ram_numpy(
    P: npt.ArrayLike, p0: npt.ArrayLike, r: float, sigma_beta: float
) -> npt.NDArray[np.float64]:
    """:func:`ram` by the numpy reference (``ram(..., backend="numpy")``; the name the
    formation bench imports)."""
    return _ram_solve_numpy(P, p0, r, sigma_beta).p


def disk_grid(p0: npt.ArrayLike, r: float, cells: int) -> npt.NDArray[np.float64]:
    """Centres of a cells x cells square grid over the disk's bounding box, inside the disk.

    Returns
    -------
    (m, 2) ndarray
    """
    cells = int(cells)
    if cells < 1:
        raise ValueError(f"cells must be >= 1, got {cells}")
    t = (np.arange(cells) + 0.5) / cells * 2.0 - 1.0
    gx, gy = np.meshgrid(t, t, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= 1.0]
    if len(pts) == 0:
        pts = np.zeros((1, 2))
    return np.asarray(p0, dtype=float) + float(r) * pts


def gbs(
    P: npt.ArrayLike, p0: npt.ArrayLike, r: float, sigma_beta: float, cells: int = 50
) -> npt.NDArray[np.float64]:
    """GBS: the best cell of a square grid of the disk (Section 2.5), shape (2,).

    Parameters
    ----------
    P, p0, r, sigma_beta
        As for :func:`ram`.
    cells : int
        Cells along a diameter; the cell centres inside the disk are evaluated.

    References
    ----------
    Dissertation, Chapter 2, Section 2.5 (grid-based search).
    """
    P = _check_cov(P)
    p0, d0 = _check_slot(p0, r)
    sigma_beta = _check_sigma(sigma_beta)
    pts = disk_grid(p0, r, cells)
    f = objective(P, pts, sigma_beta, d0)
    return pts[int(np.argmin(f))].copy()


def mtf(p0: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """MTF: keep the formation, move to the slot p0 (Section 2.5), shape (2,)."""
    p0, _ = _check_slot(p0)
    return p0.copy()


def crm(p0: npt.ArrayLike, r: float, rng: np.random.Generator) -> npt.NDArray[np.float64]:
    """CRM: a uniformly random point of the disk ||p - p0|| <= r (Section 2.5), shape (2,)."""
    p0, _ = _check_slot(p0, r)
    rho = float(r) * np.sqrt(rng.uniform())
    ang = rng.uniform(0.0, 2.0 * np.pi)
    return p0 + rho * np.array([np.cos(ang), np.sin(ang)])


def mme(p0: npt.ArrayLike, r: float, k: int, period: int = 20) -> npt.NDArray[np.float64]:
    """MME: the periodic active-formation perturbation of Mariottini et al. [61], shape (2,).

    When the leader moves straight, [61] switches to an active controller that drives the
    follower off the desired slot so that the bearing-only system stays observable, without
    any optimality. The form used here is the simplest periodic one of that kind: the follower
    is sent around the disk's circle at a constant rate, one revolution every ``period`` steps,
    ``p_k = p0 + r [cos(2 pi k / period), sin(2 pi k / period)]``. It is a stand-in for the
    controller of [61] (whose gains are not given in the dissertation), not a reproduction.

    Parameters
    ----------
    p0 : (2,) ndarray
        Slot, metres.
    r : float
        Radius of the disk, metres.
    k : int
        Time step.
    period : int
        Steps per revolution (>= 2).

    References
    ----------
    Dissertation, Chapter 2, Sections 2.2 and 2.5 (MME, ref. [61]).
    """
    p0, _ = _check_slot(p0, r)
    if int(period) < 2:
        raise ValueError(f"period must be >= 2, got {period}")
    a = 2.0 * np.pi * (int(k) % int(period)) / int(period)
    return p0 + float(r) * np.array([np.cos(a), np.sin(a)])
