"""RAM (Section 2.4) against dense grids, local optimisers and the dissertation's polynomials."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from activesense.formation import crm, gbs, mme, mtf, ram, ram_solve
from activesense.formation import solvers as S
from activesense.formation.problem import objective, polar_coefficients


def polar_grid(p0, r, n_r=120, n_phi=720):
    """An independent dense grid of the closed disk, boundary included."""
    rho = np.sqrt(np.linspace(0.0, 1.0, n_r)) * r
    phi = np.linspace(0.0, 2 * np.pi, n_phi, endpoint=False)
    pts = rho[:, None, None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1)[None]
    return np.asarray(p0) + pts.reshape(-1, 2)


def grid_min(P, p0, r, sb):
    pts = polar_grid(p0, r)
    return objective(P, pts, sb, np.hypot(*p0)).min()


def prior_from(seed_values, scales, rot):
    L = np.asarray(seed_values, float).reshape(3, 3) * np.asarray(scales)[:, None]
    return L @ L.T + 1e-9 * np.eye(3)


finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    L=st.lists(finite, min_size=9, max_size=9),
    scales=st.lists(st.floats(0.02, 1.0), min_size=3, max_size=3),
    p0=st.tuples(st.floats(-3, 3), st.floats(-3, 3)).filter(lambda p: np.hypot(*p) > 0.3),
    frac=st.floats(0.02, 0.9),
    log_sb=st.floats(-3.0, -0.5),
)
@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_ram_is_never_worse_than_a_dense_grid(backend, L, scales, p0, frac, log_sb):
    P = prior_from(L, scales, 0)
    p0 = np.array(p0)
    r = frac * np.hypot(*p0)
    sb = 10.0**log_sb
    res = ram_solve(P, p0, r, sb, backend=backend)
    assert res.backend == backend
    assert np.hypot(*(res.p - p0)) <= r * (1 + 1e-9)
    fg = grid_min(P, p0, r, sb)
    assert res.objective <= fg + 1e-9 * abs(fg)
    assert np.isclose(res.objective, objective(P, res.p, sb, np.hypot(*p0)), rtol=1e-12)


def test_dissertation_setting_touches_the_circle():
    P = np.diag([0.1, 0.1, 4e-4])
    p0 = np.array([-1.0, 2.0])
    r = 0.1 * np.hypot(*p0)
    res = ram_solve(P, p0, r, 0.02)
    assert res.active and np.isclose(np.hypot(*(res.p - p0)), r)
    assert res.objective <= grid_min(P, p0, r, 0.02) + 1e-12


def test_inactive_candidates_contain_every_interior_local_minimum():
    """The polynomial route finds the same critical points as local optimisation does."""
    rng = np.random.default_rng(5)
    found = 0
    for _ in range(15):
        L = rng.normal(size=(3, 3))
        P = L @ L.T
        p0 = rng.normal(size=2) * 2
        d0 = np.hypot(*p0)
        sb = 0.05
        u, v, _ = S._normalised(P, p0, 0.5 * d0, sb)
        cand = S._inactive_candidates(S.stationarity(u, v)) * d0
        cand = S._polish_interior(P, cand, sb, d0)
        for start in polar_grid(p0, 0.9 * d0, 3, 6)[2:]:
            opt = minimize(
                lambda p, P=P, d0=d0: objective(P, p, 0.05, d0),
                start,
                method="BFGS",
                options={"gtol": 1e-10},
            )
            if not opt.success or np.hypot(*(opt.x - p0)) > 0.9 * d0:
                continue
            found += 1
            near = np.hypot(*(cand - opt.x).T) < 1e-2 * d0
            assert near.any(), (P, p0, opt.x)
            f_near = objective(P, cand[near], sb, d0).min()
            assert f_near <= opt.fun + 1e-9 * abs(opt.fun)
    assert found > 10


def test_sin2_polynomials_have_the_roots_of_the_projective_charts():
    """Eqs. (2.26) and (2.34) (in sigma = sin^2) and the chart formulation agree."""
    rng = np.random.default_rng(11)
    for _ in range(10):
        L = rng.normal(size=(3, 3))
        P = L @ L.T + 0.1 * np.eye(3)
        p0 = np.array([-1.0, 2.0])
        u, v, _ = S._normalised(P, p0, 0.5, 0.05)
        forms = S.stationarity(u, v)
        x0, y0, rr = p0[0] / np.sqrt(5), p0[1] / np.sqrt(5), 0.5 / np.sqrt(5)
        for R, Spoly in (
            (S._coeffs.inactive_form(*forms), S.inactive_polynomial(u, v)),
            (S._active_form(forms, x0, y0, rr)[0], S.active_polynomial(u, v, x0, y0, rr)),
        ):
            c, s = S.form_roots(R)
            # seeds include real parts of near-real complex pairs; check the true zeros
            Rn = np.asarray(R) / np.abs(R).max()
            true = np.abs(S._eval_form(Rn, c, s)) < 1e-9
            assert true.sum() >= 1
            sig = s[true] ** 2
            vals = np.polynomial.polynomial.polyval(sig, Spoly)
            scale = np.polynomial.polynomial.polyval(sig, np.abs(Spoly))
            assert np.all(np.abs(vals) <= 1e-6 * scale)


def test_resultant_form_matches_the_dissertations_sylvester_determinant():
    """R_u(theta) from the generated coefficients = det Syl(F_d, F_theta; d) with the
    zeta_i, gamma_j exactly as listed under Eq. (2.22), up to the sign convention (-1)."""
    rng = np.random.default_rng(2)
    L = rng.normal(size=(3, 3))
    P = L @ L.T
    co = polar_coefficients(P, np.sqrt(5.0), 0.02)
    u = [co.Au[0, 0], co.Au[0, 1], co.Au[1, 1], *co.bu, co.cu]
    v = [co.Av[0, 0], co.Av[0, 1], co.Av[1, 1], *co.bv, co.cv]
    R = S._coeffs.inactive_form(*S.stationarity(u, v))
    for th in np.linspace(-3, 3, 13):
        c, s = np.cos(th), np.sin(th)
        a, ac = np.array([-s, c]), np.array([-c, -s])
        bu, bv, buc, bvc = co.bu @ a, co.bv @ a, co.bu @ ac, co.bv @ ac
        au, av, auc, avc = a @ co.Au @ a, a @ co.Av @ a, a @ co.Au @ ac, a @ co.Av @ ac
        cu, cv = co.cu, co.cv
        z2, z1, z0 = cv * bu - cu * bv, cu * av - cv * au, bv * au - bu * av
        g3 = cu * bvc - cv * buc
        g2 = 2 * buc * bv - 2 * bvc * bu + cv * auc - cu * avc
        g1 = 2 * bu * avc - 2 * bv * auc + bvc * au - buc * av
        g0 = auc * av - avc * au
        M = np.array(
            [
                [z2, z1, z0, 0, 0],
                [0, z2, z1, z0, 0],
                [0, 0, z2, z1, z0],
                [g3, g2, g1, g0, 0],
                [0, g3, g2, g1, g0],
            ]
        )
        ours = S._eval_form(np.asarray(R), np.array([c]), np.array([s]))[0]
        assert np.isclose(ours, -np.linalg.det(M), rtol=1e-8, atol=1e-12 * np.abs(R).max())


@pytest.mark.parametrize(
    "P",
    [
        np.diag([0.1, 0.1, 4e-4]),  # P12 = 0, isotropic P11
        np.eye(3) * 0.3,  # all eigenvalues equal
        np.diag([0.3, 0.05, 0.01]),  # P12 = 0, anisotropic
        np.array([[0.2, 0.0, 0.05], [0.0, 0.2, 0.05], [0.05, 0.05, 0.1]]),  # isotropic P11
        np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1e-6]]),  # singular P
    ],
    ids=["P12=0", "equal-eigenvalues", "P12=0-aniso", "isotropic-P11", "singular"],
)
@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_degenerate_priors_still_beat_the_grid(P, backend):
    p0 = np.array([-1.0, 2.0])
    r = 0.1 * np.hypot(*p0)
    res = ram_solve(P, p0, r, 0.02, backend=backend)
    assert res.objective <= grid_min(P, p0, r, 0.02) + 1e-9 * abs(res.objective)
    if np.all(P[:2, 2] == 0):
        assert any("P12 = 0" in n for n in res.degenerate)


@pytest.mark.parametrize(
    "args, field",
    [
        ((np.full((3, 3), np.nan), [-1, 2], 0.2, 0.02), "P"),
        ((np.eye(2), [-1, 2], 0.2, 0.02), "P"),
        ((np.diag([1.0, -1.0, 1.0]), [-1, 2], 0.2, 0.02), "P"),
        ((np.eye(3), [0.0, 0.0], 0.2, 0.02), "p0"),
        ((np.eye(3), [np.inf, 2], 0.2, 0.02), "p0"),
        ((np.eye(3), [-1, 2], 3.0, 0.02), "r"),
        ((np.eye(3), [-1, 2], -0.1, 0.02), "r"),
        ((np.eye(3), [-1, 2], 0.2, 0.0), "sigma_beta"),
        ((np.eye(3), [-1, 2], 0.2, np.nan), "sigma_beta"),
    ],
)
@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_bad_inputs_are_refused_naming_the_input(args, field, backend):
    with pytest.raises(ValueError, match=field):
        ram(*args, backend=backend)


@pytest.mark.parametrize("fn", [ram, ram_solve])
def test_unknown_backend_raises_naming_it(fn):
    with pytest.raises(ValueError, match="'jax'"):
        fn(np.eye(3), [-1.0, 2.0], 0.2, 0.02, backend="jax")


def test_gbs_converges_to_ram_and_never_beats_it():
    P = np.array([[0.1, 0.02, 0.004], [0.02, 0.08, -0.003], [0.004, -0.003, 4e-4]])
    p0 = np.array([-1.0, 2.0])
    r, sb, d0 = 0.1 * np.sqrt(5), 0.02, np.sqrt(5)
    f_ram = objective(P, ram(P, p0, r, sb), sb, d0)
    gaps = []
    for cells in (10, 40, 160):
        p = gbs(P, p0, r, sb, cells)
        assert np.hypot(*(p - p0)) <= r
        gaps.append(objective(P, p, sb, d0) - f_ram)
    assert all(g >= -1e-12 for g in gaps)
    assert gaps[2] < gaps[0] and gaps[2] < 1e-3 * abs(f_ram)


def test_baselines_stay_in_the_disk():
    p0 = np.array([-1.0, 2.0])
    r = 0.2
    np.testing.assert_array_equal(mtf(p0), p0)
    rng = np.random.default_rng(0)
    pts = np.array([crm(p0, r, rng) for _ in range(2000)])
    dist = np.hypot(*(pts - p0).T)
    assert dist.max() <= r
    # uniform on the disk: the fraction inside r/2 is 1/4
    assert abs(np.mean(dist <= r / 2) - 0.25) < 0.03
    ring = np.array([mme(p0, r, k, period=8) for k in range(8)])
    np.testing.assert_allclose(np.hypot(*(ring - p0).T), r)
    np.testing.assert_allclose(mme(p0, r, 8, period=8), mme(p0, r, 0, period=8))
