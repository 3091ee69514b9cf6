"""Critical points of the single-sensor objective along a circle (Section 3.5, Appendix A).

In the frame of Lemma 7 the objective is f0(s) = h(s) / g(s), Eq. (A.1). Along a circle
s = m + R exp(i phi) the numerator of df0/dphi, N(phi) = h' g - h g' (the analogue of Eqs.
(3.58)-(3.59) once g^2 > 0 is cleared), is a real trigonometric polynomial of degree 5; with
t = tan(phi/2) it becomes a real polynomial of degree 10 (degree 6 for bearing-only), the same
counts as the resultants (3.63) and (3.66). Its real roots, found as the eigenvalues of the
companion matrix, are the critical points of f0 on the circle.

The Laurent coefficients below are the closed form of ``_gen/gen_circle_poly.py`` (whose
generated output ``_circle_poly.py`` is kept as a reference), rewritten through the structure
f0 depends on: with w = x + i y, Delta = w conj(w) and Q = Re(w^2) = x^2 - y^2,

    h = (l1 + l2 + a) Delta^2 + b Delta,
    g = (l1 l2 + a (l1 + l2)/2) Delta^2 + b (a + (l1 + l2)/2) Delta
        + (l2 - l1)/2 (a Delta - b) Q,

so that only a few products of short Laurent series are needed.

This numpy path (companion eigenvalues) is the reference and serves obstacle circles; GSR and
optimal_single without obstacles use the compiled transcription of the same coefficients in
:mod:`activesense.tracking._kernel`, with a real-root isolation in place of the eigenvalues.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy.linalg import lapack


def _basis() -> npt.NDArray[np.complex128]:
    # Row k (k = 0..5): coefficients (ascending in t) of (1 + i t)^(5+k) (1 - i t)^(5-k), so
    # that (1 + t^2)^5 sum_k N_k z^k = Re(sum_k w_k N_k row_k), z = (1 + i t) / (1 - i t).
    rows: list[npt.NDArray[np.complex128]] = []
    for k in range(6):
        p = np.polynomial.polynomial.polypow([1.0, 1j], 5 + k)
        q = np.polynomial.polynomial.polypow([1.0, -1j], 5 - k)
        r = np.polynomial.polynomial.polymul(p, q)
        rows.append(np.pad(r, (0, 11 - r.size)))
    B = np.array(rows)
    B[1:] *= 2.0  # N_{-k} row_{-k} = conj(N_k row_k)
    return B


_BASIS = _basis()


_CONV = tuple(
    tuple(
        (j + 2, k - j + 3, 2 * j - k)
        for j in range(max(-2, k - 3), min(2, k + 3) + 1)
        if 2 * j - k != 0
    )
    for k in range(6)
)


def laurent_numerator(
    m: complex, R: complex, l1: float, l2: float, a: float, b: float
) -> tuple[
    list[complex], tuple[complex, complex, complex], tuple[complex, complex, complex, complex]
]:
    """Laurent coefficients N_0..N_5 of N(phi) along the circle w = m + R z.

    Parameters
    ----------
    m : complex
        Circle center x + i y, in the frame of Lemma 7.
    R : complex
        Radius times exp(i phi0): phi = 0 is the point m + R.
    l1, l2 : float
        Diagonal of Lambda (information eigenvalues; l1 = 1/lambda1 <= l2 = 1/lambda2).
    a, b : float
        kappa_d / sigma_d^2, kappa_theta / sigma_theta^2.

    Returns
    -------
    N : list of 6 complex
        N(phi) = N_0 + 2 Re(sum_{k=1..5} N_k exp(i k phi)).
    h, g : tuple of complex
        Laurent coefficients h_0..h_2 and g_0..g_3 (for the scale of N).

    References
    ----------
    Chapter 3, Eqs. (3.58)-(3.63), (3.66), (A.1)-(A.9).
    """
    mb = m.conjugate()
    Rb = R.conjugate()
    D0 = (m * mb).real + (R * Rb).real
    D1 = mb * R
    D1b = D1.conjugate()
    E0 = D0 * D0 + 2.0 * (D1 * D1b).real  # Delta^2
    E1 = 2.0 * D0 * D1
    E2 = D1 * D1
    Q0 = (m * m).real
    Q1 = m * R
    Q2 = 0.5 * R * R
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
    h = (h2.conjugate(), h1.conjugate(), h0, h1, h2)  # index j + 2, j = -2..2
    g = (g3.conjugate(), g2.conjugate(), g1.conjugate(), g0, g1, g2, g3)  # n + 3
    # N_k = i sum_j (2 j - k) h_j g_{k-j}: the Laurent form of h' g - h g' (d/dphi = i z d/dz)
    N = [1j * sum(w * h[jh] * g[jg] for jh, jg, w in terms) for terms in _CONV]
    return N, (h0, h1, h2), (g0, g1, g2, g3)


_COMPANION = {n: np.asfortranarray(np.eye(n, k=-1)) for n in range(2, 11)}


def _real_roots(p: npt.NDArray[np.float64]) -> list[float]:
    """Real parts of the (nearly) real roots of a polynomial (ascending coefficients, ndarray).

    The roots are the eigenvalues of the companion matrix (LAPACK dgeev on the Hessenberg
    companion form, as Eqs. (3.63)-(3.66) use); a root counts as real when its imaginary part
    is below 1e-4 (1 + |re|): multiple roots split into complex pairs of size eps^(1/m), and a
    spurious near-real root only adds a harmless feasible candidate. Leading
    and trailing coefficients below 1e-13 of the largest are dropped (roots at infinity and at
    t = 0, both of which the callers add as candidates anyway).
    """
    pl = p.tolist()
    thr = 1e-13 * max(map(abs, pl))
    lo, hi = 0, len(pl) - 1
    while abs(pl[lo]) <= thr:
        lo += 1
    while abs(pl[hi]) <= thr:
        hi -= 1
    n = hi - lo
    if n <= 0:
        return []
    if n == 1:
        return [-pl[lo] / pl[hi]]
    C = _COMPANION[n].copy(order="F")
    C[:, -1] = p[lo:hi] / -pl[hi]
    wr, wi, _, _, info = lapack.dgeev(C, compute_vl=0, compute_vr=0, overwrite_a=1)
    if info != 0:  # pragma: no cover - LAPACK failure: numpy's driver as the fallback
        ev = np.linalg.eigvals(C)
        wr, wi = ev.real, ev.imag
    return [
        r for r, i in zip(wr.tolist(), wi.tolist(), strict=True) if abs(i) <= 1e-6 * (1 + abs(r))
    ]


def critical_points_on_circle(
    mx: float,
    my: float,
    R: float,
    l1: float,
    l2: float,
    a: float,
    b: float,
    tmax: float = math.inf,
) -> tuple[list[tuple[float, float]], bool]:
    """Critical points of f0 along the circle |s - m| = R (Lemma 7 frame), companion roots.

    Parameters
    ----------
    mx, my : float
        Circle center.
    R : float
        Radius, positive.
    l1, l2, a, b : float
        As in :func:`laurent_numerator`.
    tmax : float
        Keep only roots with |t| <= tmax, t = tan(phi / 2), phi = 0 at the circle's point
        nearest the origin (the arc of interest, Lemma 13; infinity keeps all).

    Returns
    -------
    points : list of (x, y)
        The critical points found (at most 10), then the circle's points nearest to and
        farthest from the origin (phi = 0 and phi = pi of the parameterization, always added
        as candidates: t = infinity is no root of the polynomial in t).
    constant : bool
        True when N vanishes identically: f0 is constant on the circle (Appendix A.11); then
        only the two extra points are returned.

    References
    ----------
    Chapter 3, Section 3.5.1, Eqs. (3.57)-(3.66); Section 3.5.6 for obstacle circles.
    """
    nm = math.hypot(mx, my)
    # phi = 0 on the point nearest the origin: the part of the circle that matters (Lemma 13)
    # maps to small |t|, where the polynomial is best conditioned.
    if nm > 0.0:
        ux, uy = -mx / nm, -my / nm
    else:
        ux, uy = 1.0, 0.0
    rx, ry = R * ux, R * uy
    N, h, g = laurent_numerator(complex(mx, my), complex(rx, ry), l1, l2, a, b)
    scale = (abs(h[0]) + 2 * abs(h[1]) + 2 * abs(h[2])) * (
        abs(g[0]) + 2 * (abs(g[1]) + abs(g[2]) + abs(g[3]))
    )
    extra = [(mx + rx, my + ry), (mx - rx, my - ry)]
    if not max(abs(v) for v in N) > 1e-12 * scale:
        return extra, True
    pts: list[tuple[float, float]] = []
    for t in _real_roots((np.array(N) @ _BASIS).real):
        if abs(t) > tmax:
            continue
        # z = (1 + i t) / (1 - i t) = ((1 - t^2) + 2 i t) / (1 + t^2)
        den = 1.0 + t * t
        zr = (1.0 - t * t) / den
        zi = 2.0 * t / den
        pts.append((mx + rx * zr - ry * zi, my + rx * zi + ry * zr))
    return pts + extra, False


def circle_critical_points(
    m: Sequence[float] | npt.NDArray[np.float64],
    R: float,
    l1: float,
    l2: float,
    a: float,
    b: float,
) -> tuple[npt.NDArray[np.float64], bool]:
    """Array form of :func:`critical_points_on_circle`: ((K, 2) ndarray, constant flag)."""
    pts, const = critical_points_on_circle(float(m[0]), float(m[1]), float(R), l1, l2, a, b)
    return np.array(pts), const


def objective_at(x: float, y: float, l1: float, l2: float, a: float, b: float) -> float:
    """f0 of Eq. (3.49) at one point (x, y) of the Lemma 7 frame (scalar; inf at s = 0)."""
    d = x * x + y * y
    if d == 0.0:
        return math.inf
    w = b / d
    e = (a - w) / d
    m11 = l1 + e * x * x + w
    m22 = l2 + e * y * y + w
    m12 = e * x * y
    return (m11 + m22) / (m11 * m22 - m12 * m12)


def objective_lemma7(
    x: npt.NDArray[np.float64],
    y: npt.NDArray[np.float64],
    l1: float,
    l2: float,
    a: float,
    b: float,
) -> npt.NDArray[np.float64]:
    """f0 of Eq. (3.49) at points (x, y) of the Lemma 7 frame (vectorized).

    Returns
    -------
    ndarray
        tr((Lambda + a s s^T/s^T s + b J s s^T J^T / (s^T s)^2)^{-1}); nan where s = 0.

    References
    ----------
    Chapter 3, Eqs. (3.32), (3.49).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        d = x * x + y * y
        w = b / d
        e = (a - w) / d
        m11 = l1 + e * x * x + w
        m22 = l2 + e * y * y + w
        m12 = e * x * y
        return (m11 + m22) / (m11 * m22 - m12 * m12)
