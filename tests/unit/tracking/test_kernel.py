"""The compiled Algorithm 1 / GSR ring (activesense.tracking._kernel) against the numpy reference.

The reference is the code the kernel replaced, kept in the package: stationary's companion-
matrix roots, single._solve_single_numpy and the numpy ring of gsr(backend="numpy").
"""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from activesense.tracking import Sensor, gsr, objective, optimal_single
from activesense.tracking import _kernel as K
from activesense.tracking.information import _inv2
from activesense.tracking.multi import _check_team, _gsr_ring_compiled
from activesense.tracking.single import (
    _arc_tmax,
    _eig_info,
    _nearest,
    _solve_single_numpy,
    case_of,
    solve_single,
)
from activesense.tracking.stationary import (
    _BASIS,
    critical_points_on_circle,
    laurent_numerator,
    objective_at,
)

DB = Sensor(sigma_d=2.0, sigma_theta=math.sqrt(0.5))
BEARING = Sensor(sigma_theta=0.5)
DISTANCE = Sensor(sigma_d=math.sqrt(2.0))
HETERO = [DB, BEARING, DISTANCE, None]
EPS = np.finfo(float).eps


def rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def kernel_roots(p, T):
    roots = np.empty(K._ROOTS)
    work = np.empty((K._DEPTH + 4, 16))
    k = K.real_roots_in(np.array(p, dtype=float), float(T), roots, work)  # (deflates a copy)
    return np.sort(roots[:k])


def random_circle_problem(rng):
    """A disk circle of Algorithm 1 (Cases I/III) in the Lemma 7 frame, as GSR meets them."""
    lam1 = rng.uniform(0.05, 20.0)
    ratio = rng.choice([0.5, 0.1, 0.01, rng.uniform(0.01, 0.99)])
    P = rot(rng.uniform(-np.pi, np.pi)) @ np.diag([lam1, lam1 * ratio])
    P = P @ rot(0.0).T
    cn = rng.uniform(0.5, 15.0)
    ang = rng.uniform(-np.pi, np.pi)
    r = cn * rng.uniform(0.02, 0.98)
    a, b = [(DB.info_d, DB.info_theta), (0.0, BEARING.info_theta), (0.3, 5.0)][rng.integers(3)]
    a *= rng.uniform(0.2, 5.0)
    b *= rng.uniform(0.2, 5.0)
    l1, l2 = 1.0 / lam1, 1.0 / (lam1 * ratio)
    return cn * math.cos(ang), cn * math.sin(ang), cn, r, l1, l2, a, b


def reference_poly(mx, my, R, l1, l2, a, b):
    nm = math.hypot(mx, my)
    rx, ry = -R * mx / nm, -R * my / nm
    N, _, _ = laurent_numerator(complex(mx, my), complex(rx, ry), l1, l2, a, b)
    return (np.array(N) @ _BASIS).real


def test_bernstein_table_reproduces_the_powers():
    u = np.linspace(0.0, 1.0, 7)
    for n in range(1, 11):
        basis = np.array([math.comb(n, i) * u**i * (1 - u) ** (n - i) for i in range(n + 1)])
        for j in range(n + 1):
            np.testing.assert_allclose(K._CB[n, : n + 1, j] @ basis, (2 * u - 1) ** j, atol=1e-13)


@pytest.mark.parametrize(
    "roots, T, expect",
    [
        ([0.3], 1.0, [0.3]),
        ([-0.9, -0.2, 0.1, 0.5, 0.95], 1.0, [-0.9, -0.2, 0.1, 0.5, 0.95]),
        # a root at t = 0 (the point D, a candidate anyway: deflated, as the companion path
        # does), two outside
        ([0.0, 0.4, 2.0, -3.0], 1.0, [0.4]),
        ([0.2, 0.2 + 1e-3, 0.2 + 2e-3], 0.5, [0.2, 0.201, 0.202]),  # a cluster
        ([-0.7, 0.3, 0.3 + 1e-6], 1.0, [-0.7, 0.3, 0.300001]),  # nearly double
        ([0.5, -0.5], 0.5, [-0.5, 0.5]),  # roots exactly at the ends
        ([0.1 * k - 0.45 for k in range(10)], 0.5, [0.1 * k - 0.45 for k in range(10)]),
    ],
    ids=["one", "five", "zero-and-outside", "cluster", "near-double", "ends", "ten"],
)
def test_real_roots_of_known_polynomials(roots, T, expect):
    p = np.polynomial.polynomial.polyfromroots(roots) * 3.7
    got = kernel_roots(np.pad(p, (0, 11 - p.size)), T)
    assert got.size == len(expect), got
    np.testing.assert_allclose(got, np.sort(expect), atol=1e-9)


def test_real_roots_with_complex_pairs_and_low_degree():
    # (t^2 + 1)((t - 0.3)^2 + 1e-4) (t + 0.25): complex pairs give no root, degree 5 <= 10
    p = np.polynomial.polynomial.polymul([1.0, 0.0, 1.0], [0.09 + 1e-4, -0.6, 1.0])
    p = np.polynomial.polynomial.polymul(p, [0.25, 1.0])
    np.testing.assert_allclose(kernel_roots(np.pad(p, (0, 11 - p.size)), 1.0), [-0.25])
    assert kernel_roots(np.r_[1.0, np.zeros(10)], 1.0).size == 0  # a nonzero constant


def test_double_root_gives_a_candidate_where_the_polynomial_touches_zero():
    # (t - 0.3)^2 (t + 0.6): the double root is found (as a refined root or a leaf midpoint)
    p = np.polynomial.polynomial.polyfromroots([0.3, 0.3, -0.6])
    got = kernel_roots(np.pad(p, (0, 11 - p.size)), 1.0)
    assert np.min(np.abs(got + 0.6)) < 1e-12
    assert np.min(np.abs(got - 0.3)) < 1e-6


def test_roots_match_companion_matrix_on_polynomials_of_the_problem():
    """All real roots on the arc, against numpy's companion-matrix eigenvalues (np.roots)."""
    rng = np.random.default_rng(20261213)
    n_roots = 0
    for _ in range(3000):
        mx, my, cn, r, l1, l2, a, b = random_circle_problem(rng)
        T = _arc_tmax(r, cn)
        poly = np.empty(11)
        const, _, _ = K.circle_poly(mx, my, r, l1, l2, a, b, poly)
        assert not const
        ref = reference_poly(mx, my, r, l1, l2, a, b)
        scale = np.abs(ref).max()
        np.testing.assert_allclose(poly, ref, rtol=0, atol=1e-11 * scale)
        got = kernel_roots(poly, T)
        absp = np.abs(poly)
        ev = np.roots(poly[::-1][np.argmax(absp[::-1] > 1e-13 * scale) :])
        for z in ev:
            t = z.real
            if abs(t) > T:
                continue
            mag = np.polyval(absp[::-1], abs(t))  # sum |p_j| |t|^j: the rounding scale
            dp = abs(np.polyval(np.polyder(poly[::-1]), t))
            if abs(z.imag) > 1e-7 * (1 + abs(t)):
                # a complex pair: no real root unless it is near-real (then p hardly moves)
                continue
            others = np.abs(ev - z)
            others = others[others > 0]
            if others.size and others.min() < 1e-6:
                continue  # a near-multiple root: checked through the objective below
            tol = 1e4 * EPS * mag / max(dp, 1e-300) + 1e-12
            assert got.size and np.min(np.abs(got - t)) <= tol, (t, got, poly)
            n_roots += 1
        for t in got:  # every kernel root is a root (to rounding), none is spurious
            mag = np.polyval(absp[::-1], abs(t))
            near = np.min(np.abs(ev - t))
            assert abs(np.polyval(poly[::-1], t)) <= 1e3 * EPS * mag or near < 1e-6
        # the decisive quantity: the least objective over the candidates
        pts, _ = critical_points_on_circle(mx, my, r, l1, l2, a, b, T)
        xs = np.empty(K._CAND)
        ys = np.empty(K._CAND)
        roots = np.empty(K._ROOTS)
        work = np.empty((K._DEPTH + 4, 16))
        n = K._circle_points(mx, my, r, l1, l2, a, b, T, xs, ys, 0, poly, roots, work)
        f_ref = min(objective_at(x, y, l1, l2, a, b) for x, y in pts)
        f_got = min(objective_at(xs[i], ys[i], l1, l2, a, b) for i in range(n))
        assert math.isclose(f_got, f_ref, rel_tol=1e-9), (f_got, f_ref)
    assert n_roots > 3000  # the arcs hold roots (about 1 per circle), all found


@st.composite
def single_instances(draw, conditioned=False):
    """Algorithm 1 inputs over all cases and modalities, with the tie configurations."""
    lam1 = draw(st.floats(0.05, 20.0))
    ratios = [0.5, 0.1, 0.01] if conditioned else [1.0, 0.999999, 0.5, 0.1, 0.01]
    ratio = draw(st.sampled_from(ratios) | st.floats(0.01, 0.99 if conditioned else 1.0))
    ang = draw(st.sampled_from([0.0, math.pi / 2]) | st.floats(-math.pi, math.pi))
    P = rot(ang) @ np.diag([lam1, lam1 * ratio]) @ rot(ang).T
    P = 0.5 * (P + P.T)
    cn = draw(st.floats(2.0, 12.0) if conditioned else st.floats(0.5, 15.0))
    # on an eigen-axis (Remark 15 / Appendix A.11 ties: mirror-image optima of equal
    # objective, which the two implementations may order differently) or anywhere
    if conditioned:
        cang = draw(st.floats(-math.pi, math.pi))
        assume(abs(math.sin(2.0 * cang)) > 1e-6)
    else:
        cang = draw(st.sampled_from([0.0, math.pi / 2, math.pi]) | st.floats(-math.pi, math.pi))
    c = cn * np.array([math.cos(ang + cang), math.sin(ang + cang)])
    if conditioned:
        r, rho = 1.2, draw(st.sampled_from([0.0, 2.0]) | st.floats(0.0, cn + 1.5))
    else:
        # r = 0, r < ||c||, or r beyond ||c|| (clipped to it, Eq. (3.27)); then rho > 0: the
        # disk reaching the target itself with rho = 0 is the degenerate infimum 0, not a case
        r = draw(st.sampled_from([0.0, 1.3 * cn]) | st.floats(0.02, 0.98).map(lambda u: u * cn))
        lo = 0.05 * cn if r >= cn else 0.0
        rho = lo + draw(st.floats(0.0, 1.0)) * (cn + min(r, cn) + 1.0 - lo)
    sensor = draw(st.sampled_from([DB, BEARING, DISTANCE]))
    return P, c, r, rho, sensor


def _both(P, c, r, rho, sensor):
    args = (P[0, 0], P[0, 1], P[1, 1], c[0], c[1], r, rho, sensor.info_d, sensor.info_theta)
    ref = solve_single(*args, backend="numpy")
    assert ref == _solve_single_numpy(*args)
    p, info = optimal_single(P, c, r, rho, sensor, return_info=True)
    return ref, p, info


@settings(max_examples=400, deadline=None, derandomize=True)
@given(inst=single_instances())
def test_single_matches_numpy_reference_in_objective(inst):
    P, c, r, rho, sensor = inst
    ref, p, info = _both(P, c, r, rho, sensor)
    assert info["case"] == ref[2]
    if not math.isfinite(ref[3]):  # rho = 0, r = ||c||: only the target itself, D, is left
        np.testing.assert_array_equal(p, ref[:2])
        return
    assert math.isclose(info["objective"], ref[3], rel_tol=1e-9)
    f = objective(P, p[None, :], [sensor])
    assert f <= ref[3] + 1e-9 * abs(ref[3])  # never worse than the reference
    cn = math.hypot(*c)
    assert np.hypot(*(p - c)) <= min(r, cn) * (1 + 1e-9) + 1e-9
    if info["case"] not in ("IV", "r=0"):  # those two stay at c or go to D'
        assert np.hypot(*p) >= rho * (1 - 1e-9) - 1e-9


@settings(max_examples=300, deadline=None, derandomize=True)
@given(inst=single_instances(conditioned=True))
def test_single_matches_numpy_reference_in_position(inst):
    # Distinct eigenvalues and the bench's geometry: the roots are well conditioned, the same
    # point to 1e-9 (with equal or near-equal eigenvalues, or r close to ||c||, the objective
    # is nearly flat along the arc and only its value is pinned, test above)
    P, c, r, rho, sensor = inst
    ref, p, info = _both(P, c, r, rho, sensor)
    assert info["case"] == ref[2]
    np.testing.assert_allclose(p, ref[:2], rtol=0, atol=1e-9 * (1 + math.hypot(*c)))


def test_single_ties_and_special_cases_match_reference():
    # equal eigenvalues (Section 3.5.1 / A.7), c on an eigen-axis (Remark 15), r = 0, r > ||c||,
    # Case IV, a sensor at the target's distance rho exactly
    P2 = np.diag([2.0, 1.0])
    cases = [
        (2.0 * np.eye(2), [4.0, 1.0], 1.0, 1.0, DB),
        (P2, [0.0, 3.0], 1.0, 2.05, BEARING),
        (P2, [3.0, 0.0], 1.0, 2.05, DB),
        (P2, [3.0, 0.0], 1.0, 0.5, DISTANCE),
        (P2, [3.0, 0.0], 0.0, 0.5, BEARING),
        (P2, [1.0, 2.0], 5.0, 0.5, BEARING),
        (P2, [1.0, 2.0], 0.5, 5.0, DB),
        (P2, [2.0, 0.0], 1.0, 2.0, DB),
        (np.eye(2), [0.0, 0.0], 1.0, 0.0, DB),
    ]
    for P, c, r, rho, s in cases:
        c = np.asarray(c, dtype=float)
        ref, p, info = _both(P, c, r, rho, s)
        assert info["case"] == ref[2]
        np.testing.assert_allclose(p, ref[:2], atol=1e-9)


def random_team(rng, M, hetero):
    A = rng.normal(size=(2, 2))
    P = A @ A.T + 0.05 * np.eye(2)
    ang = rng.uniform(-np.pi, np.pi, M)
    dist = rng.uniform(1.5, 12.0, M)
    cs = np.stack([dist * np.cos(ang), dist * np.sin(ang)], axis=1)
    sensors = [HETERO[k] for k in rng.integers(0, 4, M)] if hetero else [DB] * M
    rs = rng.uniform(0.3, 2.0, M) if hetero else 1.2
    rhos = rng.uniform(0.0, 3.0, M) if hetero else 2.0
    return P, cs, rs, rhos, sensors


@pytest.mark.parametrize("M", [0, 1, 2, 5, 12, 40])
@pytest.mark.parametrize("hetero", [False, True], ids=["homogeneous", "heterogeneous"])
def test_gsr_compiled_matches_numpy_ring(M, hetero):
    rng = np.random.default_rng(100 * M + hetero)
    for k in range(10 if M < 40 else 3):
        P, cs, rs, rhos, sensors = random_team(rng, M, hetero)
        kw = [{"max_sweeps": 4, "rtol": 0.01}, {"max_sweeps": 6, "rtol": 0.0}][k % 2]
        got, gi = gsr(P, cs, rs, rhos, sensors, **kw, return_info=True, backend="numba")
        ref, ri = gsr(P, cs, rs, rhos, sensors, **kw, return_info=True, backend="numpy")
        assert (gi["backend"], ri["backend"]) == ("numba", "numpy")
        assert math.isclose(gi["objective_start"], ri["objective_start"], rel_tol=1e-13)
        if kw["rtol"] > 0:  # the dissertation's rule: the same sweeps, the same points
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
            assert gi["sweeps"] == ri["sweeps"] and gi["converged"] == ri["converged"]
            np.testing.assert_allclose(gi["objectives"], ri["objectives"], rtol=1e-12)
        else:
            # rtol = 0 stops on an exact repeat of the objective, a last-bit event: once the
            # sweeps have converged, either ring may still wobble by an ulp for a sweep or two.
            # Six sweeps also reach turns whose optimum is flat (a near-double root): there
            # last-bit differences of the prior, in either ring, move the point by up to
            # ~1e-5 at an objective equal to ~1e-12
            n = min(gi["sweeps"], ri["sweeps"])
            np.testing.assert_allclose(gi["objectives"][:n], ri["objectives"][:n], rtol=1e-10)
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-4)


def test_gsr_many_sweeps_run_in_chunks_unchanged():
    rng = np.random.default_rng(5)
    P, cs, rs, rhos, sensors = random_team(rng, 3, False)
    # 150 sweeps at most, the kernel called for 7 sweeps at a time or for all: bit for bit
    Y0 = _inv2(float(P[0, 0]), float(P[0, 1]), float(P[1, 1]))
    _, cs, rs, rhos, a, b = _check_team(P, cs, rs, rhos, sensors)
    ps = cs.copy()
    blind = (a == 0.0) & (b == 0.0)
    for i in np.nonzero(blind)[0]:
        ps[i] = _nearest(cs[i, 0], cs[i, 1], rs[i], rhos[i])
    one = _gsr_ring_compiled(Y0, cs, rs, rhos, a, b, ps.copy(), 150, 0.0)
    chunked = _gsr_ring_compiled(Y0, cs, rs, rhos, a, b, ps.copy(), 150, 0.0, chunk=7)
    np.testing.assert_array_equal(one[0], chunked[0])
    assert one[1:] == chunked[1:]
    assert len(one[2]) > 7  # the chunks were used (rtol = 0: no early stop here)


def test_gsr_with_obstacles_is_the_numpy_ring():
    rng = np.random.default_rng(8)
    P, cs, rs, rhos, sensors = random_team(rng, 4, False)
    obs = [(cs[0] * 0.8, 0.4)]
    got, info = gsr(P, cs, rs, rhos, sensors, obstacles=obs, return_info=True)
    ref = gsr(P, cs, rs, rhos, sensors, obstacles=obs, backend="numpy")
    assert info["backend"] == "numpy"  # the kernel has no obstacles: reported
    np.testing.assert_array_equal(got, ref)


def test_optimal_single_accepts_python_numbers():
    # ints and numpy scalars are cast to float (one compiled specialization)
    p1 = optimal_single(np.eye(2), [5, 1], 1, 2, DB)
    p2 = optimal_single(np.eye(2), np.array([5.0, 1.0]), np.float64(1.0), 2.0, DB)
    np.testing.assert_array_equal(p1, p2)
    assert case_of(math.hypot(5, 1), 1.0, 2.0) == "I"
    l1, l2, *_ = _eig_info(2.0, 0.0, 1.0)
    assert l1 < l2


def test_low_coefficients_near_d_are_kept_where_the_companion_path_drops_them():
    # r / ||c|| = 0.982: the disk nearly touches the target, the polynomial's coefficients span
    # 15 orders of magnitude and its root near t = 0 (just beside D) hangs on p_0 = 7e-7, which
    # the companion path's trimming (1e-13 of the largest coefficient, 1.4e8) drops: it misses
    # the arc's minimum by 0.9%. The kernel compares coefficients on the arc's own scale.
    mx, my, r = -3.8523073296363757, 3.1478021709995194, 4.885180984420916
    l1, l2, a, b = 0.06177798154313711, 0.241660351630633, 4.159684442661106, 0.005684982793224327
    cn = math.hypot(mx, my)
    T = _arc_tmax(r, cn)
    t = np.linspace(-T, T, 200001)
    z = ((1 - t * t) + 2j * t) / (1 + t * t)
    w = complex(mx, my) - r * complex(mx, my) / cn * z
    f_dense = min(objective_at(q.real, q.imag, l1, l2, a, b) for q in w)
    pts, _ = critical_points_on_circle(mx, my, r, l1, l2, a, b, T)
    f_ref = min(objective_at(x, y, l1, l2, a, b) for x, y in pts)
    xs = np.empty(K._CAND)
    ys = np.empty(K._CAND)
    n = K._circle_points(
        mx,
        my,
        r,
        l1,
        l2,
        a,
        b,
        T,
        xs,
        ys,
        0,
        np.empty(11),
        np.empty(K._ROOTS),
        np.empty((K._DEPTH + 4, 16)),
    )
    f_got = min(objective_at(xs[i], ys[i], l1, l2, a, b) for i in range(n))
    assert f_ref > 1.005 * f_dense  # the reference's miss
    # the kernel's critical point: at the limit of the expanded coefficients' accuracy here
    # (1.6e-6 above the dense minimum; a direct evaluation of N would do better)
    assert f_got <= f_dense * (1 + 1e-5)
