"""The robots' pose posteriors: each robot's block of the joint posterior, checked block by
block, and the robot's own filter reset from it as from the joint one."""

import dataclasses

import numpy as np
import pytest

from activesense.roles import robot
from activesense.roles.fusion import FusionOutput
from activesense.runtime import messages as m
from activesense.runtime import protocol as pr


def _pd(rng, d):
    A = rng.standard_normal((d, d))
    return A @ A.T + 0.1 * np.eye(d)


def _output(rng, n):
    e1, e2 = np.zeros(0), np.zeros((0, 0))
    return FusionOutput(
        rng.standard_normal((n, 3)), _pd(rng, 3 * n), 0, 0, e1, e2, e1, e2,
        np.zeros(0, dtype=np.int64), np.zeros((0, 2)), 0.0,
    )  # fmt: skip


@pytest.mark.parametrize("n", [1, 2, 5, 20])
def test_poses_are_the_joint_posteriors_diagonal_blocks(n):
    out = _output(np.random.default_rng(n), n)
    msg = pr.poses_msg(out)
    codec = m.Codec("s", "fusion/0")
    back = codec.decode(codec.encode(msg, 4), expected=m.RobotPoses).msg
    assert back.ids.tolist() == list(range(n))
    for i in range(n):  # sliced one by one, against the vectorized extraction
        np.testing.assert_array_equal(back.P[i], out.P[3 * i : 3 * i + 3, 3 * i : 3 * i + 3])
        np.testing.assert_array_equal(back.x[i], out.x[i])
        own = pr.own_pose(back, i)
        a = robot.reset_own(None, *own)
        b = robot.reset(None, out.x, out.P, i)
        for f in ("pose", "cov", "phi"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


@pytest.mark.parametrize("n", [2, 3, 20])
def test_the_belief_carries_the_same_poses_and_a_session_sends_one_or_the_other(n):
    """With a target the belief is the robots' one message from the fusion center: its poses
    are poses_msg's, and a robot's own filter reset from it is the one from the joint
    posterior. Without a target the poses go alone."""
    from activesense.runtime import scenario as sc

    rng = np.random.default_rng(10 + n)
    out = dataclasses.replace(
        _output(rng, n), order=np.arange(n, dtype=np.int64), cs=np.zeros((n, 2)),
        x_post=np.zeros(4), P_post=np.eye(4), x_pred=np.zeros(4), P_pred=np.eye(4),
    )  # fmt: skip
    scn = sc.load("default").with_overrides(robots_count=n)
    key, bel = pr.to_robots(scn, "s", out)
    assert key == pr.k_target("s") and type(bel) is m.TargetBelief
    assert pr.poses_type(scn) is m.TargetBelief
    codec = m.Codec("s", "fusion/0")
    back = codec.decode(codec.encode(bel, 4), expected=m.TargetBelief).msg
    poses = pr.poses_msg(out)
    for f in ("ids", "x", "P"):
        np.testing.assert_array_equal(getattr(back, f), getattr(poses, f))
    for i in range(n):
        a = robot.reset_own(None, *pr.own_pose(back, i))
        b = robot.reset(None, out.x, out.P, i)
        for f in ("pose", "cov", "phi"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    plain = scn.with_overrides({"target.enabled": False, "robots.role": "cl"})
    key, msg = pr.to_robots(plain, "s", out)
    assert key == pr.k_poses("s") and type(msg) is m.RobotPoses
    assert pr.poses_type(plain) is m.RobotPoses


def test_own_pose_by_id_and_none_when_absent():
    rng = np.random.default_rng(1)
    x, P = rng.standard_normal((2, 3)), np.array([_pd(rng, 3), _pd(rng, 3)])
    msg = m.RobotPoses(ids=np.array([4, 1]), x=x, P=P)
    got = pr.own_pose(msg, 1)
    assert got is not None and got[0] is not None
    np.testing.assert_array_equal(got[0], x[1])
    np.testing.assert_array_equal(got[1], P[1])
    np.testing.assert_array_equal(pr.own_pose(msg, 4)[1], P[0])
    assert pr.own_pose(msg, 0) is None and pr.own_pose(msg, 7) is None


def _decode(P):
    n = len(P)
    msg = m.RobotPoses(ids=np.arange(n), x=np.zeros((n, 3)), P=P)
    codec = m.Codec("s", "fusion/0")
    env = codec.decode(codec.encode(msg, 1))
    return env, codec


@pytest.mark.parametrize("bad", ["indefinite", "negative", "asymmetric"])
def test_one_bad_block_rejects_the_message_and_is_named(bad):
    rng = np.random.default_rng(2)
    P = np.array([_pd(rng, 3) for _ in range(5)])
    if bad == "indefinite":
        P[3] = np.diag([1.0, -0.5, 2.0])
    elif bad == "negative":
        P[3, 1, 1] = -1.0
    else:
        P[3, 0, 2] += 0.5
    env, codec = _decode(P)
    assert env is None and codec.reasons == {"covariance": 1}
    with pytest.raises(m.MessageError, match=r"'P\[3\]'"):
        m._check_poses(m.RobotPoses(ids=np.arange(5), x=np.zeros((5, 3)), P=P), m._OPEN)


def test_the_stack_check_accepts_exactly_what_the_single_check_accepts():
    """Random stacks, some blocks spoiled a little (round-off asymmetry, tiny or negative
    eigenvalues): the stack is accepted iff every block passes _check_cov."""
    rng = np.random.default_rng(3)
    agree = {True: 0, False: 0}
    for _ in range(400):
        n = int(rng.integers(1, 6))
        P = np.array([_pd(rng, 3) for _ in range(n)])
        j = int(rng.integers(0, n))
        kind = rng.integers(0, 4)
        if kind == 1:  # asymmetry within or beyond the tolerance
            P[j, 0, 1] += P[j].diagonal().max() * 10.0 ** rng.uniform(-13, -6)
        elif kind == 2:  # an eigenvalue near zero, either side
            w, U = np.linalg.eigh(P[j])
            w[0] = 10.0 ** rng.uniform(-18, -8) * (1 if rng.integers(0, 2) else -1)
            P[j] = (U * w) @ U.T
            P[j] = 0.5 * (P[j] + P[j].T)
        elif kind == 3:
            P[j] = -P[j]
        single = True
        for b in P:
            try:
                m._check_cov("P", b)
            except m.MessageError:
                single = False
        try:
            m._check_covs("P", P)
            stack = True
        except m.MessageError:
            stack = False
        assert stack == single
        agree[single] += 1
    assert agree[True] > 50 and agree[False] > 50  # both outcomes were exercised
