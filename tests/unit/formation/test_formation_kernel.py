"""The compiled RAM kernel (formation/_kernel.py) against the numpy reference and closed forms."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from activesense.formation import _coeffs, _kernel, ram, ram_solve
from activesense.formation import solvers as S
from activesense.formation.problem import objective

TOL = 1e-9  # relative: the kernel is never worse than the reference by more


def check_against_reference(P, p0, r, sb):
    """Kernel result vs numpy reference: feasible, consistent, never worse, same reports."""
    res = ram_solve(P, p0, r, sb)
    ref = ram_solve(P, p0, r, sb, backend="numpy")
    assert ref.backend == "numpy"
    d0 = np.hypot(*p0)
    assert np.hypot(*(res.p - p0)) <= r * (1 + 1e-9)
    assert np.isclose(res.objective, objective(P, res.p, sb, d0), rtol=1e-12)
    assert res.objective <= ref.objective + TOL * abs(ref.objective), (res, ref)
    assert res.degenerate == ref.degenerate
    return res, ref


finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    L=st.lists(finite, min_size=9, max_size=9),
    scales=st.lists(st.floats(0.02, 1.0), min_size=3, max_size=3),
    jitter=st.floats(-12.0, -2.0),
    units=st.floats(-4.0, 4.0),
    kind=st.sampled_from(["generic", "P12=0", "isotropic-P11", "rank-2"]),
    p0=st.tuples(st.floats(-3, 3), st.floats(-3, 3)).filter(lambda p: np.hypot(*p) > 0.3),
    frac=st.floats(0.02, 0.9),
    log_sb=st.floats(-3.0, -0.5),
)
def test_kernel_matches_the_numpy_reference(L, scales, jitter, units, kind, p0, frac, log_sb):
    L = np.asarray(L).reshape(3, 3) * np.asarray(scales)[:, None]
    if kind == "rank-2":
        L[2] = 0.0
    P = L @ L.T + 10.0**jitter * np.eye(3)
    if kind == "P12=0":
        P[:2, 2] = P[2, :2] = 0.0
    if kind == "isotropic-P11":
        P[:2, :2] = np.eye(2) * (np.abs(P[:2, :2]).max() + np.abs(P[:2, 2]).max())
    P = P * 10.0**units
    p0 = np.array(p0)
    check_against_reference(P, p0, frac * np.hypot(*p0), 10.0**log_sb)


def test_kernel_matches_the_reference_on_seeded_priors_and_axis_slots():
    """Seeded random priors, slots on the axes too (symmetric cases: double roots at t = 0)."""
    rng = np.random.default_rng(20)
    for i in range(600):
        L = rng.uniform(-1, 1, size=(3, 3)) * rng.uniform(0.02, 1, size=3)[:, None]
        P = L @ L.T + 10 ** rng.uniform(-12, -2) * np.eye(3)
        if i % 3 == 0:
            P[:2, 2] = P[2, :2] = 0.0
        p0 = rng.uniform(-3, 3, size=2)
        if i % 2 == 0:
            p0[i % 4 // 2] = 0.0
        if np.hypot(*p0) < 0.3:
            p0 = np.array([-1.0, 2.0])
        check_against_reference(P, p0, rng.uniform(0.02, 0.9) * np.hypot(*p0), 0.02)


DEGENERATE = {
    "P12=0": np.diag([0.1, 0.1, 4e-4]),
    "equal-eigenvalues": np.eye(3) * 0.3,
    "P12=0-aniso": np.diag([0.3, 0.05, 0.01]),
    "isotropic-P11": np.array([[0.2, 0.0, 0.05], [0.0, 0.2, 0.05], [0.05, 0.05, 0.1]]),
    "singular": np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1e-6]]),
    "rank-1": np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]) * 0.01,
    "position-only": np.diag([0.1, 0.2, 0.0]),
    "heading-only": np.diag([0.0, 0.0, 0.01]),  # f constant: stationary everywhere
}


@pytest.mark.parametrize("P", DEGENERATE.values(), ids=DEGENERATE.keys())
@pytest.mark.parametrize("p0", [(-1.0, 2.0), (2.0, 0.0), (0.0, -1.5)], ids=["slot", "x", "y"])
def test_degenerate_priors_agree_with_the_reference(P, p0):
    p0 = np.array(p0)
    res, ref = check_against_reference(P, p0, 0.3 * np.hypot(*p0), 0.02)
    if np.all(P[:2, 2] == 0):
        assert any("P12 = 0" in n for n in res.degenerate)
    if np.all(P[:2, :] == 0):  # f constant: both cases vanish, the circle is sampled
        assert len(res.degenerate) == 2 and res.n_active == ref.n_active == 64
        np.testing.assert_array_equal(res.p, ref.p)


BAD = [
    (np.full((3, 3), np.nan), [-1, 2], 0.2, 0.02),
    (np.eye(2), [-1, 2], 0.2, 0.02),
    (np.diag([1.0, -1.0, 1.0]), [-1, 2], 0.2, 0.02),
    (np.array([[1.0, 0.1, 0], [0, 1, 0], [0, 0, 1]]), [-1, 2], 0.2, 0.02),
    (np.eye(3), [0.0, 0.0], 0.2, 0.02),
    (np.eye(3), [np.inf, 2], 0.2, 0.02),
    (np.eye(3), [-1, 2, 3], 0.2, 0.02),
    (np.eye(3), [-1, 2], 3.0, 0.02),
    (np.eye(3), [-1, 2], -0.1, 0.02),
    (np.eye(3), [-1, 2], np.nan, 0.02),
    (np.eye(3), [-1, 2], 0.2, 0.0),
    (np.eye(3), [-1, 2], 0.2, np.nan),
    (np.zeros((3, 3)), [-1, 2], 0.2, 0.02),  # vanishing objective
    (np.diag([-1.0, 1, 1]), [0.0, 0.0], -1.0, 0.0),  # several bad: the first is reported
]


@pytest.mark.parametrize("args", BAD)
def test_bad_inputs_raise_the_reference_errors(args):
    with pytest.raises(ValueError) as ref:
        S._ram_numpy(*args)
    for fn in (ram, ram_solve):
        with pytest.raises(ValueError) as got:
            fn(*args)
        assert str(got.value) == str(ref.value)


def test_kernel_checks_accept_only_what_the_reference_accepts():
    p0 = np.array([-1.0, 2.0])
    assert _kernel.ram_core(np.eye(3), p0, 0.2, 0.02, True)[0] == _kernel.OK
    for P, r, sb, status in [
        (np.diag([1.0, -1e-6, 1.0]), 0.2, 0.02, _kernel.BAD_P),
        (np.eye(3), 2.5, 0.02, _kernel.BAD_SLOT),
        (np.eye(3), 0.2, -1.0, _kernel.BAD_SIGMA),
        (np.zeros((3, 3)), 0.2, 0.02, _kernel.VANISHING),
    ]:
        assert _kernel.ram_core(P, p0, r, sb, True)[0] == status
    # lambda_min = -0.7e-12: the reference accepts (bound -1e-12), the kernel hands it back
    Q = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    P = Q @ np.diag([-0.7e-12, 0.5, 0.8]) @ Q.T
    P = 0.5 * (P + P.T)
    assert _kernel.ram_core(P, p0, 0.2, 0.02, True)[0] == _kernel.BAD_P
    res, ref = ram_solve(P, p0, 0.2, 0.02), S._ram_solve_numpy(P, p0, 0.2, 0.02)
    np.testing.assert_array_equal(res.p, ref.p)  # served by the reference, and reported
    assert res.backend == "numpy"
    P = Q @ np.diag([-2e-12, 0.5, 0.8]) @ Q.T
    with pytest.raises(ValueError, match="positive semi-definite"):
        ram(0.5 * (P + P.T), p0, 0.2, 0.02)


def test_inputs_of_any_layout_and_type():
    P = np.array([[0.1, 0.02, 0.004], [0.02, 0.08, -0.003], [0.004, -0.003, 4e-4]])
    p0 = np.array([-1.0, 2.0])
    want = ram(P, p0, 0.2, 0.02)
    np.testing.assert_array_equal(ram(P.tolist(), [-1, 2], 0.2, 0.02), want)
    np.testing.assert_array_equal(ram(np.asfortranarray(P), p0, np.float64(0.2), 0.02), want)
    np.testing.assert_array_equal(ram(P, np.array([-1.0, 0.0, 2.0])[::2], 0.2, 0.02), want)
    np.testing.assert_allclose(ram(P.astype(np.float32), p0, 0.2, 0.02), want, atol=1e-5)


def test_numpy_backend_is_the_reference():
    P = np.array([[0.1, 0.02, 0.004], [0.02, 0.08, -0.003], [0.004, -0.003, 4e-4]])
    p0 = np.array([-1.0, 2.0])
    ref = S._ram_solve_numpy(P, p0, 0.2, 0.02)
    np.testing.assert_array_equal(ram(P, p0, 0.2, 0.02, backend="numpy"), ref.p)
    got = ram_solve(P, p0, 0.2, 0.02, backend="numpy")
    np.testing.assert_array_equal(got.p, ref.p)
    assert (got.objective, got.degenerate, got.backend) == (ref.objective, (), "numpy")
    assert ram_solve(P, p0, 0.2, 0.02).backend == "numba"


def test_dissertation_setting_same_point_as_the_reference():
    P = np.diag([0.1, 0.1, 4e-4])
    p0 = np.array([-1.0, 2.0])
    res, ref = check_against_reference(P, p0, 0.1 * np.hypot(*p0), 0.02)
    assert res.active and ref.active
    np.testing.assert_allclose(res.p, ref.p, atol=1e-6)


def scratch():
    work = np.empty((_kernel._DEPTH + 2, _kernel._NMAX + 1))
    return work, np.empty((_kernel._DEPTH + 2, 3)), np.empty(_kernel._NMAX + 1)


def test_real_roots_finds_every_real_root_in_the_interval():
    rng = np.random.default_rng(3)
    for _ in range(300):
        n_real = rng.integers(0, 8)
        real = np.sort(rng.uniform(-1.3, 1.3, size=n_real))
        poly = np.polynomial.polynomial.polyfromroots(real)
        while len(poly) <= 7:  # complex pairs up to degree 7 or 8
            re, im = rng.uniform(-1.5, 1.5), rng.uniform(0.05, 1.0)
            poly = np.polynomial.polynomial.polymul(poly, [re * re + im * im, -2 * re, 1.0])
        poly = poly * rng.uniform(0.1, 10.0)
        n = len(poly) - 1
        p = np.zeros(_kernel._NMAX + 1)
        p[: n + 1] = poly
        roots = np.empty(_kernel._ROOTS)
        m = _kernel.real_roots(p, n, 1.02, roots, 0, *scratch())
        for x in real[np.abs(real) <= 1.02]:
            assert np.min(np.abs(roots[:m] - x)) < 1e-9, (real, roots[:m])


def test_real_roots_seeds_a_double_root_split_by_rounding():
    """(t - a)^2 + eps has no real root; the seed lands on a, also at a = 0 (the first split)."""
    for a in (0.0, 0.3137, -0.77):
        for eps in (1e-18, 1e-12, 1e-6):
            base = np.polynomial.polynomial.polyadd(
                np.polynomial.polynomial.polypow([-a, 1.0], 2), [eps]
            )
            poly = np.polynomial.polynomial.polymul(base, [2.0, 0.3, 1.0, 0.1, 0.5])
            p = np.zeros(_kernel._NMAX + 1)
            p[: len(poly)] = poly
            roots = np.empty(_kernel._ROOTS)
            m = _kernel.real_roots(p, len(poly) - 1, 1.02, roots, 0, *scratch())
            assert m > 0 and np.min(np.abs(roots[:m] - a)) < 1e-6, (a, eps, roots[:m])


def test_circle_resultants_are_the_reference_forms_divided_by_the_circle_factor():
    rng = np.random.default_rng(4)
    for _ in range(20):
        L = rng.normal(size=(3, 3))
        P = L @ L.T
        p0 = rng.normal(size=2) * 2
        d0 = np.hypot(*p0)
        u, v, _ = S._normalised(P, p0, 0.4 * d0, 0.05)
        forms = S.stationarity(u, v)
        x0, y0, rr = p0[0] / d0, p0[1] / d0, 0.4
        Ru, Rc, vals = np.empty(8), np.empty(7), np.empty(9)
        _kernel.circle_resultants(np.concatenate(forms), x0, y0, 1 - rr * rr, Ru, Rc, vals)
        circle = [1.0, 0.0, 2.0, 0.0, 1.0]  # (c^2 + s^2)^2
        for R, ref in (
            (Ru, S._coeffs.inactive_form(*forms)),
            (Rc, S._active_form(forms, x0, y0, rr)[0]),
        ):
            np.testing.assert_allclose(np.convolve(R, circle), ref, atol=1e-9 * np.abs(ref).max())


def test_scalar_resultants_are_the_array_formulas_pointwise():
    rng = np.random.default_rng(5)
    args = [rng.normal(size=6) for _ in range(7)]
    np.testing.assert_allclose(
        [_coeffs.inactive_form_at(*(a[i] for a in args)) for i in range(6)],
        _coeffs.inactive_form(*args, mul=np.multiply),
        rtol=1e-13,
    )
    np.testing.assert_allclose(
        [_coeffs.active_form_at(*(a[i] for a in args)) for i in range(6)],
        _coeffs.active_form(*args, mul=np.multiply),
        rtol=1e-13,
    )


def q_and_derivatives(P, d0sq, sb2, a, b):
    """(-f, its gradient and Hessian in (a, b)) at w = b + i a = 1/z, from the kernel."""
    d = _kernel._q_derivatives(a, b, P, P @ np.diag([1.0, 1.0, d0sq]) @ P, sb2)
    ww = a * a + b * b
    return -_kernel._objective(P, d0sq, sb2, b / ww, -a / ww), np.array(d[:2]), np.array(d[2:])


def test_analytic_derivatives_match_central_differences():
    rng = np.random.default_rng(6)
    h = 1e-5
    for _ in range(10):
        L = rng.normal(size=(3, 3))
        P = L @ L.T
        a, b = rng.normal(size=2) * 0.5
        _, grad, (qaa, qab, qbb) = q_and_derivatives(P, 5.0, 4e-4, a, b)
        plus = [q_and_derivatives(P, 5.0, 4e-4, a + da, b + db) for da, db in ((h, 0), (0, h))]
        minus = [q_and_derivatives(P, 5.0, 4e-4, a - da, b - db) for da, db in ((h, 0), (0, h))]
        fd_grad = [(plus[k][0] - minus[k][0]) / (2 * h) for k in range(2)]
        np.testing.assert_allclose(grad, fd_grad, rtol=1e-6, atol=1e-8)
        fd_hess = [
            (plus[0][1][0] - minus[0][1][0]) / (2 * h),
            (plus[1][1][0] - minus[1][1][0]) / (2 * h),
            (plus[1][1][1] - minus[1][1][1]) / (2 * h),
        ]
        np.testing.assert_allclose([qaa, qab, qbb], fd_hess, rtol=1e-5, atol=1e-7)


def test_tiny_inactive_resultant_is_still_searched():
    """Near-singular P (lambda_min 2.4e-7): R_u is below the reference's zero threshold though
    P12 != 0, and the interior minimum (inside, 0.68 r from the slot) is found by the kernel;
    a dense grid is the independent check."""
    P = np.array(
        [
            [0.0005756998099062969, -0.00952442267946075, 0.005148658886254674],
            [-0.00952442267946075, 0.264161161296753, -0.24492241385971877],
            [0.005148658886254674, -0.24492241385971877, 0.28551233949386884],
        ]
    )
    p0 = np.array([1.7431008333031324, -1.2957590539154322])
    r, sb = 1.291072102740562, 0.0010989527249614251
    res, ref = check_against_reference(P, p0, r, sb)
    rho = np.sqrt(np.linspace(0.0, 1.0, 120)) * r
    phi = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    pts = p0 + (rho[:, None, None] * np.stack([np.cos(phi), np.sin(phi)], -1)[None]).reshape(-1, 2)
    f_grid = objective(P, pts, sb, np.hypot(*p0)).min()
    assert not res.active and res.n_inactive > 0
    assert res.objective <= f_grid


_CACHE_SCRIPT = """
import json, sys
import numpy as np
from activesense.formation import _kernel, solvers
P = np.array([[0.1, 0.02, 0.004], [0.02, 0.08, -0.003], [0.004, -0.003, 4e-4]])
p0 = np.array([-1.0, 2.0])
res = solvers.ram_solve(P, p0, 0.2, 0.02)
ref = solvers.ram_solve(P, p0, 0.2, 0.02, backend="numpy")
st = _kernel.ram_core.stats
print(json.dumps({"p": res.p.tolist(), "degenerate": list(res.degenerate),
                  "ref_degenerate": list(ref.degenerate), "backend": res.backend,
                  "misses": sum(st.cache_misses.values()), "hits": sum(st.cache_hits.values())}))
"""


def test_regenerated_coefficients_recompile_the_kernel(tmp_path):
    """A changed _coeffs.py (as after running _gen/derive.py) must not load the kernel compiled
    from the old one out of numba's cache: in a copy of the package, compile and cache, load
    from the cache, then change the coefficients; the kernel recompiles and follows them."""
    import json
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    import activesense

    src = Path(activesense.__file__).parent
    shutil.copytree(src, tmp_path / "activesense", ignore=shutil.ignore_patterns("__pycache__"))

    def run():
        out = subprocess.run(
            [sys.executable, "-c", _CACHE_SCRIPT],
            cwd=tmp_path,
            env={"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"},
            capture_output=True,
            text=True,
            check=True,
        )
        return json.loads(out.stdout.strip().splitlines()[-1])

    cold, warm = run(), run()
    assert cold["misses"] > 0 and cold["hits"] == 0  # compiled, and cached
    assert warm["misses"] == 0 and warm["hits"] > 0  # loaded from the cache
    assert warm["p"] == cold["p"] and cold["degenerate"] == [] and cold["backend"] == "numba"
    # "Regenerate": every coefficient of Eq. (2.14) taken as zero in the closed forms, so both
    # resultants vanish identically (f stationary on the whole circle, a reported case)
    coeffs = tmp_path / "activesense" / "formation" / "_coeffs.py"
    text = coeffs.read_text()
    head = (
        "def stationarity_forms(Au11, Au12, Au22, bu1, bu2, cu, Av11, Av12, Av22, bv1, bv2, cv):\n"
    )
    assert head in text
    zero = "    Au11 = Au12 = Au22 = bu1 = bu2 = cu = Av11 = Av12 = Av22 = bv1 = bv2 = cv = 0.0\n"
    coeffs.write_text(text.replace(head, head + zero))
    new = run()
    assert new["misses"] > 0 and new["hits"] == 0  # recompiled, not the stale cache
    assert S._NOTE_CIRCLE in new["degenerate"]  # the new coefficients are the ones used
    assert new["degenerate"] == new["ref_degenerate"]  # as the numpy path, which reads them
