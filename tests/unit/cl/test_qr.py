"""Householder QRs (Algorithms 5 and 6) against dense numpy/scipy factorizations."""

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from activesense.cl import (
    all_pairs,
    householder_qr,
    jacobian,
    landmark_jacobian,
    modified_householder_qr,
)

QRS = [householder_qr, modified_householder_qr]
IDS = ["standard", "modified"]


def _poses(rng, N):
    return np.c_[rng.uniform(-10, 10, (N, 2)), rng.uniform(-np.pi, np.pi, N)]


def _check_factorization(H, R, perm, rank, expect_rank=None):
    Hd = H.toarray()
    m, n = Hd.shape
    assert sorted(perm.tolist()) == list(range(n))
    assert R.shape == (rank, n)
    assert np.allclose(np.tril(R, -1), 0.0)
    d = np.abs(np.diag(R[:, :rank]))
    assert np.all(np.diff(d) <= 1e-10 * d[0])  # pivoting: non-increasing |r_ii|
    scale = max(1.0, np.linalg.norm(Hd) ** 2)
    Hp = Hd[:, perm]
    assert np.linalg.norm(Hp.T @ Hp - R.T @ R) <= 1e-12 * scale
    # H[:, perm] = Q R with Q orthonormal: Q from the leading (nonsingular) triangle.
    Q = sla.solve_triangular(R[:, :rank], Hp[:, :rank].T, trans="T").T
    assert np.allclose(Q.T @ Q, np.eye(rank), atol=1e-8)
    assert np.allclose(Q @ R, Hp, atol=1e-9 * np.sqrt(scale))
    if expect_rank is None:
        expect_rank = np.linalg.matrix_rank(Hd)
    assert rank == expect_rank


@pytest.mark.parametrize("qr", QRS, ids=IDS)
@pytest.mark.parametrize("N", [3, 4, 7, 10])
def test_all_pairs_rank_deficient(qr, N):
    rng = np.random.default_rng(N)
    H = jacobian(_poses(rng, N), all_pairs(N))
    assert H.shape == (2 * N * (N - 1), 3 * N)
    R, perm, rank = qr(H)
    _check_factorization(H, R, perm, rank, expect_rank=3 * (N - 1))


@pytest.mark.parametrize("qr", QRS, ids=IDS)
def test_subset_of_pairs_with_landmarks_full_rank(qr):
    rng = np.random.default_rng(7)
    N = 6
    poses = _poses(rng, N)
    pairs = all_pairs(N)[rng.permutation(N * (N - 1))[:12]]
    Hr = jacobian(poses, pairs)
    Hl = landmark_jacobian(poses, np.arange(N), rng.uniform(-10, 10, (N, 2)))
    H = sp.vstack([Hr, Hl, Hl], format="csr")
    R, perm, rank = qr(H)
    _check_factorization(H, R, perm, rank)


def test_modified_equals_standard_and_lapack_diagonal():
    rng = np.random.default_rng(3)
    H = jacobian(_poses(rng, 8), all_pairs(8))
    Rs, ps, ks = householder_qr(H)
    Rm, pm, km = modified_householder_qr(H)
    assert ks == km
    # Same pivots (the very last one may break a round-off tie differently) and same |R|.
    assert np.array_equal(ps[: ks - 1], pm[: km - 1])
    assert np.allclose(np.abs(np.diag(Rs)), np.abs(np.diag(Rm)), rtol=1e-10)
    assert np.allclose(np.abs(Rs[:, : ks - 1]), np.abs(Rm[:, : km - 1]), atol=1e-10)
    # LAPACK's geqp3 makes the same pivot choices up to ties: same |diag(R)|.
    Rl, pl = sla.qr(H.toarray(), mode="r", pivoting=True)
    assert np.allclose(np.abs(np.diag(Rl))[:km], np.abs(np.diag(Rm)), rtol=1e-8)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    m=st.integers(1, 40),
    n=st.integers(1, 12),
    density=st.floats(0.05, 0.6),
    seed=st.integers(0, 2**31 - 1),
    dup=st.booleans(),
)
def test_random_sparse_matrices(m, n, density, seed, dup):
    m = max(m, n)
    rng = np.random.default_rng(seed)
    H = sp.random(m, n, density=density, random_state=rng, format="csr")
    if dup and n > 1:  # an exactly dependent column: rank deficiency
        H = sp.hstack([H, H[:, :1] * 2.0], format="csr")
        if H.shape[0] < H.shape[1]:
            H = sp.vstack([H, sp.csr_matrix((H.shape[1] - H.shape[0], H.shape[1]))])
    for qr in QRS:
        R, perm, rank = qr(H.tocsr())
        if rank:
            _check_factorization(H, R, perm, rank)
        else:
            assert H.nnz == 0 or np.abs(H.toarray()).max() < 1e-12


@pytest.mark.parametrize("qr", QRS, ids=IDS)
def test_rejects_bad_input(qr):
    with pytest.raises(TypeError, match="scipy.sparse"):
        qr(np.eye(3))
    with pytest.raises(ValueError, match="m >= n"):
        qr(sp.csr_matrix(np.ones((2, 3))))
    with pytest.raises(ValueError, match="tol"):
        qr(sp.eye(3, format="csr"), tol=-1.0)


def test_tol_stops_early():
    H = sp.diags([4.0, 2.0, 1e-3]).tocsr()
    for qr in QRS:
        R, perm, rank = qr(H, tol=1e-2)
        assert rank == 2 and perm[:2].tolist() == [0, 1]


@pytest.mark.parametrize("block", [1, 3, 32])
def test_blocked_gamma_updates_change_nothing(block):
    from activesense.cl import modified_householder_qr_info

    rng = np.random.default_rng(block)
    H = jacobian(_poses(rng, 9), all_pairs(9))
    R1, p1, k1, _ = modified_householder_qr_info(H, block=1)
    R2, p2, k2, info = modified_householder_qr_info(H, block=block)
    assert k1 == k2 == info.rank == 24
    assert np.array_equal(p1[: k1 - 1], p2[: k2 - 1])
    assert np.allclose(R1[:, : k1 - 1], R2[:, : k2 - 1], atol=1e-11)
    with pytest.raises(ValueError, match="block"):
        modified_householder_qr_info(H, block=0)


# --- The 2 x 3 block form (PairBlocks) and its compiled kernels against the generic path.


def _assert_same_qr(H, Hb, kind):
    """Block and generic Algorithm 6: same rank, pivots, R (the last pivot may break an exact
    tie of the rank-deficient all-pairs Jacobian differently), and R^T R = H^T H (dense)."""
    from activesense.cl import modified_householder_qr_blocks
    from activesense.cl.qr import _BlockKernels

    assert (_BlockKernels(Hb).rel is not None) == (kind == "relative")
    Rg, pg, kg = modified_householder_qr(H)
    Rb, pb, kb = modified_householder_qr_blocks(Hb)
    assert kb == kg
    assert np.array_equal(pb[: kb - 1], pg[: kg - 1])
    scale = max(1.0, abs(Rg).max())
    assert np.allclose(Rb[:, : kb - 1], Rg[:, : kg - 1], rtol=0, atol=1e-10 * scale)
    assert np.allclose(np.abs(np.diag(Rb)), np.abs(np.diag(Rg)), rtol=0, atol=1e-10 * scale)
    Hd = H.toarray()
    G = Hd.T @ Hd
    for R, perm in ((Rb, pb), (Rg, pg)):
        Rt = np.zeros_like(R)
        Rt[:, perm] = R
        assert np.allclose(Rt.T @ Rt, G, rtol=0, atol=1e-10 * max(1.0, abs(G).max()))


@settings(max_examples=30, deadline=None, derandomize=True)
@given(
    N=st.integers(2, 9),
    frac=st.floats(0.2, 1.0),
    n_lm=st.integers(0, 6),
    kind=st.sampled_from(["relative", "generic"]),
    seed=st.integers(0, 2**31 - 1),
)
def test_block_form_equals_generic(N, frac, n_lm, kind, seed):
    from activesense.cl import PairBlocks, landmark_blocks, relative_blocks

    rng = np.random.default_rng(seed)
    poses = _poses(rng, N)
    allp = all_pairs(N)
    pairs = allp[np.sort(rng.permutation(len(allp))[: max(1, int(frac * len(allp)))])]
    Psi, Ups = relative_blocks(poses, pairs)
    a, b = pairs[:, 0], pairs[:, 1]
    if n_lm:  # landmark rows: observer block only (B = 0), random observed robot index
        obs = rng.integers(0, N, n_lm)
        L = landmark_blocks(poses, obs, rng.uniform(-10, 10, (n_lm, 2)))
        Psi, Ups = np.r_[Psi, L], np.r_[Ups, np.zeros_like(L)]
        a, b = np.r_[a, obs], np.r_[b, rng.integers(0, N, n_lm)]
    if kind == "generic":  # blocks of no particular structure: the 12-float kernel
        Psi = Psi + rng.standard_normal(Psi.shape)
        Ups = Ups + rng.standard_normal(Ups.shape)
    Hb = PairBlocks(a, b, Psi, Ups, 3 * N).padded(3 * N)
    H = Hb.tocsr()
    Hd = np.zeros(H.shape)
    rows = np.arange(len(a))
    for t in range(3):  # dense reference built entry by entry, independent of tocsr
        for q in range(2):
            np.add.at(Hd, (2 * rows + q, 3 * a + t), Psi[:, q, t])
            np.add.at(Hd, (2 * rows + q, 3 * b + t), Ups[:, q, t])
    assert np.allclose(H.toarray(), Hd, rtol=0, atol=1e-14)
    _assert_same_qr(H, Hb, kind)


@pytest.mark.parametrize("N", [4, 12, 40])
def test_block_form_all_pairs(N):
    from activesense.cl import jacobian_blocks

    rng = np.random.default_rng(100 + N)
    poses = _poses(rng, N)
    Hb = jacobian_blocks(poses, all_pairs(N))
    H = jacobian(poses, all_pairs(N))
    assert abs(Hb.tocsr() - H).max() == 0.0
    _assert_same_qr(H, Hb, "relative")


def test_block_form_rejects_bad_input():
    from activesense.cl import PairBlocks, modified_householder_qr_blocks

    z = np.zeros((1, 2, 3))
    with pytest.raises(ValueError, match="multiple of 3"):
        PairBlocks([0], [1], z, z, 4)
    with pytest.raises(ValueError, match="robot indices"):
        PairBlocks([0], [2], z, z, 6)
    with pytest.raises(ValueError, match=r"\(P, 2, 3\)"):
        PairBlocks([0], [1], np.zeros((1, 3, 2)), z, 6)
    with pytest.raises(TypeError, match="PairBlocks"):
        modified_householder_qr_blocks(sp.eye(3, format="csr"))
    with pytest.raises(ValueError, match="m >= n"):
        modified_householder_qr_blocks(PairBlocks([0], [1], z, z, 6))
