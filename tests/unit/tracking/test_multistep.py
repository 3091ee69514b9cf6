"""Multi-step-ahead planner of Chapter 4 against independent references.

References used here, none of them the code under test: a dense inverse of the full Hessian
built block by block from Eqs. (4.7)-(4.8); a Kalman-filter covariance recursion over the
horizon (the MAP posterior at K equals the filtered one); a dense search of the feasible set
for the single-step problem; an exhaustive grid search (written here) for K = 2; Chapter 3's
exact one-step solver for K = 1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from activesense.tracking import multistep as ms
from activesense.tracking.multistep import objective, plan, single_step

DT = 0.1


def cv_reference(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form constant-velocity model (computed here, independently of cv_model)."""
    I2 = np.eye(2)
    Phi = np.block([[I2, dt * I2], [np.zeros((2, 2)), I2]])
    Q = q * np.block([[dt**3 / 3 * I2, dt**2 / 2 * I2], [dt**2 / 2 * I2, dt * I2]])
    return Phi, Q


def kf_trace(x0, P0, Phis, Qs, ps, sigma, inflate) -> float:
    """tr P_K^+(1:2,1:2) by the Kalman filter over the horizon (covariance form)."""
    x, P, Pp = np.array(x0, float), np.array(P0, float), np.array(P0, float)
    n = x.size
    for k, p in enumerate(ps):
        x = Phis[k] @ x
        P = Phis[k] @ P @ Phis[k].T + Qs[k]
        Pp = Phis[k] @ Pp @ Phis[k].T + Qs[k]  # the prior without measurements, Eq. (4.2)
        s2 = sigma**2 + (np.linalg.eigvalsh(Pp[:2, :2])[-1] if inflate else 0.0)
        rel = np.asarray(p) - x[:2]
        h = np.zeros(n)
        h[:2] = -rel / np.linalg.norm(rel)  # Eq. (4.4)
        S = h @ P @ h + s2
        Kg = P @ h / S
        P = (np.eye(n) - np.outer(Kg, h)) @ P @ (np.eye(n) - np.outer(Kg, h)).T + s2 * np.outer(
            Kg, Kg
        )
    return float(np.trace(P[:2, :2]))


def dense_hessian_trace(x0, P0, Phis, Qs, ps, sigma, inflate) -> float:
    """Position block at K of the inverse of the full Hessian, Eqs. (4.6)-(4.9), dense."""
    K, n = len(ps), len(x0)
    H = np.zeros((n * (K + 1), n * (K + 1)))
    H[:n, :n] += np.linalg.inv(P0)
    x, Pp = np.array(x0, float), np.array(P0, float)
    for k in range(K):
        Qi = np.linalg.inv(Qs[k])
        a, b = slice(n * k, n * (k + 1)), slice(n * (k + 1), n * (k + 2))
        H[a, a] += Phis[k].T @ Qi @ Phis[k]
        H[a, b] += -Phis[k].T @ Qi
        H[b, a] += -Qi @ Phis[k]
        H[b, b] += Qi
        x = Phis[k] @ x
        Pp = Phis[k] @ Pp @ Phis[k].T + Qs[k]
        s2 = sigma**2 + (np.linalg.eigvalsh(Pp[:2, :2])[-1] if inflate else 0.0)
        rel = np.asarray(ps[k]) - x[:2]
        Wk = np.zeros((n * (K + 1), 2))
        Wk[n * (k + 1) : n * (k + 1) + 2] = np.eye(2)
        H += Wk @ np.outer(rel, rel) @ Wk.T / (s2 * (rel @ rel))  # Eq. (4.7)
    Hi = np.linalg.inv(H)
    return float(np.trace(Hi[n * K : n * K + 2, n * K : n * K + 2]))


def random_model(rng, K, n, q_scale=1.0):
    Phis = np.eye(n) + 0.1 * rng.normal(size=(K, n, n))
    A = rng.normal(size=(K, n, n))
    Qs = q_scale * (A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(n))
    B = rng.normal(size=(n, n))
    P0 = B @ B.T + np.eye(n)
    x0 = rng.normal(size=n)
    return x0, P0, Phis, Qs


# ------------------------------------------------------------------------------- objective


@pytest.mark.parametrize("inflate", [True, False], ids=["inflated", "plain"])
@pytest.mark.parametrize("K,n", [(1, 4), (4, 4), (7, 6)], ids=["K1N2", "K4N2", "K7N3"])
def test_objective_equals_dense_hessian_inverse_and_kf(K, n, inflate):
    rng = np.random.default_rng(100 * K + n)
    x0, P0, Phis, Qs = random_model(rng, K, n)
    ps = rng.normal(size=(K, 2)) * 5
    got = objective(x0, P0, Phis, Qs, ps, 0.3, inflate)
    dense = dense_hessian_trace(x0, P0, Phis, Qs, ps, 0.3, inflate)
    kf = kf_trace(x0, P0, Phis, Qs, ps, 0.3, inflate)
    assert got == pytest.approx(dense, rel=1e-10)
    assert got == pytest.approx(kf, rel=1e-10)


@pytest.mark.parametrize(
    "q,rel", [(1.0, 1e-10), (1e-6, 1e-4)], ids=["q=1", "q=1e-6 (cond(H)~1e11)"]
)
def test_objective_cv_model_matches_kf_recursion(q, rel):
    Phi, Q = cv_reference(DT, q)
    rng = np.random.default_rng(7)
    x0 = np.array([2.0, -2.0, 0.0, 0.0])
    P0 = np.diag([4.0, 4.0, 100.0, 100.0])
    for K in (2, 8):
        ps = rng.normal(size=(K, 2)) * 5
        for inflate in (True, False):
            ref = kf_trace(x0, P0, [Phi] * K, [Q] * K, ps, 0.2, inflate)
            assert objective(x0, P0, Phi, Q, ps, 0.2, inflate) == pytest.approx(ref, rel=rel)


def test_predict_horizon_and_inflation_closed_form():
    rng = np.random.default_rng(3)
    K, n = 5, 4
    x0, P0, Phis, Qs = random_model(rng, K, n)
    x_pred, P_pred = ms.predict_horizon(x0, P0, Phis, Qs, K)

    def Phi_range(l, j):  # Phi_{l:j} of Eq. (4.1)
        M = np.eye(n)
        for i in range(j, l + 1):
            M = Phis[i] @ M
        return M

    for k in range(1, K + 1):
        assert np.allclose(x_pred[k], Phi_range(k - 1, 0) @ x0, rtol=1e-12)
        P = Phi_range(k - 1, 0) @ P0 @ Phi_range(k - 1, 0).T
        for l in range(k):  # Eq. (4.2)
            M = Phi_range(k - 1, k - l)
            P = P + M @ Qs[k - 1 - l] @ M.T
        assert np.allclose(P_pred[k], P, rtol=1e-10)
    s2 = ms.inflated_variances(P_pred, 0.2, True)
    lam = [max(np.linalg.eigvals(P_pred[k][:2, :2]).real) for k in range(1, K + 1)]
    assert np.allclose(s2, 0.04 + np.array(lam), rtol=1e-12)  # Eq. (4.12)
    assert np.allclose(ms.inflated_variances(P_pred, 0.2, False), 0.04)  # Eq. (4.10)


# ----------------------------------------------------------------------------- single step


def quotient(C, D, p):
    return float(p @ C @ p) / float(p @ D @ p)


def dense_max(C, D, cbar, r, rho, n_ang=1440, n_rad=80):
    """Largest quotient over a dense polar sampling of the feasible set, and angle spread."""
    a = np.linspace(0, 2 * np.pi, n_ang, endpoint=False)
    t = np.linspace(0, r, n_rad)
    pts = cbar + (t[:, None, None] * np.stack([np.cos(a), np.sin(a)], -1)).reshape(-1, 2)
    ring = rho * np.stack([np.cos(a), np.sin(a)], -1)  # the collision circle itself
    ring = ring[np.linalg.norm(ring - cbar, axis=1) <= r]
    pts = np.vstack([pts[np.linalg.norm(pts, axis=1) >= rho], ring])
    num = np.einsum("mi,ij,mj->m", pts, C, pts)
    den = np.einsum("mi,ij,mj->m", pts, D, pts)
    ang = np.arctan2(pts[:, 1], pts[:, 0]) - math.atan2(cbar[1], cbar[0])
    spread = np.abs((ang + np.pi) % (2 * np.pi) - np.pi).max()
    return float((num / den).max()), float(spread)


def case_params(case: str, c: float, u1: float, u2: float) -> tuple[float, float]:
    """(r, rho) for a feasible-set case of Figure 3.6 given ||cbar|| = c; u1, u2 in (0, 1)."""
    if case == "I":  # 0 < rho <= c - r
        r = c * (0.05 + 0.8 * u1)
        return r, (c - r) * (0.05 + 0.9 * u2)
    if case == "II":  # sqrt(c^2 - r^2) <= rho < c + r
        r = c * (0.05 + 0.9 * u1)
        lo = math.sqrt(c * c - r * r)
        return r, lo + (c + r - lo) * (0.02 + 0.9 * u2)
    if case == "III":  # c - r < rho < sqrt(c^2 - r^2)
        r = c * (0.05 + 0.9 * u1)
        lo, hi = c - r, math.sqrt(c * c - r * r)
        return r, lo + (hi - lo) * (0.05 + 0.9 * u2)
    if case == "IV":  # c + r <= rho: empty
        r = c * (0.05 + 2 * u1)
        return r, (c + r) * (1.01 + u2)
    # "reach": the disk holds the predicted target (c < r), beyond the dissertation's cases
    r = c * (1.05 + 2 * u1)
    return r, (r + c) * (0.05 + 0.9 * u2)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    case=st.sampled_from(["I", "II", "III", "IV", "reach"]),
    c=st.floats(0.5, 20.0),
    ang=st.floats(-math.pi, math.pi),
    u1=st.floats(0.0, 1.0),
    u2=st.floats(0.0, 1.0),
    m=st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6),
)
def test_single_step_is_the_global_optimum_of_a_dense_search(case, c, ang, u1, u2, m):
    r, rho = case_params(case, c, u1, u2)
    cbar = c * np.array([math.cos(ang), math.sin(ang)])
    X = np.array(m[:4]).reshape(2, 2)
    C = X.T @ X
    Dh = np.array([[m[4], m[5]], [0.0, 1.0]])
    D = Dh @ Dh.T + 0.1 * np.eye(2)
    p = single_step(C, D, cbar, r, rho)
    if case == "IV":
        assert np.allclose(p, cbar * (c + r) / c, rtol=1e-12)  # D', Section 3.5.4
        assert ms.feasible_arc(cbar, r, rho)[1] < 0
        return
    assert np.linalg.norm(p - cbar) <= r * (1 + 1e-9)
    assert np.linalg.norm(p) >= rho * (1 - 1e-9)
    best, spread = dense_max(C, D, cbar, r, rho)
    assert quotient(C, D, p) >= best - 1e-9 * max(1.0, abs(best))
    # the feasible angles of the dense sampling span the arc of Eqs. (4.32)-(4.35)
    half = ms.feasible_arc(cbar, r, rho)[1]
    assert spread <= half + 1e-9
    assert spread >= min(half, math.pi) - 2 * math.pi / 1440 * 1.01 - 0.02 * (case == "II")


def test_single_step_validates():
    C, D = np.eye(2), np.eye(2)
    with pytest.raises(ValueError, match="rho"):
        single_step(C, D, [3.0, 0.0], 1.0, 0.0)
    with pytest.raises(ValueError, match="r must"):
        single_step(C, D, [3.0, 0.0], -1.0, 0.2)
    with pytest.raises(ValueError, match="D must"):
        single_step(C, -D, [3.0, 0.0], 1.0, 0.2)
    with pytest.raises(ValueError, match="cbar"):
        single_step(C, D, [3.0, np.nan], 1.0, 0.2)


# ---------------------------------------------------------------------------------- planner


def setup(q, d, seed):
    """A state of the dissertation's set-up: target at 10 m/s, sensor at distance d."""
    rng = np.random.default_rng(seed)
    Phi, Q = cv_reference(DT, q)
    v = rng.normal(size=2)
    x0 = np.r_[rng.normal(size=2), 10.0 * v / np.linalg.norm(v)]
    A = 0.3 * rng.normal(size=(4, 4))
    P0 = A @ A.T + np.diag([0.05, 0.05, 0.5, 0.5]) * rng.uniform(0.1, 10.0)
    a = rng.uniform(0, 2 * np.pi)
    sensor = x0[:2] + d * np.array([math.cos(a), math.sin(a)])
    return x0, P0, Phi, Q, sensor


def _kf_update_batch(P, rel, s2):
    """Distance update of a batch of covariances P (M, n, n) at relative positions (M, 2)."""
    u = rel / np.linalg.norm(rel, axis=1)[:, None]
    Ph = np.einsum("mij,mj->mi", P[:, :, :2], u)
    S = np.einsum("mi,mi->m", Ph[:, :2], u) + s2
    return P - Ph[:, :, None] * Ph[:, None, :] / S[:, None, None]


def grid_k2(x0, P0, Phi, Q, sensor, r, rho, sigma, inflate, n_ang=48, n_rad=6):
    """Exhaustive K = 2 search on a polar grid of moves (written here), with the grid's
    resolution error: the largest change of the objective to a neighbouring grid point."""
    a = 2 * np.pi * np.arange(n_ang) / n_ang
    t = r * np.arange(1, n_rad + 1) / n_rad
    moves = (t[:, None, None] * np.stack([np.cos(a), np.sin(a)], -1)).reshape(-1, 2)
    moves = np.vstack([[0.0, 0.0], moves])  # index 0: stay; 1 + j * n_ang + i
    m = len(moves)
    x1, x2 = Phi @ x0, Phi @ Phi @ x0
    Pp1 = Phi @ P0 @ Phi.T + Q
    Pp2 = Phi @ Pp1 @ Phi.T + Q
    s21 = sigma**2 + (np.linalg.eigvalsh(Pp1[:2, :2])[-1] if inflate else 0.0)
    s22 = sigma**2 + (np.linalg.eigvalsh(Pp2[:2, :2])[-1] if inflate else 0.0)
    p1 = sensor + moves  # (m, 2)
    p2 = (p1[:, None, :] + moves[None, :, :]).reshape(-1, 2)  # (m * m, 2)
    ok = (np.linalg.norm(np.repeat(p1, m, 0) - x1[:2], axis=1) >= rho) & (
        np.linalg.norm(p2 - x2[:2], axis=1) >= rho
    )
    P1 = _kf_update_batch(np.repeat(Pp1[None], m, 0), p1 - x1[:2], s21)
    P2 = np.repeat(Phi @ P1 @ Phi.T + Q, m, 0)
    P2 = _kf_update_batch(P2, np.where(ok[:, None], p2 - x2[:2], 1.0), s22)
    f = np.where(ok, P2[:, 0, 0] + P2[:, 1, 1], np.inf).reshape(m, m)
    i, j = np.unravel_index(np.argmin(f), f.shape)

    def neighbours(idx):
        if idx == 0:
            return [0]
        jj, ii = divmod(idx - 1, n_ang)
        out = [idx]
        for dj, di in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            j2, i2 = jj + dj, (ii + di) % n_ang
            out.append(0 if j2 < 0 else 1 + j2 * n_ang + i2 if j2 < n_rad else idx)
        return out

    nb = [f[a_, b_] for a_ in neighbours(i) for b_ in neighbours(j) if np.isfinite(f[a_, b_])]
    return float(f[i, j]), float(max(abs(v - f[i, j]) for v in nb))


def test_grid_k2_reference_is_the_kf_recursion():
    x0, P0, Phi, Q, sensor = setup(1.0, 3.0, 9)
    f, _ = grid_k2(x0, P0, Phi, Q, sensor, 1.2, 0.2, 0.2, True, n_ang=8, n_rad=1)
    heads = np.arange(8) * np.pi / 4
    moves = [np.zeros(2)] + [1.2 * np.array([math.cos(a), math.sin(a)]) for a in heads]
    best = min(
        kf_trace(x0, P0, [Phi] * 2, [Q] * 2, [sensor + m1, sensor + m1 + m2], 0.2, True)
        for m1 in moves
        for m2 in moves
    )
    assert f == pytest.approx(best, rel=1e-10)


@pytest.mark.parametrize("seed", range(6))
def test_plan_k2_is_as_good_as_the_grid_in_the_dissertation_setup(seed):
    q = (1.0, 1e-6)[seed % 2]
    x0, P0, Phi, Q, sensor = setup(q, 20.0 if seed < 4 else 5.0, seed)
    r, rho, sigma = 1.2, 0.2, 0.2
    ps = plan(x0, P0, Phi, Q, sensor, 2, r, rho, sigma)
    f_plan = kf_trace(x0, P0, [Phi] * 2, [Q] * 2, ps, sigma, True)
    f_grid, res = grid_k2(x0, P0, Phi, Q, sensor, r, rho, sigma, True)
    assert f_plan <= f_grid + res + 1e-9 * f_grid


def test_plan_k2_against_the_grid_close_to_the_target():
    """Close to the target Gauss-Seidel is a local method: measured, not hidden.

    At 1-3 m from a target moving 1 m per step one start of Algorithm 4 ended up to 27 %
    above the grid optimum over random set-ups; eight starts (the GSR-multistart variant)
    stay within a few per cent, and mostly within the grid's resolution."""
    gaps = []
    for seed in range(6):
        x0, P0, Phi, Q, sensor = setup((1.0, 1e-6)[seed % 2], (1.0, 3.0)[seed % 3 == 0], seed)
        ps = plan(x0, P0, Phi, Q, sensor, 2, 1.2, 0.2, 0.2, starts=8)
        f_plan = kf_trace(x0, P0, [Phi] * 2, [Q] * 2, ps, 0.2, True)
        f_grid, res = grid_k2(x0, P0, Phi, Q, sensor, 1.2, 0.2, 0.2, True, n_ang=36, n_rad=4)
        gaps.append((f_plan - f_grid - res) / f_grid)
    assert max(gaps) < 0.05
    assert np.median(gaps) <= 0.005


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    K=st.integers(2, 6),
    logq=st.floats(-3.0, 0.0),
    d=st.floats(0.5, 25.0),
    seed=st.integers(0, 10_000),
    inflate=st.booleans(),
)
def test_plan_is_feasible_and_its_objective_never_increases(K, logq, d, seed, inflate):
    x0, P0, Phi, Q, sensor = setup(10.0**logq, d, seed)
    r, rho, sigma = 1.2, 0.2, 0.2
    rep = ms.plan_report(x0, P0, Phi, Q, sensor, K, r, rho, sigma, inflate)
    accepted = rep.objectives[1 : rep.sweeps + 1]
    assert rep.sweeps >= 1
    assert all(b <= a * (1 + 1e-12) for a, b in zip(accepted, accepted[1:], strict=False))
    # the reported objective is that of the returned positions (independent recursion)
    ref = kf_trace(x0, P0, [Phi] * K, [Q] * K, rep.positions, sigma, inflate)
    assert rep.objectives[rep.sweeps] == pytest.approx(ref, rel=1e-7)
    steps = np.diff(np.vstack([sensor, rep.positions]), axis=0)
    assert np.all(np.linalg.norm(steps, axis=1) <= r * (1 + 1e-9))
    x_pred, _ = ms.predict_horizon(x0, P0, Phi, Q, K)
    dist = np.linalg.norm(rep.positions - x_pred[1:, :2], axis=1)
    for k in range(K):
        assert dist[k] >= rho * (1 - 1e-9) or (k + 1) in rep.infeasible_steps
    # plan() is plan_report().positions
    assert np.array_equal(plan(x0, P0, Phi, Q, sensor, K, r, rho, sigma, inflate), rep.positions)


def test_plan_single_start_is_algorithm_4_and_never_better_than_eight():
    x0, P0, Phi, Q, sensor = setup(1e-6, 3.0, 11)
    one = ms.plan_report(x0, P0, Phi, Q, sensor, 4, 1.2, 0.2, 0.2, starts=1)
    eight = ms.plan_report(x0, P0, Phi, Q, sensor, 4, 1.2, 0.2, 0.2, starts=8)
    assert one.start == 0
    assert eight.objectives[eight.sweeps] <= one.objectives[one.sweeps] * (1 + 1e-12)


def test_banded_and_dense_solves_agree():
    rng = np.random.default_rng(5)
    x0, P0, Phis, Qs = random_model(rng, 12, 4)
    band = ms._banded_prior(P0, Phis, Qs)
    dirs = rng.normal(size=(12, 2))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    ab = ms._with_info(band, ms._infos(dirs, np.full(12, 0.3)), skip=4)
    rhs = ms._rhs(band, 5)
    Xb, Xd = ms._solve_banded(ab, rhs), ms._solve_dense(ab, rhs)
    assert np.max(np.abs(Xb - Xd)) <= 1e-10 * np.max(np.abs(Xd))
    # the band storage is the matrix: compare with A built densely here
    H = ms._dense_from_band(ab)
    assert np.allclose(H, H.T)
    # and whole plans agree (well-conditioned model, q = 1)
    x0, P0, Phi, Q, sensor = setup(1.0, 4.0, 2)
    a = ms.plan_report(x0, P0, Phi, Q, sensor, 6, 1.2, 0.2, 0.2, solver="banded")
    b = ms.plan_report(x0, P0, Phi, Q, sensor, 6, 1.2, 0.2, 0.2, solver="dense")
    assert np.allclose(a.objectives, b.objectives, rtol=1e-10)
    assert np.allclose(a.positions, b.positions, atol=1e-8)


def test_plan_k1_matches_chapter3_one_step_solver():
    from activesense.tracking import Sensor, optimal_single

    for seed in range(5):
        x0, P0, Phi, Q, sensor = setup(1.0, 5.0 + 3 * seed, seed)
        ps = plan(x0, P0, Phi, Q, sensor, 1, 1.2, 0.2, 0.2, inflate=False)
        x1 = Phi @ x0
        P1 = Phi @ P0 @ Phi.T + Q
        p = optimal_single(P1[:2, :2], sensor - x1[:2], 1.2, 0.2, Sensor(sigma_d=0.2))
        f_ch3 = kf_trace(x0, P0, [Phi], [Q], [p + x1[:2]], 0.2, False)
        f_plan = kf_trace(x0, P0, [Phi], [Q], ps, 0.2, False)
        assert f_plan == pytest.approx(f_ch3, rel=1e-9)
        osa = ms.one_step(x0, P0, Phi, Q, sensor, 1.2, 0.2, 0.2)
        assert np.allclose(osa, p + x1[:2])


def test_grid_search_finds_the_minimum_of_its_grid():
    x0, P0, Phi, Q, sensor = setup(1.0, 2.0, 4)
    got = ms.grid_search(x0, P0, Phi, Q, sensor, 2, 1.2, 0.2, 0.2, True, n_angles=6, n_radii=1)
    moves = [np.zeros(2)] + [
        1.2 * np.array([math.cos(a), math.sin(a)]) for a in np.arange(6) * np.pi / 3
    ]
    best = min(
        kf_trace(x0, P0, [Phi] * 2, [Q] * 2, [sensor + m1, sensor + m1 + m2], 0.2, True)
        for m1 in moves
        for m2 in moves
    )
    assert kf_trace(x0, P0, [Phi] * 2, [Q] * 2, got, 0.2, True) == pytest.approx(best, rel=1e-9)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"K": 0}, "K must"),
        ({"r": 0.0}, "r must"),
        ({"rho": -1.0}, "rho must"),
        ({"sigma": 0.0}, "sigma must"),
        ({"P0": np.eye(3)}, "P0 must have shape"),
        ({"Q": np.zeros((4, 4))}, "Q must be positive definite"),
        ({"sensor_pos": [1.0]}, "sensor_pos"),
        ({"Phi": np.zeros((3, 4, 4))}, "Phi must have shape"),
        ({"max_sweeps": 0}, "max_sweeps"),
    ],
)
def test_plan_validates(kwargs, match):
    x0, P0, Phi, Q, sensor = setup(1.0, 5.0, 0)
    args = dict(x0=x0, P0=P0, Phi=Phi, Q=Q, sensor_pos=sensor, K=2, r=1.2, rho=0.2, sigma=0.2)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        plan(**args)


def test_objective_rejects_a_sensor_on_the_predicted_target():
    x0, P0, Phi, Q, _ = setup(1.0, 5.0, 0)
    on = (Phi @ x0)[:2]
    with pytest.raises(ValueError, match="step"):
        objective(x0, P0, Phi, Q, np.array([on]), 0.2)


# ------------------------------------------------------- one start, warm start, rho margin


def grid_k(x0, P0, Phi, Q, sensor, K, r, rho_k, sigma, inflate, n_ang=24, n_rad=2):
    """Exhaustive search over K steps on a polar grid of moves (written here, covariance form):
    the smallest tr P_K(1:2, 1:2) over the sequences that keep ||p_S(k) - p_hat_T(k)|| >=
    rho_k, with rho_k given per step."""
    a = 2 * np.pi * np.arange(n_ang) / n_ang
    t = r * np.arange(1, n_rad + 1) / n_rad
    moves = np.vstack(
        [[0.0, 0.0], (t[:, None, None] * np.stack([np.cos(a), np.sin(a)], -1)).reshape(-1, 2)]
    )
    x, Pp = np.array(x0, float), np.array(P0, float)
    pos, P, ok = np.array([sensor], float), np.array([P0], float), np.ones(1, bool)
    for k in range(K):
        x = Phi @ x
        Pp = Phi @ Pp @ Phi.T + Q
        s2 = sigma**2 + (np.linalg.eigvalsh(Pp[:2, :2])[-1] if inflate else 0.0)
        pos = (pos[:, None] + moves[None]).reshape(-1, 2)
        ok = np.repeat(ok, len(moves)) & (np.linalg.norm(pos - x[:2], axis=1) >= rho_k[k])
        P = np.repeat(np.einsum("ij,mjk,lk->mil", Phi, P, Phi) + Q, len(moves), 0)
        P = _kf_update_batch(P, pos - x[:2], s2)
    f = np.where(ok, P[:, 0, 0] + P[:, 1, 1], np.inf)
    return float(f.min())


def prior_lambda_max(P0, Phi, Q, K):
    """lambda_max of the predicted position covariance P_k^-(1:2, 1:2), k = 1..K (closed form
    of a symmetric 2 x 2 eigenvalue, computed here)."""
    out, P = [], np.array(P0, float)
    for _ in range(K):
        P = Phi @ P @ Phi.T + Q
        a, b, c = P[0, 0], P[0, 1], P[1, 1]
        out.append(0.5 * (a + c) + math.hypot(0.5 * (a - c), b))
    return np.array(out)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("K", [1, 2, 3])
def test_one_start_plan_is_as_good_as_a_dense_grid_far_from_the_target(K, seed):
    """Algorithm 4 from its one start (c_bar_0) against an exhaustive grid over K steps, 20 m
    from the target as at the start of Section 4.5: the continuous plan must not be worse than
    the grid's best (the grid's sequences are feasible plans too), up to 1 %."""
    q = (1.0, 1e-6)[seed % 2]
    x0, P0, Phi, Q, sensor = setup(q, 20.0, 40 + seed)
    ps = plan(x0, P0, Phi, Q, sensor, K, 1.2, 0.2, 0.2, starts=1)
    f_plan = kf_trace(x0, P0, [Phi] * K, [Q] * K, ps, 0.2, True)
    f_grid = grid_k(x0, P0, Phi, Q, sensor, K, 1.2, np.full(K, 0.2), 0.2, True)
    assert f_plan <= f_grid * 1.01


@pytest.mark.parametrize("seed", range(4))
def test_rho_margin_holds_in_the_plan_and_against_a_grid(seed):
    """With rho_sigmas = 3 every planned position keeps rho + 3 sqrt(lambda_max(P_k^-)) from
    the predicted target (P_k^- and lambda_max computed here), where the plain constraint lets
    the plan come closer (or the step is reported infeasible, Case IV); GBES and OSA keep them
    too. Not asserted, measured: near the constraint Gauss-Seidel is local, and in two of
    these four set-ups the plan (one start 3-5 %, eight starts 3 %) ended above the best
    sequence of a 49-move grid held to the same distances, its last step in Case IV."""
    K, r, rho, sigma = 3, 1.2, 0.2, 0.2
    x0, P0, Phi, Q, _ = setup(1e-6, 1.0, 60 + seed)
    # start 0.5 m outside the first margin (3-4 m here): feasible, and the margin binds
    d = rho + 3.0 * math.sqrt(prior_lambda_max(P0, Phi, Q, 1)[0]) + 0.5
    x0, P0, Phi, Q, sensor = setup(1e-6, d, 60 + seed)
    rho_k = rho + 3.0 * np.sqrt(prior_lambda_max(P0, Phi, Q, K))
    x_pred = [np.linalg.matrix_power(Phi, k) @ x0 for k in range(1, K + 1)]
    rep = ms.plan_report(x0, P0, Phi, Q, sensor, K, r, rho, sigma, rho_sigmas=3.0)
    assert np.allclose(rep.min_distances, rho_k, rtol=1e-10)
    dist = np.array([np.linalg.norm(rep.positions[k] - x_pred[k][:2]) for k in range(K)])
    for k in range(K):
        assert dist[k] >= rho_k[k] * (1 - 1e-9) or (k + 1) in rep.infeasible_steps
    steps = np.diff(np.vstack([sensor, rep.positions]), axis=0)
    assert np.all(np.linalg.norm(steps, axis=1) <= r * (1 + 1e-9))
    # the baselines keep the same distances
    g = ms.grid_search(x0, P0, Phi, Q, sensor, K, r, rho, sigma, True, 8, 1, rho_sigmas=3.0)
    dg = np.array([np.linalg.norm(g[k] - x_pred[k][:2]) for k in range(K)])
    f_g = grid_k(x0, P0, Phi, Q, sensor, K, r, rho_k, sigma, True, n_ang=8, n_rad=1)
    if np.isfinite(f_g):  # the same grid has feasible sequences: GBES returns one, the best
        assert np.all(dg >= rho_k * (1 - 1e-9))
        assert kf_trace(x0, P0, [Phi] * K, [Q] * K, g, sigma, True) == pytest.approx(f_g)
    o = ms.one_step(x0, P0, Phi, Q, sensor, r, rho, sigma, rho_sigmas=3.0)
    assert (
        np.linalg.norm(o - x_pred[0][:2]) >= rho_k[0] * (1 - 1e-9)
        or np.linalg.norm(sensor - x_pred[0][:2]) + r < rho_k[0]
    )


def test_rho_margin_binds_where_the_plain_constraint_comes_close():
    """The margin is not vacuous: 0.6 m from a target with a 0.5 m position sigma the plain
    plan comes within 1.7 m (rho + 3 sigma) of the predicted target at some step; the margin
    plan does not."""
    K, r, rho, sigma = 4, 1.2, 0.2, 0.2
    Phi, Q = cv_reference(DT, 1e-6)
    x0 = np.array([0.0, 0.0, -8.0, 6.0])
    P0 = np.diag([0.25, 0.25, 0.01, 0.01])
    sensor = np.array([0.6, 0.0])
    lam = prior_lambda_max(P0, Phi, Q, K)
    rho_k = rho + 3.0 * np.sqrt(lam)
    x_pred = np.array([(np.linalg.matrix_power(Phi, k) @ x0)[:2] for k in range(1, K + 1)])
    plain = ms.plan(x0, P0, Phi, Q, sensor, K, r, rho, sigma)
    margin = ms.plan_report(x0, P0, Phi, Q, sensor, K, r, rho, sigma, rho_sigmas=3.0)
    assert np.any(np.linalg.norm(plain - x_pred, axis=1) < rho_k)
    d = np.linalg.norm(margin.positions - x_pred, axis=1)
    assert all(d[k] >= rho_k[k] * (1 - 1e-9) or k + 1 in margin.infeasible_steps for k in range(K))
    # where infeasible (too close to get out in time), the sensor goes straight away (D')
    for k in margin.infeasible_steps:
        prev = sensor if k == 1 else margin.positions[k - 2]
        assert np.linalg.norm(margin.positions[k - 1] - prev) == pytest.approx(r, rel=1e-9)


def test_min_distances_closed_form_and_validation():
    rng = np.random.default_rng(2)
    x0, P0, Phis, Qs = random_model(rng, 3, 4)
    _, P_pred = ms.predict_horizon(x0, P0, Phis, Qs, 3)
    lam = []
    for k in range(1, 4):
        a, b, c = P_pred[k][0, 0], P_pred[k][0, 1], P_pred[k][1, 1]
        lam.append(0.5 * (a + c) + math.hypot(0.5 * (a - c), b))
    got = ms.min_distances(P_pred, 0.2, 2.5)
    assert np.allclose(got, 0.2 + 2.5 * np.sqrt(lam), rtol=1e-12)
    assert np.array_equal(ms.min_distances(P_pred, 0.2), np.full(3, 0.2))  # Eq. (4.14)
    with pytest.raises(ValueError, match="rho_sigmas"):
        ms.min_distances(P_pred, 0.2, -1.0)
    with pytest.raises(ValueError, match="rho must"):
        ms.min_distances(P_pred, 0.0, 1.0)


def test_shift_plan_and_warm_start():
    ps = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 1.5]])
    assert np.array_equal(ms.shift_plan(ps), [[1.0, 0.5], [2.0, 1.5], [3.0, 2.5]])
    assert np.array_equal(ms.shift_plan(ps[:1]), ps[:1])
    with pytest.raises(ValueError, match="positions"):
        ms.shift_plan(np.zeros((0, 2)))
    # a warm start is Algorithm 4 from that guess: objective history[0] is the guess's, and
    # the sweeps do not end above it when the guess is feasible (its own converged plan), up
    # to the 1e-5 relative agreement of the objective's two evaluations at q = 1e-6 (the
    # banded solve with Q^-1 ~ 1e9 against Eq. 4.24's kappa - quotient; docs/results.md)
    x0, P0, Phi, Q, sensor = setup(1e-6, 6.0, 5)
    first = ms.plan_report(x0, P0, Phi, Q, sensor, 4, 1.2, 0.2, 0.2)
    again = ms.plan_report(x0, P0, Phi, Q, sensor, 4, 1.2, 0.2, 0.2, init=first.positions)
    f_init = kf_trace(x0, P0, [Phi] * 4, [Q] * 4, first.positions, 0.2, True)
    assert again.objectives[0] == pytest.approx(f_init, rel=1e-7)
    assert again.objectives[again.sweeps] <= f_init * (1 + 1e-5)
    assert again.start == 0 and again.sweeps_run >= 1
    with pytest.raises(ValueError, match="init"):
        ms.plan_report(x0, P0, Phi, Q, sensor, 4, 1.2, 0.2, 0.2, init=np.zeros((3, 2)))
