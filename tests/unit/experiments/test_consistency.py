"""Consistency (issue 7): the NEES machinery against closed forms and synthetic filters, the
fusion center's cross-covariance bookkeeping against a joint EKF, and a small Monte Carlo of
the default scenario inside its chi-square bounds."""

import argparse
import json
import math

import numpy as np
import pytest

from activesense.cl import cl_update, jacobian, relative_predict
from activesense.cl.observations import relative_observations
from activesense.estimation import ekf
from activesense.estimation import measurement as meas
from activesense.estimation.angles import wrap_angle
from activesense.estimation.consider import target_update
from activesense.experiments import consistency as cons
from activesense.roles import fusion, robot, sim
from activesense.roles.fusion import FusionState
from activesense.roles.params import FusionParams, RobotParams, SimParams, TargetModel
from activesense.roles.robot import OwnFilter
from activesense.roles.sim import World
from activesense.runtime import inprocess
from activesense.runtime import scenario as sc


def _spd(rng, n, scale=1.0):
    A = rng.standard_normal((n, n))
    return scale * (A @ A.T / n + 0.2 * np.eye(n))


def _chi2_cdf_even(x, nu):
    """chi-square CDF for even nu, closed form: 1 - exp(-x/2) sum_{k < nu/2} (x/2)^k / k!."""
    h = x / 2.0
    term, s = 1.0, 0.0
    for k in range(nu // 2):
        if k:
            term *= h / k
        s += term
    return 1.0 - math.exp(-h) * s


# ---------------------------------------------------------------------------------------------
# NEES, bounds, verdict
# ---------------------------------------------------------------------------------------------


def test_nees_is_the_quadratic_form_and_has_the_chi2_mean():
    rng = np.random.default_rng(0)
    P = _spd(rng, 4)
    M = 40000
    e = rng.standard_normal((M, 4)) @ np.linalg.cholesky(P).T  # e ~ N(0, P)
    eps = cons.nees(e, np.broadcast_to(P, (M, 4, 4)))
    ref = np.einsum("mi,ij,mj->m", e, np.linalg.inv(P), e)
    np.testing.assert_allclose(eps, ref, rtol=1e-10)
    # E = n, Var = 2n: the sample mean is within 5 standard errors of 4
    assert abs(eps.mean() - 4.0) < 5.0 * math.sqrt(8.0 / M)
    assert abs(eps.var() - 8.0) < 0.5


def test_nees_rejects_bad_input():
    with pytest.raises(ValueError, match="positive definite"):
        cons.nees(np.ones(2), np.diag([1.0, -1.0]))
    with pytest.raises(ValueError, match="shape"):
        cons.nees(np.ones(3), np.eye(2))


@pytest.mark.parametrize("dof,runs", [(2, 10), (4, 50), (3, 20)], ids=["2x10", "4x50", "3x20"])
def test_bounds_are_the_chi2_quantiles(dof, runs):
    lo, hi = cons.bounds(dof, runs)
    nu = dof * runs  # even in every case: the closed-form CDF applies
    assert _chi2_cdf_even(lo * runs, nu) == pytest.approx(0.025, abs=1e-9)
    assert _chi2_cdf_even(hi * runs, nu) == pytest.approx(0.975, abs=1e-9)
    assert lo < dof < hi


def test_pose_error_wraps_the_heading():
    e = cons.pose_error([[0.0, 0.0, 3.1]], [[1.0, -1.0, -3.1]])
    np.testing.assert_allclose(e, [[-1.0, 1.0, 6.2 - 2 * math.pi]], atol=1e-12)


def _synthetic(scale, runs=50, steps=100, n=4, seed=1):
    """A filter whose errors are N(0, P) but which claims ``scale * P``."""
    rng = np.random.default_rng(seed)
    P = _spd(rng, n)
    e = rng.standard_normal((runs, steps, n)) @ np.linalg.cholesky(P).T
    return cons.nees(e, np.broadcast_to(scale * P, (runs, steps, n, n)))


def test_an_honest_filter_passes_and_a_lying_one_is_flagged():
    honest = cons.verdict("honest", _synthetic(1.0), 4)
    assert honest.consistent and honest.inside >= 0.9
    assert honest.mean_lo < 4.0 < honest.mean_hi
    over = cons.verdict("over", _synthetic(0.25), 4)  # claims half the standard deviation
    assert not over.consistent and over.above > 0.99 and over.mean == pytest.approx(16, rel=0.1)
    under = cons.verdict("under", _synthetic(4.0), 4)  # claims twice the standard deviation
    assert not under.consistent and under.below > 0.99


# ---------------------------------------------------------------------------------------------
# The fusion center's bookkeeping, against a joint EKF of [robots; target]
# ---------------------------------------------------------------------------------------------


def _joint_prior(scn, rng):
    """A joint prior of [robots (3N); target (4)] with a real robots-target correlation."""
    N = scn.robots.count
    x = FusionParams.from_scenario(scn).spawn.copy()
    x[:, :2] += 0.1 * rng.standard_normal((N, 2))
    n = 3 * N + 4
    L = 0.05 * rng.standard_normal((n, n))
    P = L @ L.T + np.diag(np.r_[np.tile([0.01, 0.01, 0.001], N), [0.5, 0.5, 0.05, 0.05]])
    tx = np.array([0.3, -0.2, 0.3, 0.1])
    return x, P, tx


def _second_order_fd(f, delta, P_d, h=1e-4):
    """1/2 tr(H_a P H_b P) with the Hessians of f by central differences."""
    m = len(f(delta))
    Hs = np.zeros((m, 2, 2))
    for a in range(2):
        for b in range(2):
            ea, eb = np.eye(2)[a] * h, np.eye(2)[b] * h
            Hs[:, a, b] = (
                f(delta + ea + eb) - f(delta + ea - eb) - f(delta - ea + eb) + f(delta - ea - eb)
            ) / (4 * h * h)
    return np.array(
        [[0.5 * np.trace(Hs[a] @ P_d @ Hs[b] @ P_d) for b in range(m)] for a in range(m)]
    )


def _h(sensor):
    def f(delta):
        out = []
        if sensor.kappa_d:
            out.append(np.hypot(delta[0], delta[1]))
        if sensor.kappa_theta:
            out.append(np.arctan2(delta[1], delta[0]))
        return np.array(out)

    return f


def test_target_update_is_the_target_part_of_a_joint_ekf_update():
    scn = sc.load("default")
    rng = np.random.default_rng(3)
    x, P, tx = _joint_prior(scn, rng)
    n = 3 * scn.robots.count
    P_RR, C, tP = P[:n, :n], P[:n, n:], P[n:, n:]
    sensors = FusionParams.from_scenario(scn).sensors
    targets = [meas.measure(tx[:2] + 0.1, x[i, :2], sensors[i]) + 0.01 for i in scn.robot_ids]
    got_x, got_P, got_C = target_update(tx, tP, x, P_RR, targets, sensors, C)
    # reference: one EKF update of the joint state, with the noise's second-order term
    # from finite-difference Hessians
    H_rows, r_rows, R_blocks = [], [], []
    for i, z in enumerate(targets):
        sensor = sensors[i]
        H = meas.jacobian(tx[:2], x[i, :2], sensor)
        Hf = np.zeros((len(z), n + 4))
        Hf[:, 3 * i : 3 * i + 2] = -H
        Hf[:, n : n + 2] = H
        H_rows.append(Hf)
        r_rows.append(meas.residual(z, meas.measure(tx[:2], x[i, :2], sensor), sensor))
        D = np.zeros((2, n + 4))
        D[:, n : n + 2] = np.eye(2)
        D[:, 3 * i : 3 * i + 2] = -np.eye(2)
        P_d = D @ P @ D.T
        R2 = _second_order_fd(_h(sensor), tx[:2] - x[i, :2], P_d)
        R_blocks.append(meas.noise_cov(sensor) + R2)
    m = sum(len(b) for b in R_blocks)
    R = np.zeros((m, m))
    j = 0
    for b in R_blocks:
        R[j : j + len(b), j : j + len(b)] = b
        j += len(b)
    X, PX, _ = ekf.update(np.r_[x.ravel(), tx], P, np.concatenate(r_rows), np.vstack(H_rows), R)
    np.testing.assert_allclose(got_x, X[n:], atol=1e-6)
    np.testing.assert_allclose(got_P, PX[n:, n:], atol=1e-7)
    np.testing.assert_allclose(got_C, PX[:n, n:], atol=1e-7)  # Schmidt's P_RT is the joint's


def test_fusion_step_carries_the_cross_covariance_like_a_joint_ekf():
    """CL update then target update then prediction of fusion_step, against the same three
    stages run as EKF updates of the joint state [robots; target]."""
    scn = sc.load("default")
    rng = np.random.default_rng(5)
    x, P, tx = _joint_prior(scn, rng)
    N, n = scn.robots.count, 3 * scn.robots.count
    fp = FusionParams.from_scenario(scn)
    fs = FusionState(x, P, tx, P[n:, n:])
    states = [OwnFilter(x[i], P[3 * i : 3 * i + 3, 3 * i : 3 * i + 3]) for i in range(N)]
    none = tuple((np.zeros(0),) * 3 for _ in range(N))
    world = World(0, x + 0.02, np.r_[tx[:2] + 0.2, tx[2:]], none)
    sensing = sim.sense(SimParams.from_scenario(scn), world, np.random.default_rng(7))
    assert all(len(s.rel) == N - 1 and s.target.size for s in sensing)
    fs2, out = fusion.step(fp, fs, states, sensing)
    # 1. CL: one batch EKF update of the joint state (zero Jacobian on the target)
    pairs = np.array([[i, int(r[0])] for i, s in enumerate(sensing) for r in s.rel])
    z = np.concatenate([s.rel[:, 1:] for s in sensing])
    r = z - relative_predict(x, pairs)
    r[:, 1] = wrap_angle(r[:, 1])
    H = np.hstack([jacobian(x, pairs).toarray(), np.zeros((2 * len(pairs), 4))])
    Rn = np.kron(np.eye(len(pairs)), np.diag([scn.cl.sigma_range**2, scn.cl.sigma_bearing**2]))
    X, PX, _ = ekf.update(np.r_[x.ravel(), tx], P, r.ravel(), H, Rn)
    X[2:n:3] = wrap_angle(X[2:n:3])
    np.testing.assert_allclose(out.x.ravel(), X[:n], atol=1e-9)
    np.testing.assert_allclose(out.P, PX[:n, :n], atol=1e-9)
    # 2. target: the joint update's target part (the previous test checks target_update)
    xR = X[:n].reshape(N, 3)
    targets = [s.target for s in sensing]
    tx2, tP2, C2 = target_update(X[n:], PX[n:, n:], xR, PX[:n, :n], targets, fp.sensors, PX[:n, n:])
    np.testing.assert_allclose(out.x_post, tx2, atol=1e-8)
    np.testing.assert_allclose(out.P_post, tP2, atol=1e-8)
    # 3. prediction: P_RT <- P_RT Phi^T, kept in the fusion state for the next step
    model = TargetModel.of_scenario(scn)
    Phi, Q = model.Phi, model.Q
    np.testing.assert_allclose(out.x_pred, Phi @ tx2, atol=1e-8)
    np.testing.assert_allclose(fs2.P[:n, n:], C2 @ Phi.T, atol=1e-8)
    np.testing.assert_allclose(fs2.P[n:, n:], Phi @ tP2 @ Phi.T + Q, atol=1e-8)
    np.testing.assert_allclose(fs2.tP, fs2.P[n:, n:], atol=0)


def test_two_robots_on_top_of_each_other_are_not_linearized():
    scn = sc.load("default")
    x = FusionParams.from_scenario(scn).spawn.copy()
    s_r, s_b = scn.cl.sigma_range, scn.cl.sigma_bearing
    x[1, :2] = x[0, :2] + [0.1, 0.0]  # 0.1 m < 3 sigma_range = 0.15 m
    rels = [np.array([[1, 0.1, 0.0], [2, 10.0, 0.1]]), np.zeros((0, 3)), np.zeros((0, 3))]
    obs, skipped = relative_observations(rels, s_r, s_b, x)
    assert skipped == 1 and obs.pairs.tolist() == [[0, 2]]
    x[1, :2] = x[0, :2] + [0.2, 0.0]
    obs, skipped = relative_observations(rels, s_r, s_b, x)
    assert skipped == 0 and len(obs) == 2


def test_cl_update_of_the_session_equals_cl_update_alone_without_a_target():
    """Without a target the fusion state is the robots' alone, as before."""
    scn = sc.load("cl")
    sp, rp, fp = (X.from_scenario(scn) for X in (SimParams, RobotParams, FusionParams))
    fs = fusion.init(fp)
    assert fs.P.shape == (12, 12) and fs.tx.size == 0
    rng = np.random.default_rng(2)
    world = sim.init(sp, rng)
    sensing = sim.sense(sp, world, rng)
    states = [robot.init(rp, i) for i in scn.robot_ids]
    fs2, out = fusion.step(fp, fs, states, sensing)
    rels = [s.rel for s in sensing]
    obs, _ = relative_observations(rels, scn.cl.sigma_range, scn.cl.sigma_bearing)
    ref = cl_update(fs.x.ravel(), fs.P, obs, method=scn.cl.method)
    np.testing.assert_allclose(out.x.ravel(), ref.x, atol=1e-12)
    np.testing.assert_allclose(out.P, ref.P, atol=1e-12)
    assert fs2.P.shape == (12, 12)


# ---------------------------------------------------------------------------------------------
# The Monte Carlo on the default scenario
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def study():
    return cons.run_study(sc.load("default").with_overrides(steps=40), runs=20, seed=0)


def test_the_default_scenario_is_consistent(study):
    """20 runs x 40 steps, seeds 0..19 (deterministic). Criterion: for the target (4 and 2
    dof), each robot's CL pose (3) and the joint pose (9), the average NEES is inside its
    two-sided 95% chi-square bounds at >= 90% of the steps (95% expected), and the dof is
    inside the 95% confidence interval of the time-averaged NEES (from the spread over runs).

    The fraction of steps is a noisy statistic here: the steps of a run are correlated (CL
    cannot observe the team's common translation, whose error is a random walk), so other
    seed sets of this size measured 82.5-100% for the same filter; before the fixes the
    target reached 47.5% on these seeds (mean NEES 5.3 against 4)."""
    for name, v in study["verdicts"].items():
        assert v.inside >= 0.9, (name, v)
        assert v.mean_lo < v.dof < v.mean_hi, (name, v)


def test_run_once_follows_the_inprocess_run():
    """The study plays the same session as ``activesense run --inprocess`` (same ring)."""
    scn = sc.load("default").with_overrides(steps=15, seed=4)
    assert cons.run_once(scn)["sweeps"] == inprocess.run(scn)["sweeps"]


def test_the_command_writes_csv_json_png(tmp_path, capsys):
    from activesense.launch_scripts.experiments import consistency as command

    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    args = parser.parse_args(
        ["--runs", "3", "--steps", "5", "--out", str(tmp_path), "--quiet", "--json"]
    )
    assert command.main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary["estimators"]) == {
        "target",
        "target_pos",
        "robot0",
        "robot1",
        "robot2",
        "joint",
    }
    assert summary["estimators"]["joint"]["dof"] == 9
    lines = (tmp_path / "nees.csv").read_text().splitlines()
    assert len(lines) == 6 and lines[0].startswith("step,time,target_avg")
    assert (tmp_path / "nees.png").stat().st_size > 0
    assert json.loads((tmp_path / "summary.json").read_text())["runs"] == 3
