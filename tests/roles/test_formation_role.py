"""The formation role (Chapter 2) as the runtime plays it: the leader on its plan, the
followers' relative-pose prior and leader noise, their commands in the leader's planned frame.
Each expectation computed independently: Monte Carlo, central differences, a finely stepped
unicycle, the library's own predict/update chain."""

import numpy as np
import pytest

from activesense.estimation import planar
from activesense.estimation.angles import wrap_angle
from activesense.estimation.metrics import to_local
from activesense.formation import follower as fo
from activesense.roles.strategies import (
    Belief,
    Formation,
    leader_noise_jacobian,
    relative_prior,
    strategy_for,
)
from activesense.runtime import scenario as sc


def test_relative_prior_against_monte_carlo():
    """P0 of the linearized relative pose against the sample covariance of the exact relative
    pose of 400,000 drawn pose pairs (sampling error of a variance ~ sqrt(2 / n) = 0.2%)."""
    L, F = np.array([1.0, -2.0, 0.4]), np.array([-1.5, 0.5, -0.3])
    sig = np.array([0.05, 0.05, 0.02])
    x0, P0 = relative_prior(L, F, sig)
    rng = np.random.default_rng(7)
    n = 400_000
    Ls = L + sig * rng.standard_normal((n, 3))
    Fs = F + sig * rng.standard_normal((n, 3))
    c, s = np.cos(Ls[:, 2]), np.sin(Ls[:, 2])
    d = Fs[:, :2] - Ls[:, :2]
    rel = np.c_[c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], Fs[:, 2] - Ls[:, 2]]
    np.testing.assert_allclose(x0[:2], to_local(L, F[:2]), atol=1e-15)
    assert x0[2] == pytest.approx(F[2] - L[2], abs=1e-15)
    scale = np.sqrt(np.outer(np.diag(P0), np.diag(P0)))
    np.testing.assert_allclose(np.cov(rel.T) / scale, P0 / scale, atol=0.01)
    # the leader's heading term is no small part: without it the variances are 2 sigma^2
    assert P0[0, 0] > 1.5 * 2 * sig[0] ** 2


@pytest.mark.parametrize("wL", [0.0, 0.3], ids=["straight-leader", "turning-leader"])
def test_leader_noise_jacobian_matches_central_differences(wL):
    x, uF, dt, eps = np.array([-2.4, 1.7, 0.5]), (0.9, -0.2), 0.125, 1e-6
    G = leader_noise_jacobian(x, dt)
    cols = []
    for j in range(2):
        e = np.zeros(2)
        e[j] = eps
        up = fo.motion(x, np.array([0.5, wL]) + e, uF, dt)
        dn = fo.motion(x, np.array([0.5, wL]) - e, uF, dt)
        cols.append((up - dn) / (2 * eps))
    np.testing.assert_allclose(G, np.stack(cols, axis=1), atol=1e-8)


def _turning(scn):
    return scn.with_overrides({"formation.leader_turn": 0.1})


@pytest.mark.parametrize("turn", [False, True], ids=["straight", "arc"])
def test_leader_commands_its_plan_whatever_its_estimate(turn):
    """The leader's command is its plan's position of the next step: a straight line (an arc)
    from its spawn pose, here a finely stepped Euler integration; the fused estimate (here
    off by a metre) does not enter."""
    scn = sc.load("formation")
    scn = _turning(scn) if turn else scn
    st = strategy_for(scn)
    vL, wL = scn.formation.leader_speed, scn.formation.leader_turn
    for k in (0, 7, 399):
        T = (k + 1) * scn.dt
        n = 20_000
        h = T / n
        pose = np.zeros(3)
        for _ in range(n):
            pose = pose + h * np.array([vL * np.cos(pose[2]), vL * np.sin(pose[2]), wL])
        got = st.next_position(Belief(0, k, np.array([1.0, -1.0, 0.5]), None))
        np.testing.assert_allclose(got, pose[:2], atol=1e-4 * max(1.0, vL * T))
        if not turn:
            np.testing.assert_array_equal(got, [vL * T, 0.0])


def test_a_follower_commands_a_point_of_its_disk_in_the_leaders_planned_frame():
    scn = sc.load("formation")
    st = strategy_for(scn)
    rng = np.random.default_rng(3)
    for i in (1, 2):
        p0 = planar.formation_slot(i, scn.formation.distance)
        r = scn.formation.radius_frac * np.hypot(*p0)
        f = st.init_local(i)
        for k in (0, 25, 1000):
            # a filter somewhere near the slot, as after some steps
            x = f.x + np.r_[0.2 * rng.standard_normal(2), 0.5 * rng.standard_normal()]
            local = type(f)(x, f.P * (1 + rng.uniform()))
            cmd = st.next_position(Belief(i, k, np.zeros(3), None, None, local))
            p = to_local(st.leader_plan(k + 1), cmd)
            assert np.hypot(*(p - p0)) <= r * (1 + 1e-9)


def test_without_leader_noise_a_step_is_the_dissertations_predict_then_update():
    """sigma_leader = 0: the filter's step is Eqs. (2.8)-(2.12) of the library, tick by tick."""
    scn = sc.load("formation", {"robots.motion_noise": 0.0})
    st = strategy_for(scn)
    assert st.sigma_leader == 0.0
    f = st.init_local(1)
    v, w, dt = np.array([0.0, 0.6, 0.6, 0.6]), np.array([0.8, 0.0, 0.01, 0.0]), np.full(4, 0.125)
    rel = np.array([[2.0, 3.1, 0.2], [0.0, 3.0, 2.5]])  # robot 2's row is not the leader's
    got = st.step_local(f, v, w, dt, rel)
    noise = fo.FollowerNoise(scn.robots.sigma_v, scn.robots.sigma_omega)
    x, P = f.x, f.P
    for vj, wj, dj in zip(v, w, dt, strict=True):
        x, P = fo.predict(x, P, (scn.formation.leader_speed, 0.0), (vj, wj), dj, noise)
    x, P = fo.update(x, P, 2.5, scn.cl.sigma_bearing)
    np.testing.assert_allclose(got.x, x, rtol=0, atol=1e-15)
    np.testing.assert_allclose(got.P, P, rtol=0, atol=1e-15)


def test_leader_noise_adds_gl_ql_glt_per_tick():
    scn = sc.load("formation")
    st = strategy_for(scn)
    s0 = strategy_for(scn.with_overrides({"robots.motion_noise": 0.0}))
    assert st.sigma_leader == scn.robots.motion_noise > 0
    f = st.init_local(2)
    one = (np.array([0.6]), np.array([0.02]), np.array([0.125]))
    got = st.step_local(f, *one, np.zeros((0, 3)))
    ref = s0.step_local(f, *one, np.zeros((0, 3)))
    G = leader_noise_jacobian(f.x, 0.125)
    np.testing.assert_allclose(got.P - ref.P, st.sigma_leader**2 * G @ G.T, atol=1e-15)
    np.testing.assert_array_equal(got.x, ref.x)


def test_formation_parameters_are_validated():
    st = strategy_for(sc.load("formation"))
    with pytest.raises(ValueError, match="sigma_leader.*-0.1"):
        Formation(**{**st.__dict__, "sigma_leader": -0.1})
    with pytest.raises(ValueError, match="spawn"):
        Formation(**{**st.__dict__, "spawn": np.zeros(3)})


def test_the_initial_relative_pose_is_the_spawn_poses():
    """A scenario's own initial poses: the followers start from them, not from the slots."""
    poses = [[0.0, 0.0, 0.2], [-2.0, 2.5, -0.1], [-3.0, -1.0, 0.4]]
    scn = sc.load("formation", {"initial_poses": poses})
    st = strategy_for(scn)
    for i in (1, 2):
        f = st.init_local(i)
        np.testing.assert_allclose(f.x[:2], to_local(poses[0], poses[i][:2]), atol=1e-15)
        assert f.x[2] == pytest.approx(wrap_angle(poses[i][2] - poses[0][2]), abs=1e-15)
