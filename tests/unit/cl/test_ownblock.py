"""A robot's own block in C (activesense/cl/_ownblock.c) against propagate_robot applied tick
by tick (the independent reference), and what it declines."""

from __future__ import annotations

import os

import numpy as np
import pytest

from activesense.cl.motion import propagate_robot
from activesense.estimation.angles import wrap_scalar
from activesense.roles import robot
from activesense.roles.params import RobotParams
from activesense.runtime import messages as m
from activesense.runtime import protocol as pr
from activesense.runtime import scenario as sc

try:
    from activesense.cl import _ownblock
except ImportError:  # .ci/run sets ACTIVESENSE_REQUIRE_WIRE: there, a missing build fails
    if os.environ.get("ACTIVESENSE_REQUIRE_WIRE"):
        pytest.fail("activesense.cl._ownblock was not built", pytrace=False)
    pytest.skip("installed without the C modules (no C compiler)", allow_module_level=True)


def _block(rng):
    A = rng.standard_normal((3, 3))
    cov = A @ A.T + 0.1 * np.eye(3)
    phi = np.eye(3) + 0.1 * rng.standard_normal((3, 3))
    pose = np.array([*rng.uniform(-20, 20, 2), rng.uniform(-np.pi, np.pi)])
    B = rng.standard_normal((2, 2))
    Q = B @ B.T * 0.01 + np.diag(rng.uniform(0.001, 0.1, 2))  # a full 2x2, not only diagonal
    return pose, cov, phi, Q


@pytest.mark.parametrize("n", [0, 1, 4, 17])
def test_c_ticks_equal_propagate_robot_tick_by_tick(n):
    rng = np.random.default_rng(100 + n)
    for _ in range(200):
        pose, cov, phi, Q = _block(rng)
        v, w, dt = rng.uniform(-2, 2, n), rng.uniform(-3, 3, n), rng.uniform(0, 0.5, n)
        ref = (pose, cov, phi)
        for j in range(n):
            ref = propagate_robot(*ref, v[j], w[j], dt[j], Q)
        got = _ownblock.propagate_ticks(pose, cov, phi, v, w, dt, Q)
        assert got is not None
        for a, b in zip(got, ref, strict=True):
            assert a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        assert -np.pi < got[0][2] <= np.pi
        np.testing.assert_array_equal(got[1], got[1].T)  # symmetrized every tick


def test_heading_wrap_is_wrap_scalar_to_the_bit():
    """The heading's wrap is :func:`wrap_scalar`'s, at the interval's ends too."""
    eye, Q = np.eye(3), np.eye(2) * 1e-3
    for start in (np.pi, -np.pi, np.pi - 1e-15, 0.0, 3 * np.pi, -7.5):
        for turn in (0.0, 1e-16, -1e-16, np.pi, -np.pi, 2 * np.pi, 4.0):
            pose = np.array([0.0, 0.0, start])
            got = _ownblock.propagate_ticks(
                pose, eye, eye, np.zeros(1), np.array([turn]), np.ones(1), Q
            )
            assert got[0][2] == wrap_scalar(start + turn), (start, turn)


def test_inputs_untouched_and_outputs_new():
    rng = np.random.default_rng(5)
    pose, cov, phi, Q = _block(rng)
    v, w, dt = rng.uniform(0, 1, 3), rng.uniform(-1, 1, 3), np.full(3, 0.1)
    before = [a.copy() for a in (pose, cov, phi, v, w, dt, Q)]
    got = _ownblock.propagate_ticks(pose, cov, phi, v, w, dt, Q)
    for a, b in zip((pose, cov, phi, v, w, dt, Q), before, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not any(np.shares_memory(g, x) for g in got for x in (pose, cov, phi))
    x, P = got[0][:], got[1]
    r = _ownblock.reset(x, P)
    np.testing.assert_array_equal(r[0], x)
    np.testing.assert_array_equal(r[1], P)
    np.testing.assert_array_equal(r[2], np.eye(3))
    assert not np.shares_memory(r[0], x) and not np.shares_memory(r[1], P)


def test_declines_what_it_does_not_take():
    """None, so that the caller takes the checked library call (which raises on bad input)."""
    rng = np.random.default_rng(6)
    pose, cov, phi, Q = _block(rng)
    v, w, dt = np.ones(4), np.zeros(4), np.full(4, 0.1)
    ok = (pose, cov, phi, v, w, dt, Q)
    assert _ownblock.propagate_ticks(*ok) is not None
    bad = {
        0: [pose.astype(np.float32), pose[:2], [0.0, 0.0, 0.0]],
        1: [cov[:2], np.asfortranarray(cov + np.triu(np.ones((3, 3))))],
        3: [v[:3], np.repeat(v, 2)[::2], v.astype(np.int64)],
        4: [np.full(4, np.nan)],
        5: [np.full(4, -0.1), np.full(4, np.inf)],
        6: [np.eye(3)],
    }
    for i, cases in bad.items():
        for b in cases:
            args = list(ok)
            args[i] = b
            assert _ownblock.propagate_ticks(*args) is None, (i, b)
    assert _ownblock.reset(pose, cov[:2]) is None
    assert _ownblock.reset(np.array([np.nan, 0, 0]), cov) is None
    with pytest.raises(TypeError, match="7 arguments"):
        _ownblock.propagate_ticks(*ok[:6])


def test_robot_takes_the_c_loop_and_its_fallbacks_agree(monkeypatch):
    """roles.robot calls the C loop; without it (not built) the numba loop, with the same
    filter to round-off; bad ticks (not decoded arrays) still raise in the checked call."""
    rp = RobotParams.from_scenario(sc.load("default"))
    f = robot.init(rp, 0)
    rng = np.random.default_rng(8)
    v, w, dt = rng.uniform(0, 1, 6), rng.uniform(-0.5, 0.5, 6), np.full(6, 0.025)
    calls = []
    real = _ownblock.propagate_ticks
    monkeypatch.setattr(robot, "_ownblock", type("M", (), {
        "propagate_ticks": staticmethod(lambda *a: calls.append(1) or real(*a)),
        "reset": staticmethod(_ownblock.reset),
    }))  # fmt: skip
    c = robot.propagate(rp, f, v, w, dt)
    assert calls == [1]
    monkeypatch.setattr(robot, "_ownblock", None)
    nb = robot.propagate(rp, f, v, w, dt)
    for name in ("pose", "cov", "phi"):
        np.testing.assert_allclose(getattr(c, name), getattr(nb, name), rtol=1e-13, atol=1e-15)
    monkeypatch.undo()
    with pytest.raises(ValueError, match="dt >= 0"):
        robot.propagate(rp, f, [1.0, 1.0], [0.0, 0.0], [0.1, -1.0])
    r = robot.reset_own(c, c.pose, c.cov)
    np.testing.assert_array_equal(r.phi, np.eye(3))
    assert not np.shares_memory(r.pose, c.pose)


def test_own_reset_takes_robot_i_s_row_as_own_pose_does():
    """own_reset(ids, x, P, i) is reset_own of own_pose's row: in state order, permuted, and
    None (the caller's own look-up decides) where robot i has no row or the arrays differ."""
    rng = np.random.default_rng(9)
    n = 6
    x = rng.standard_normal((n, 3))
    A = rng.standard_normal((n, 3, 3))
    P = A @ np.swapaxes(A, 1, 2) + np.eye(3)
    for ids in (np.arange(n, dtype=np.int64), rng.permutation(n).astype(np.int64),
                np.array([7, 3, 0, 9, 1, 2], dtype=np.int64)):  # fmt: skip
        msg = m.RobotPoses(ids=ids, x=x, P=P)
        for i in range(-1, 11):
            got = _ownblock.own_reset(msg.ids, msg.x, msg.P, i)
            ref = pr.own_pose(msg, i)
            if ref is None:
                assert got is None, (ids, i)
                continue
            np.testing.assert_array_equal(got[0], ref[0])
            np.testing.assert_array_equal(got[1], ref[1])
            np.testing.assert_array_equal(got[2], np.eye(3))
            assert not np.shares_memory(got[0], x) and not np.shares_memory(got[1], P)
    ids = np.arange(n, dtype=np.int64)
    assert _ownblock.own_reset(ids.astype(np.int32), x, P, 1) is None
    assert _ownblock.own_reset(ids, x[:, :2].copy(), P, 1) is None
    assert _ownblock.own_reset(ids, x, P[:-1], 1) is None
    xn = x.copy()
    xn[1, 2] = np.nan
    assert _ownblock.own_reset(ids, xn, P, 1) is None
    assert _ownblock.own_reset(ids, xn, P, 2) is not None  # only robot i's row is read
    r = robot.reset_from_poses(ids, x, P, 4)
    assert r is not None
    np.testing.assert_array_equal(r.pose, x[4])
    assert robot.reset_from_poses(ids, x, P, 99) is None
