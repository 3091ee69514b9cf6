"""Unicycle propagation and range-bearing models: finite differences, exact distributed form."""

import numpy as np
import pytest

from activesense.cl import (
    all_pairs,
    jacobian,
    landmark_jacobian,
    landmark_predict,
    pose_jacobians,
    propagate_joint,
    propagate_pose,
    propagate_robot,
    relative_predict,
)
from activesense.estimation.angles import wrap_angle


def _fd(f, x0, h=1e-6):
    """Central differences, wrapping angle outputs (last component per 2-row block)."""
    cols = []
    for k in range(len(x0)):
        e = np.zeros(len(x0))
        e[k] = h
        d = f(x0 + e) - f(x0 - e)
        cols.append(d)
    return np.array(cols).T / (2 * h)


def _unicycle_noisy(pose, v, w, dt):
    x, y, phi = pose
    return np.array([x + v * dt * np.cos(phi), y + v * dt * np.sin(phi), phi + w * dt])


@pytest.mark.parametrize("pose", [[1.0, -2.0, 0.3], [0.0, 0.0, -2.9], [5.0, 1.0, 1.5707]])
def test_pose_jacobians_finite_differences(pose):
    pose = np.array(pose)
    v, w, dt = 0.7, -0.4, 0.25
    Phi, G = pose_jacobians(pose, v, w, dt)
    assert np.allclose(Phi, _fd(lambda p: _unicycle_noisy(p, v, w, dt), pose), atol=1e-8)
    Gfd = _fd(lambda n: _unicycle_noisy(pose, v + n[0], w + n[1], dt), np.zeros(2))
    assert np.allclose(G, Gfd, atol=1e-8)
    p1 = propagate_pose(pose, v, w, dt)
    assert np.allclose(p1[:2], _unicycle_noisy(pose, v, w, dt)[:2])
    assert np.isclose(p1[2], wrap_angle(pose[2] + w * dt))


def test_propagate_joint_equals_centralized():
    rng = np.random.default_rng(0)
    N, ticks = 4, 5
    x = np.c_[rng.uniform(-5, 5, (N, 2)), rng.uniform(-3, 3, N)].ravel()
    A = rng.standard_normal((3 * N, 3 * N))
    P0 = A @ A.T / 10 + np.eye(3 * N) * 0.01
    Q = [np.diag(rng.uniform(0.01, 0.1, 2)) for _ in range(N)]
    odo = rng.uniform(-1, 1, (ticks, N, 2))
    dts = rng.uniform(0.05, 0.3, ticks)
    # Centralized: Phi P Phi^T + G Cw G^T with the block-diagonal joint matrices, tick by tick.
    xc, Pc = x.copy(), P0.copy()
    for t in range(ticks):
        Phi = np.zeros((3 * N, 3 * N))
        GQG = np.zeros((3 * N, 3 * N))
        xn = xc.copy()
        for i in range(N):
            s = slice(3 * i, 3 * i + 3)
            Ph, G = pose_jacobians(xc[s], *odo[t, i], dts[t])
            Phi[s, s] = Ph
            GQG[s, s] = G @ Q[i] @ G.T
            xn[s] = propagate_pose(xc[s], *odo[t, i], dts[t])
        xc, Pc = xn, Phi @ Pc @ Phi.T + GQG
    # Distributed: each robot its own block and accumulated transition.
    poses, covs, accs = [], [], []
    for i in range(N):
        s = slice(3 * i, 3 * i + 3)
        p, c, a = x[s], P0[s, s], np.eye(3)
        for t in range(ticks):
            p, c, a = propagate_robot(p, c, a, *odo[t, i], dts[t], Q[i])
        poses.append(p)
        covs.append(c)
        accs.append(a)
    Pd = propagate_joint(P0, np.array(accs), np.array(covs))
    assert np.allclose(np.concatenate(poses), xc, atol=1e-12)
    assert np.allclose(Pd, Pc, atol=1e-12)


def test_propagate_joint_validates():
    with pytest.raises(ValueError, match="Phis"):
        propagate_joint(np.eye(6), np.eye(3), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="P must"):
        propagate_joint(np.eye(5), np.zeros((2, 3, 3)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="dt"):
        propagate_pose([0, 0, 0], 1.0, 0.0, -1.0)
    with pytest.raises(ValueError, match="pose"):
        propagate_pose([0, 0], 1.0, 0.0, 1.0)


def _wrapped_fd(f, x0, h=1e-6):
    cols = []
    for k in range(len(x0)):
        e = np.zeros(len(x0))
        e[k] = h
        d = f(x0 + e) - f(x0 - e)
        d[1::2] = wrap_angle(d[1::2])
        cols.append(d)
    return np.array(cols).T / (2 * h)


def test_relative_jacobian_finite_differences_subset_of_pairs():
    rng = np.random.default_rng(2)
    N = 5
    poses = np.c_[rng.uniform(-5, 5, (N, 2)), rng.uniform(-np.pi, np.pi, N)]
    pairs = all_pairs(N)[[0, 3, 7, 12, 19]]
    H = jacobian(poses, pairs).toarray()
    Hfd = _wrapped_fd(lambda x: relative_predict(x.reshape(N, 3), pairs).ravel(), poses.ravel())
    assert np.allclose(H, Hfd, atol=1e-7)
    assert jacobian(poses, pairs).nnz == 9 * len(pairs)


def test_landmark_jacobian_finite_differences():
    rng = np.random.default_rng(4)
    N = 3
    poses = np.c_[rng.uniform(-5, 5, (N, 2)), rng.uniform(-np.pi, np.pi, N)]
    robots = np.array([0, 2, 2, 1])
    lp = rng.uniform(-5, 5, (4, 2))
    H = landmark_jacobian(poses, robots, lp).toarray()
    Hfd = _wrapped_fd(
        lambda x: landmark_predict(x.reshape(N, 3), robots, lp).ravel(), poses.ravel()
    )
    assert np.allclose(H, Hfd, atol=1e-7)


def test_all_pairs_and_pair_validation():
    p = all_pairs(3)
    assert p.tolist() == [[0, 1], [1, 0], [0, 2], [2, 0], [1, 2], [2, 1]]
    poses = np.zeros((3, 3))
    poses[:, 0] = [0, 1, 2]
    with pytest.raises(ValueError, match="distinct"):
        jacobian(poses, [[1, 1]])
    with pytest.raises(ValueError, match="index robots"):
        jacobian(poses, [[0, 3]])
    with pytest.raises(ValueError, match="coincident"):
        jacobian(np.zeros((2, 3)), [[0, 1]])
