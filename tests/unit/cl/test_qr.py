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


def _assert_agree(R1, p1, k1, R2, p2, k2, tol, scale):
    """Two column-pivoted QRs of one matrix agree where the pivots are unambiguous.

    The pivot sequences may part only at a tie (both chose a column of the same remaining
    norm, |R_ii| equal to 1e-9: the Jacobian's symmetries make exact ties common); the rows
    before it must match to 1e-10 (compared in H's column order); the ranks may differ only
    when the extra pivots are at the threshold (within 10 tol). Returns where they part."""
    k = min(k1, k2)
    d1, d2 = np.abs(np.diag(R1[:k, :k])), np.abs(np.diag(R2[:k, :k]))
    diff = np.flatnonzero(p1[:k] != p2[:k])
    i = int(diff[0]) if len(diff) else k
    if i < k:
        assert abs(d1[i] - d2[i]) <= 1e-9 * scale, (i, d1[i], d2[i])
    assert np.allclose(d1[:i], d2[:i], rtol=0, atol=1e-10 * scale)
    T1, T2 = np.zeros_like(R1), np.zeros_like(R2)
    T1[:, p1], T2[:, p2] = R1, R2
    assert np.allclose(T1[:i], T2[:i], rtol=0, atol=1e-10 * scale)
    for R, kk in ((R1, k1), (R2, k2)):
        assert np.all(np.abs(np.diag(R[k:kk, k:kk])) <= 10.0 * tol)
    return i


def _assert_same_qr(H, Hb, kind):
    """Block and generic Algorithm 6: same rank, pivots and R where unambiguous
    (:func:`_assert_agree`), and R^T R = H^T H (dense) for both."""
    from activesense.cl import modified_householder_qr_blocks_info, modified_householder_qr_info
    from activesense.cl.qr import _BlockKernels

    assert (_BlockKernels(Hb).rel is not None) == (kind == "relative")
    Rg, pg, kg, ig = modified_householder_qr_info(H)
    Rb, pb, kb, ib = modified_householder_qr_blocks_info(Hb)
    assert ig.tol == pytest.approx(ib.tol, rel=1e-15)
    scale = max(1.0, abs(Rg).max())
    _assert_agree(Rb, pb, kb, Rg, pg, kg, ig.tol, scale)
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


# --- The whole loop compiled (activesense.cl._kernel.mhqr) against the Python-driven loop
# (qr._mhqr_blocks_reference) and against dense LAPACK QR.


def _dense_of_blocks(a, b, A, B, n):
    """H of PairBlocks(a, b, A, B, n), entry by entry (independent of tocsr / the kernels)."""
    Hd = np.zeros((2 * len(a), n))
    rows = np.arange(len(a))
    for t in range(3):
        for q in range(2):
            np.add.at(Hd, (2 * rows + q, 3 * np.asarray(a) + t), A[:, q, t])
            np.add.at(Hd, (2 * rows + q, 3 * np.asarray(b) + t), B[:, q, t])
    return Hd


def _check_compiled(Hb, Hd, tol=None, block=32):
    """Compiled loop == Python loop (:func:`_assert_agree`; the same recomputations when the
    pivots agree throughout) and == dense LAPACK: R^T R = (H^T H)[perm][:, perm], rows of R
    those of numpy's QR of H[:, perm] up to sign, rank that of numpy's SVD."""
    from activesense.cl import modified_householder_qr_blocks_info
    from activesense.cl.qr import _mhqr_blocks_reference

    Rc, pc, kc, ic = modified_householder_qr_blocks_info(Hb, tol, block)
    Rr, pr, kr, ir = _mhqr_blocks_reference(Hb, tol, block)
    assert kc == ic.rank and kr == ir.rank
    assert ic.tol == pytest.approx(ir.tol, rel=1e-15)
    scale = max(1.0, np.abs(Hd).max())
    if _assert_agree(Rc, pc, kc, Rr, pr, kr, ic.tol, scale) == kc == kr:
        assert ic.recomputed == ir.recomputed
    # the numpy backend: the same loop on the CSR matrix, scipy's products
    Rn, pn, kn, inf = modified_householder_qr_blocks_info(Hb, tol, block, backend="numpy")
    assert kn == inf.rank
    assert inf.tol == pytest.approx(ic.tol, rel=1e-15)
    _assert_agree(Rc, pc, kc, Rn, pn, kn, ic.tol, scale)
    assert sorted(pc.tolist()) == list(range(Hb.n))
    assert np.allclose(np.tril(Rc, -1), 0.0)
    Hp = Hd[:, pc]
    G = Hp.T @ Hp
    if tol is None:
        sv = np.linalg.svd(Hd, compute_uv=False)
        assert np.sum(sv > 10.0 * ic.tol) <= kc <= np.sum(sv > 0.1 * ic.tol)
        assert np.allclose(Rc.T @ Rc, G, rtol=0, atol=1e-10 * max(1.0, np.abs(G).max()))
    R0 = np.linalg.qr(Hp, mode="r")[:kc]
    sign = np.sign(np.diag(R0)) * np.sign(np.diag(Rc))
    assert np.allclose(sign[:, None] * R0, Rc, rtol=0, atol=1e-10 * scale)
    return Rc, pc, kc


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    N=st.integers(2, 12),
    frac=st.floats(0.1, 1.0),
    n_lm=st.integers(0, 8),
    kind=st.sampled_from(["relative", "generic"]),
    shuffle=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_compiled_loop_equals_python_loop_and_lapack(N, frac, n_lm, kind, shuffle, seed):
    from activesense.cl import PairBlocks, landmark_blocks, relative_blocks

    rng = np.random.default_rng(seed)
    poses = _poses(rng, N)
    allp = all_pairs(N)
    pairs = allp[np.sort(rng.permutation(len(allp))[: max(1, int(frac * len(allp)))])]
    Psi, Ups = relative_blocks(poses, pairs)
    a, b = pairs[:, 0], pairs[:, 1]
    if n_lm:
        obs = rng.integers(0, N, n_lm)
        L = landmark_blocks(poses, obs, rng.uniform(-10, 10, (n_lm, 2)))
        Psi, Ups = np.r_[Psi, L], np.r_[Ups, np.zeros_like(L)]
        a, b = np.r_[a, obs], np.r_[b, rng.integers(0, N, n_lm)]
    if shuffle:  # observers out of order: the tail's counting sort
        o = rng.permutation(len(a))
        Psi, Ups, a, b = Psi[o], Ups[o], a[o], b[o]
    if kind == "generic":
        Psi = Psi + rng.standard_normal(Psi.shape)
        Ups = Ups + rng.standard_normal(Ups.shape)
    Hb = PairBlocks(a, b, Psi, Ups, 3 * N).padded(3 * N)
    Hd = _dense_of_blocks(
        Hb.a, Hb.b, Hb.W.reshape(-1, 2, 6)[:, :, :3], Hb.W.reshape(-1, 2, 6)[:, :, 3:], 3 * N
    )
    assert np.allclose(Hb.toarray(), Hd, rtol=0, atol=1e-14)
    _check_compiled(Hb, Hd)


@pytest.mark.parametrize("N", [3, 10, 20, 45])
def test_compiled_loop_all_pairs(N):
    from activesense.cl import jacobian_blocks

    rng = np.random.default_rng(200 + N)
    poses = _poses(rng, N)
    Hb = jacobian_blocks(poses, all_pairs(N))
    _, _, rank = _check_compiled(Hb, jacobian(poses, all_pairs(N)).toarray())
    assert rank == 3 * (N - 1)


@pytest.mark.parametrize("block", [1, 2, 32])
def test_compiled_loop_tol_and_block(block):
    from activesense.cl import PairBlocks, modified_householder_qr_blocks

    rng = np.random.default_rng(block)
    N = 8
    A = rng.standard_normal((30, 2, 3))
    B = rng.standard_normal((30, 2, 3))
    a, b = rng.integers(0, N, 30), rng.integers(0, N, 30)
    Hb = PairBlocks(a, b, A, B, 3 * N)
    Hd = _dense_of_blocks(a, b, A, B, 3 * N)
    R, _, _ = _check_compiled(Hb, Hd, block=block)
    d = np.abs(np.diag(R))  # the pivoted |r_kk| is the largest remaining norm at step k
    tol = float(np.sqrt(d[11] * d[12]))  # between the 12th and 13th: stop after 12 steps
    Rc, pc, kc = _check_compiled(Hb, Hd, tol=tol, block=block)
    assert kc == 12 and np.all(np.abs(np.diag(Rc)) > tol)
    R, perm, rank = modified_householder_qr_blocks(Hb, tol=tol)
    assert rank == kc and np.array_equal(perm, pc)
    with pytest.raises(ValueError, match="tol"):
        modified_householder_qr_blocks(Hb, tol=-1.0)


def test_compiled_relative_form_equals_python():
    from activesense.cl import PairBlocks, jacobian_blocks, landmark_blocks
    from activesense.cl._kernel import relative_form
    from activesense.cl.qr import _BlockKernels

    rng = np.random.default_rng(5)
    N = 7
    poses = _poses(rng, N)
    pairs = all_pairs(N)[rng.permutation(N * (N - 1))[:30]]  # observers out of order
    Hr = jacobian_blocks(poses, pairs)
    L = landmark_blocks(poses, np.arange(N), rng.uniform(-10, 10, (N, 2)))
    Wr = Hr.W.reshape(-1, 2, 6)
    Hb = PairBlocks(
        np.r_[Hr.a, np.arange(N)],
        np.r_[Hr.b, np.arange(N)],
        np.r_[Wr[:, :, :3], L],
        np.r_[Wr[:, :, 3:], np.zeros_like(L)],
        3 * N,
    )
    ok, *arrays = relative_form(Hb.a, Hb.b, Hb.W, Hb.n)
    ref = _BlockKernels(Hb).rel
    assert ok and ref is not None
    for got, want in zip(arrays, ref, strict=True):
        assert np.array_equal(got, want)
    W = Hb.W.copy()
    W[3, 5] = 0.5  # a non-relative block: the general kernel
    assert not relative_form(Hb.a, Hb.b, W, Hb.n)[0]


def test_blocks_unknown_backend_raises_naming_it():
    from activesense.cl import PairBlocks, modified_householder_qr_blocks

    A = np.ones((3, 2, 3))
    Hb = PairBlocks([0, 0, 1], [1, 1, 0], A, -A, 6)
    with pytest.raises(ValueError, match="'numbaa'"):
        modified_householder_qr_blocks(Hb, backend="numbaa")
