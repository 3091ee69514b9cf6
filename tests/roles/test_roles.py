"""The roles: the ring is Algorithm 2 as the tracking library implements it, every robot
behaviour is reached through the strategy registry, and the in-process run is deterministic."""

import dataclasses

import numpy as np
import pytest

from activesense.roles import fusion, ring, robot, sim
from activesense.roles.params import FusionParams, RingParams, RobotParams, SimParams
from activesense.roles.strategies import (
    STRATEGIES,
    Belief,
    keep_within,
    strategy_class,
    strategy_for,
)
from activesense.runtime import inprocess
from activesense.runtime import scenario as sc
from activesense.tracking import gsr


def _fusion_output(scn, seed):
    sp, rp, fp = (X.from_scenario(scn) for X in (SimParams, RobotParams, FusionParams))
    rng = np.random.default_rng(seed)
    world = sim.init(sp, rng)
    sensing = sim.sense(sp, world, rng)
    filters = [
        robot.propagate(rp, robot.init(rp, i), s.v, s.omega, s.dt)
        for i, s in zip(scn.robot_ids, sensing, strict=True)
    ]
    return fusion.step(fp, fusion.init(fp), filters, sensing)[1]


@pytest.mark.parametrize("robots", [1, 3, 6])
@pytest.mark.parametrize("seed", [0, 1])
def test_turn_by_turn_ring_equals_the_library_gsr(robots, seed):
    scn = sc.load("default").with_overrides(robots_count=robots)
    out = _fusion_output(scn, seed)
    rp = RingParams.from_scenario(scn)
    turns = ring.run(rp, out)
    sensors = rp.sensors_in(out.order)
    ps, info = gsr(
        out.P_pred[:2, :2],
        out.cs,
        scn.robots.v_max * scn.dt,
        scn.robots.rho,
        sensors,
        max_sweeps=scn.ring.max_sweeps,
        rtol=scn.ring.rtol,
        return_info=True,
    )
    assert turns[-1].done and turns[-1].sweep + 1 == info["sweeps"]
    assert len(turns) == info["sweeps"] * robots
    np.testing.assert_allclose(turns[-1].ss, ps, rtol=0, atol=1e-9)
    np.testing.assert_allclose(turns[-1].objective, info["objectives"][-1], rtol=1e-9)


def test_ring_setup_keeps_the_present_robots_and_their_objective():
    scn = sc.load("default").with_overrides(robots_count=4)
    out = _fusion_output(scn, 2)
    rp = RingParams.from_scenario(scn)
    cut = ring.setup(rp, out, {0, 2, 3})
    assert cut.order.tolist() == [0, 2, 3]
    np.testing.assert_array_equal(cut.cs, out.cs[[0, 2, 3]])
    from activesense.tracking import objective

    want = objective(out.P_pred[:2, :2], cut.cs, rp.sensors_in([0, 2, 3]))
    np.testing.assert_allclose(cut.objective0, want, rtol=1e-12)
    assert ring.setup(rp, out, {0, 1, 2, 3}) is out


def test_every_role_has_one_strategy_and_only_trackers_ring():
    assert set(STRATEGIES) == {"tracker", "multistep", "cl", "formation", "replay"}
    assert [n for n, c in STRATEGIES.items() if c.uses_ring] == ["tracker"]
    with pytest.raises(ValueError, match="expected one of"):
        strategy_class("nobody")


def test_tracker_goes_to_the_predicted_target_plus_its_proposal_or_holds():
    scn = sc.load("default")
    out = _fusion_output(scn, 0)
    turns = ring.run(RingParams.from_scenario(scn), out)
    st = strategy_for(scn)
    pose = np.array([1.0, 2.0, 0.3])
    s1 = ring.final_proposal(turns, out.order, 1)
    got = st.next_position(Belief(1, 0, pose, out, s1))
    np.testing.assert_array_equal(got, out.x_pred[:2] + turns[-1].ss[1])
    np.testing.assert_array_equal(st.next_position(Belief(1, 0, pose, out)), pose[:2])


def test_tracker_float_path_is_keep_within_to_the_bit():
    """The command on floats (float64 arrays) equals x_pred + keep_within(s) on arrays, inside
    and beyond the kept range, and the array path takes what the float path declines."""
    scn = sc.load("default")
    out = _fusion_output(scn, 0)
    st = strategy_for(scn)
    rng = np.random.default_rng(5)
    pose = np.zeros(3)
    for scale in (0.1, 1.0, 10.0, 1e3):
        for _ in range(50):
            s = rng.normal(scale=scale, size=2)
            want = np.asarray(out.x_pred[:2], dtype=float) + keep_within(s, st.keep)
            got = st.next_position(Belief(1, 0, pose, out, s))
            np.testing.assert_array_equal(got, want)
            s32 = s.astype(np.float32)  # declined by the float path: the arrays' path
            want32 = np.asarray(out.x_pred[:2], dtype=float) + keep_within(s32, st.keep)
            np.testing.assert_array_equal(st.next_position(Belief(1, 0, pose, out, s32)), want32)


def test_circle_path_waypoint_is_on_the_spawn_circle_half_speed():
    scn = sc.load("cl")
    st = strategy_for(scn)
    R, n = scn.robots.spawn_radius, scn.robots.count
    w = 0.5 * scn.robots.v_max / R
    for i, k in [(0, 0), (2, 5)]:
        got = st.next_position(Belief(i, k, np.zeros(3), None))
        a = 2 * np.pi * i / n + w * scn.dt * (k + 1)
        np.testing.assert_allclose(got, [R * np.cos(a), R * np.sin(a)], atol=1e-12)


def test_inprocess_is_deterministic():
    scn = sc.load("default").with_overrides(steps=3)
    a, b = inprocess.run(scn), inprocess.run(scn)
    assert a["sweeps"] == b["sweeps"] and len(a["latency_ns"]) == 3


def test_robot_propagate_compiled_path_equals_the_checked_one():
    """Decoded odometry (contiguous float64 arrays) goes straight to the compiled loop; any
    other input through the checked library call, with the same result, and bad input still
    raises there."""
    rp = RobotParams.from_scenario(sc.load("default"))
    f = robot.init(rp, 0)
    rng = np.random.default_rng(3)
    v, w = rng.uniform(0, 1, 4), rng.uniform(-0.5, 0.5, 4)
    dt = np.full(4, 0.025)
    assert robot._kernel_ready(v, w, dt)
    fast = robot.propagate(rp, f, v, w, dt)
    checked = robot.propagate(rp, f, list(v), list(w), list(dt))  # lists: the checked path
    assert not robot._kernel_ready(list(v), w, dt)
    for name in ("pose", "cov", "phi"):
        np.testing.assert_allclose(getattr(fast, name), getattr(checked, name), atol=1e-12)
    strided = np.repeat(v, 2)[::2]  # not contiguous: the checked path
    assert not robot._kernel_ready(strided, w, dt)
    np.testing.assert_allclose(robot.propagate(rp, f, strided, w, dt).pose, fast.pose, atol=1e-12)
    assert not robot._kernel_ready(v, w, dt[:3])  # lengths differ: the checked path raises
    with pytest.raises(ValueError, match="shapes"):
        robot.propagate(rp, f, v, w, dt[:3])
    with pytest.raises(ValueError, match="dt >= 0"):
        robot.propagate(rp, f, [0.1], [0.0], [-1.0])


def _scalar_turn(monkeypatch, *args):
    """ring.turn on its scalar and library path (the compiled call declined)."""
    with monkeypatch.context() as mp:
        mp.setattr(ring, "_turn_compiled", lambda *a: None)
        return ring.turn(*args)


@pytest.mark.parametrize("robots", [1, 4, 20])
def test_compiled_turn_is_the_scalar_turn_to_the_bit(monkeypatch, robots):
    """The compiled turn (tracking._kernel.ring_turn) gives exactly the scalar path's numbers,
    proposal, proposals and objective, on random priors and proposals, every turn, with and
    without the objective; Algorithm 1's four cases all arise (c inside, near and far beyond
    rho)."""
    rp = RingParams.from_scenario(sc.load("default").with_overrides(robots_count=robots))
    order = list(rp.members)
    rng = np.random.default_rng(robots)
    for _ in range(60):
        A = rng.standard_normal((4, 4))
        P = A @ A.T + rng.uniform(0.01, 2.0) * np.eye(4)
        scale = rng.choice([0.5 * rp.rho, 2 * rp.rho, 10 * rp.rho])
        cs = rng.uniform(-scale, scale, (robots, 2))
        ss = cs + rng.uniform(-rp.r, rp.r, (robots, 2))
        for t in range(robots):
            evaluate = bool(rng.integers(2))
            fast = ring._turn_compiled(rp, P, cs, ss, t, evaluate, order)
            assert fast is not None
            want = _scalar_turn(monkeypatch, rp, P, cs, ss, t, evaluate, order)
            np.testing.assert_array_equal(fast[0], want[0])
            np.testing.assert_array_equal(fast[1], want[1])
            assert fast[2] == want[2]
            assert not np.shares_memory(fast[1], ss)  # the caller's proposals untouched


def test_compiled_turn_declines_what_it_was_not_compiled_for(monkeypatch):
    """Anything but 2-D C-contiguous writeable float64 goes the scalar and library path, with
    the same result, and off the kernel's domain (a prior that is not positive definite) the
    library call still raises."""
    scn = sc.load("default").with_overrides(robots_count=3)
    out = _fusion_output(scn, 1)
    rp = RingParams.from_scenario(scn)
    order = out.order.tolist()
    P, cs = out.P_pred, out.cs
    want = _scalar_turn(monkeypatch, rp, P, cs, cs, 1, True, order)
    fortran = np.asfortranarray(P)
    frozen = P.copy()
    frozen.flags.writeable = False
    for p_in, ss_in in ((fortran, cs), (frozen, cs), (P, cs.astype(np.float32)), (P, cs[:2])):
        assert ring._turn_compiled(rp, p_in, cs, ss_in, 1, True, order) is None
    assert ring._turn_compiled(rp, P, cs, cs, 1, True, [0, 1, 99]) is None  # not a member
    got = ring.turn(rp, fortran, cs, cs, 1, True, order)
    np.testing.assert_array_equal(got[0], want[0])
    assert got[2] == want[2]
    assert ring._turn_compiled(rp, -P, cs, cs, 1, True, order) is None  # off the domain
    with pytest.raises(ValueError):
        ring.turn(rp, -P, cs, cs, 1, True, order)


@pytest.mark.parametrize("robots", [1, 4, 10])
def test_a_kept_ring_plays_the_turns_of_the_scalar_path(monkeypatch, robots):
    """ring.Ring settles the order, weights and checks once a step; its turns (those of
    ring.run and of a robot) are the scalar path's to the bit, turn by turn and to the stop;
    a fusion output it was not compiled for (a Fortran-ordered prior) plays the scalar path."""
    scn = sc.load("default").with_overrides(robots_count=robots)
    rp = RingParams.from_scenario(scn)
    for seed in range(4):
        out = _fusion_output(scn, seed)
        fast = ring.run(rp, out)
        assert ring.Ring(rp, out).w is not None  # the compiled path was taken
        with monkeypatch.context() as mp:
            mp.setattr(ring, "_kernel_turn", lambda *a: None)
            slow = ring.run(rp, out)
        fortran = dataclasses.replace(out, P_pred=np.asfortranarray(out.P_pred))
        assert ring.Ring(rp, fortran).w is None
        declined = ring.run(rp, fortran)
        for got in (fast, declined):
            assert len(got) == len(slow) >= len(out.order)
            for a, b in zip(got, slow, strict=True):
                assert (a.robot, a.sweep, a.turn, a.done) == (b.robot, b.sweep, b.turn, b.done)
                np.testing.assert_array_equal(a.s, b.s)
                np.testing.assert_array_equal(a.ss, b.ss)
                assert (a.objective, a.prev_objective) == (b.objective, b.prev_objective)
