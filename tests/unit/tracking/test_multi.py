"""GSR (Algorithm 2) and the baselines of Section 3.7."""

import math

import numpy as np
import pytest

from activesense.tracking import (
    Sensor,
    conditional_prior,
    gbes,
    gdc,
    gsr,
    gsr_converged,
    objective,
    objective_gradient,
    optimal_single,
    posterior_cov,
    random_motion,
    theta_arcs,
    theta_grid,
)
from activesense.tracking.geometry import project_feasible

DB = Sensor(sigma_d=2.0, sigma_theta=math.sqrt(0.5))
HETERO = [DB, Sensor(sigma_theta=0.5), Sensor(sigma_d=math.sqrt(2.0))]


def random_instance(rng, M):
    A = rng.normal(size=(2, 2))
    P = A @ A.T + 0.05 * np.eye(2)
    ang = rng.uniform(-np.pi, np.pi, M)
    dist = rng.uniform(1.5, 12.0, M)
    cs = np.stack([dist * np.cos(ang), dist * np.sin(ang)], axis=1)
    return P, cs, 1.2, 2.0


def feasible(ps, cs, r, rho, tol=1e-7):
    rs = np.minimum(r, np.hypot(cs[:, 0], cs[:, 1]))
    return np.all(np.hypot(*(ps - cs).T) <= rs + tol) and np.all(np.hypot(*ps.T) >= rho - tol)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("M", [2, 3])
def test_gsr_matches_gbes_within_one_percent(M, backend):
    rng = np.random.default_rng(10 + M)
    sensors = [DB] * M if M == 2 else HETERO
    f_gsr, f_gbes = [], []
    for _ in range(30 if M == 2 else 12):
        P, cs, r, rho = random_instance(rng, M)
        f_gsr.append(objective(P, gsr(P, cs, r, rho, sensors, backend=backend), sensors))
        f_gbes.append(objective(P, gbes(P, cs, r, rho, sensors), sensors))
    assert np.mean(f_gsr) <= 1.01 * np.mean(f_gbes)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_gsr_objective_never_increases_and_is_feasible(backend):
    rng = np.random.default_rng(1)
    for M in (2, 5, 12):
        for _ in range(8):
            P, cs, r, rho = random_instance(rng, M)
            sensors = [HETERO[i % 3] for i in range(M)]
            ps, info = gsr(
                P, cs, r, rho, sensors, max_sweeps=6, rtol=0.0, return_info=True, backend=backend
            )
            assert info["backend"] == backend
            objs = info["objectives"]
            assert all(b <= a * (1 + 1e-12) for a, b in zip(objs, objs[1:], strict=False))
            assert feasible(ps, cs, r, rho)
            assert math.isclose(objs[-1], objective(P, ps, sensors), rel_tol=1e-10)
            # rtol = 0: only an exact fixed point stops the sweeps early
            assert info["sweeps"] == 6 or objs[-1] == objs[-2]


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_gsr_turns_are_conditional_prior_then_optimal_single(backend):
    # one sweep, written out with the public pieces the distributed runtime uses
    rng = np.random.default_rng(2)
    P, cs, r, rho = random_instance(rng, 4)
    sensors = [HETERO[i % 3] for i in range(4)]
    ps = cs.copy()
    for i in range(4):
        others = [j for j in range(4) if j != i]
        Pi = conditional_prior(P, ps[others], [sensors[j] for j in others])
        ps[i] = optimal_single(Pi, cs[i], r, rho, sensors[i], backend=backend)
    got = gsr(P, cs, r, rho, sensors, max_sweeps=1, backend=backend)
    np.testing.assert_allclose(got, ps, atol=1e-9)


def test_gsr_stopping_rule():
    assert gsr_converged(1.0, 0.995, 0.01)
    assert not gsr_converged(1.0, 0.98, 0.01)
    assert gsr_converged(2.0, 2.0, 0.0)
    rng = np.random.default_rng(3)
    P, cs, r, rho = random_instance(rng, 3)
    _, info = gsr(P, cs, r, rho, [DB] * 3, return_info=True)
    objs = [info["objective_start"], *info["objectives"]]
    stops = [gsr_converged(a, b, 0.01) for a, b in zip(objs, objs[1:], strict=False)]
    assert info["sweeps"] <= 4
    assert (stops[-1] and not any(stops[:-1])) or (info["sweeps"] == 4 and not any(stops))


def test_blind_sensor_moves_to_nearest_feasible_point():
    P = np.diag([2.0, 1.0])
    cs = np.array([[6.0, 0.0], [0.0, 5.0]])
    for solver in (gsr, gbes, gdc):
        ps = solver(P, cs, 1.0, 2.0, [None, DB])
        np.testing.assert_allclose(ps[0], [5.0, 0.0], atol=1e-9)
    ps = random_motion(P, cs, 1.0, 2.0, [None, DB], np.random.default_rng(0))
    np.testing.assert_allclose(ps[0], [5.0, 0.0], atol=1e-9)
    # a blind sensor adds no information (Remark 6)
    np.testing.assert_allclose(posterior_cov(P, cs[:1], [None]), P)


def test_baselines_feasible_and_ordered():
    rng = np.random.default_rng(4)
    f = {k: [] for k in ("gsr", "gdc", "rm")}
    for _ in range(15):
        P, cs, r, rho = random_instance(rng, 3)
        for name, ps in (
            ("gsr", gsr(P, cs, r, rho, HETERO)),
            ("gdc", gdc(P, cs, r, rho, HETERO)),
            ("rm", random_motion(P, cs, r, rho, HETERO, rng)),
        ):
            assert feasible(ps, cs, r, rho), name
            f[name].append(objective(P, ps, HETERO))
    assert np.mean(f["gsr"]) <= np.mean(f["gdc"]) + 1e-12
    assert np.mean(f["gsr"]) <= np.mean(f["rm"])


def test_gradient_against_central_differences():
    rng = np.random.default_rng(5)
    P, cs, _, _ = random_instance(rng, 3)
    g = objective_gradient(P, cs, HETERO)
    e = 1e-6
    for i in range(3):
        for k in range(2):
            dp = np.zeros_like(cs)
            dp[i, k] = e
            fd = (objective(P, cs + dp, HETERO) - objective(P, cs - dp, HETERO)) / (2 * e)
            assert math.isclose(g[i, k], fd, rel_tol=1e-5, abs_tol=1e-9)


def test_theta_grid_lies_on_the_feasible_boundary_facing_the_target():
    rng = np.random.default_rng(6)
    for rho in (0.5, 4.2, 4.9, 7.0):
        c = np.array([3.0, 4.0])
        pts = theta_grid(c, 1.2, rho, 24)
        arcs = theta_arcs(c, 1.2, rho)
        if rho >= 6.2:
            assert len(pts) == 1
            continue
        assert pts.shape == (25, 2)
        on_disk = np.isclose(np.hypot(*(pts - c).T), 1.2)
        on_rho = np.isclose(np.hypot(*pts.T), rho)
        assert np.all(on_disk | on_rho)
        assert feasible(pts, np.tile(c, (25, 1)), 1.2, rho)
        # consecutive cell ends are close (one curve); equal arc lengths
        steps = np.hypot(*np.diff(pts, axis=0).T)
        total = sum(R * abs(sw) for (_, _, R, _, sw) in arcs)
        assert steps.max() <= total / 24 + 1e-9
    _ = rng


def test_projection_is_the_nearest_feasible_point():
    rng = np.random.default_rng(7)
    cs = rng.normal(size=(60, 2)) * 4
    rs = np.minimum(1.5, np.hypot(*cs.T))
    rhos = np.full(60, 2.0)
    ps = cs + rng.normal(size=(60, 2)) * 3
    q = project_feasible(ps, cs, rs, rhos)
    for i in range(60):
        t = np.linspace(0, 2 * np.pi, 4000)
        rr, tt = np.meshgrid(np.linspace(0, rs[i], 60), t)
        cand = cs[i] + np.stack([(rr * np.cos(tt)).ravel(), (rr * np.sin(tt)).ravel()], 1)
        cand = cand[np.hypot(*cand.T) >= rhos[i]]
        if cand.size == 0:
            continue
        dmin = np.hypot(*(cand - ps[i]).T).min()
        assert np.hypot(*(q[i] - ps[i])) <= dmin + 1e-9


def test_gsr_with_an_obstacle_stays_out_of_it():
    rng = np.random.default_rng(8)
    for _ in range(10):
        P, cs, r, rho = random_instance(rng, 3)
        # an obstacle on the first robot's way to the target
        ob = (cs[0] * (1 - 1.0 / np.linalg.norm(cs[0])), 0.6)
        ps, info = gsr(P, cs, r, rho, HETERO, obstacles=[ob], return_info=True)
        assert feasible(ps, cs, r, rho)
        assert np.all(np.hypot(*(ps - ob[0]).T) >= 0.6 - 1e-7)
        objs = info["objectives"]
        assert all(b <= a * (1 + 1e-12) for a, b in zip(objs, objs[1:], strict=False))


def test_gbes_refuses_exponential_blowup():
    P = np.eye(2)
    cs = np.tile([[5.0, 0.0]], (6, 1))
    with pytest.raises(ValueError, match="combinations"):
        gbes(P, cs, 1.0, 1.0, [DB] * 6)


@pytest.mark.parametrize(
    "kw, field",
    [({"rs": -1.0}, "rs"), ({"rhos": np.nan}, "rhos"), ({"cs": np.zeros((2, 3))}, "cs")],
)
def test_team_validation(kw, field):
    args = {
        "prior_cov": np.eye(2),
        "cs": np.array([[3.0, 0.0], [0.0, 3.0]]),
        "rs": 1.0,
        "rhos": 1.0,
        "sensors": [DB, DB],
    }
    args.update(kw)
    with pytest.raises(ValueError, match=field):
        gsr(**args)


def test_gsr_unknown_backend_raises_naming_it():
    with pytest.raises(ValueError, match="'cuda'"):
        gsr(np.eye(2), np.array([[3.0, 0.0], [0.0, 3.0]]), 1.0, 1.0, [DB, DB], backend="cuda")
