"""Column-pivoted Householder QR of the CL measurement matrix: Algorithms 5 and 6.

Both functions factor ``H[:, perm] = Q R`` with ``R`` of shape ``(rank, n)`` upper trapezoidal,
the diagonal non-increasing in absolute value (Businger-Golub column pivoting), and stop once the
largest remaining column norm is at most ``tol`` (the rank ``l_H`` of the dissertation). ``Q`` is
never formed; ``R^T R = (H^T H)[perm][:, perm]`` up to round-off.

* :func:`householder_qr` is the Standard Householder QR (Algorithm 5): it updates the trailing
  matrix explicitly (Eq. 5.28) and therefore fills in; O(N^4) time, O(N^3) memory on the CL
  Jacobian. It works on a dense copy of ``H`` and is meant for small ``N`` (the baseline).
* :func:`modified_householder_qr` is the Modified Householder QR (Algorithm 6, Proposition 27):
  the trailing matrix is never formed; it stays implicit as ``H_{-(l-1)} [Gamma; I]``
  (Eq. 5.39), so ``H`` keeps its sparsity. Per iteration it forms the pivot column ``u``
  (Eq. 5.48, one sparse product), ``delta`` (Eq. 5.51, one sparse product ``H^T v`` plus a
  product with ``Gamma``), the row ``s`` of ``R`` (Eq. 5.52) and the rank-one update of
  ``Gamma`` (Eq. 5.56): O(nnz(H) + n^2) per iteration, O(N^3) time and O(N^2) memory in total.

* :func:`modified_householder_qr_blocks` is the same Algorithm 6, step for step, on the CL
  Jacobian held as its 2 x 3 blocks (:class:`PairBlocks`, built by
  :func:`activesense.cl.jacobian_blocks` or from whitened blocks in ``cl_update``): the two
  sparse products of a step (Eqs. 5.48 and 5.51) are one fused pass over the pairs in a
  compiled kernel (:mod:`activesense.cl._kernel`, numba: the one import beyond numpy, scipy
  and the standard library that docs/architecture.md allows the numerical packages, for their
  compiled kernels; see that module), which never stores the m-vector ``u`` and reads ``H``
  once per step. Relative measurements (``Upsilon = [-Psi[:, :2], 0]``, Eqs. 5.4-5.5) and
  landmark ones (``Upsilon = 0``) take a compact 6-float form; any other blocks a general
  12-float one. Same R, perm and rank as the generic path to
  round-off (tests), any ``scipy.sparse`` H still goes through :func:`modified_householder_qr`.
  The whole loop of the block form runs compiled, in one call
  (:func:`activesense.cl._kernel.mhqr`: pivoting, the implicit trailing updates, R): at
  N = 10 about 0.04 ms instead of 1.5 ms for the same loop driven from Python (:func:`_mhqr`
  over the per-step kernels, kept as :func:`_mhqr_blocks_reference`, the tests' reference).

Column norms are downdated as in Line 11 of Algorithm 5 (``c_j <- c_j - s_j^2``). Downdating
loses relative accuracy once a column has almost vanished, so, like LAPACK's ``xLAQP2``, a
column norm is recomputed from its explicit column when the downdated value has dropped below
``sqrt(eps)`` of its last exact value; this is what makes the rank decision reliable on the
rank-deficient CL Jacobian (rank ``3(N-1)`` without landmarks). Recomputation is rare (in
practice only the columns of the null space) and is counted in the result of
:func:`modified_householder_qr_info`.

References
----------
Dissertation (shared/seed), Chapter 5: Sections 5.4-5.5, Eqs. (5.13), (5.16)-(5.28),
(5.39)-(5.56), Algorithms 5 and 6, Proposition 27; Golub and Van Loan, Algorithm 5.4.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from activesense._compile import Backend, check_backend

_EPS = np.finfo(float).eps
_RECOMPUTE = np.sqrt(_EPS)  # xLAQP2's tol3z: recompute a norm that lost this much


@dataclass(frozen=True)
class QRInfo:
    """Diagnostics of one factorization.

    Attributes
    ----------
    rank : int
        Number of Householder steps taken (the numerical rank of ``H``).
    tol : float
        The column-norm threshold that was used.
    recomputed : int
        How many column norms were recomputed exactly because downdating had lost accuracy.
    """

    rank: int
    tol: float
    recomputed: int


def _check_matrix(H: Any, name: str = "H") -> tuple[int, int]:
    if not sp.issparse(H):
        raise TypeError(f"{name} must be a scipy.sparse matrix, got {type(H).__name__}")
    m, n = H.shape
    if m < n:
        raise ValueError(f"{name} must have m >= n rows, got shape {H.shape}")
    if n == 0:
        raise ValueError(f"{name} must have at least one column, got shape {H.shape}")
    return m, n


def _default_tol(col_norm_max: float, m: int, n: int, tol: float | None) -> float:
    if tol is None:
        return max(m, n) * _EPS * max(col_norm_max, 1.0)
    tol = float(tol)
    if not np.isfinite(tol) or tol < 0.0:
        raise ValueError(f"tol must be a finite number >= 0, got {tol!r}")
    return tol


def householder_qr(
    H: sp.spmatrix | sp.sparray, tol: float | None = None
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.intp], int]:
    """Standard Householder QR with column pivoting, Algorithm 5.

    Parameters
    ----------
    H : scipy.sparse matrix, shape (m, n), m >= n
        The matrix to factor (the CL measurement matrix of Eq. (5.6), or any other).
    tol : float, optional
        Stop when the largest remaining column norm ``sqrt(c*)`` is at most ``tol``
        (``epsilon`` of Line 5, here on the norm rather than its square). Default
        ``max(m, n) * eps * max(1, max_j ||h_j||)``.

    Returns
    -------
    R : (rank, n) ndarray
        Upper trapezoidal; ``|R[0, 0]| >= |R[1, 1]| >= ...``.
    perm : (n,) ndarray of int
        Column order: ``H[:, perm] = Q R`` with ``Q`` (m, rank) orthonormal.
    rank : int
        Number of Householder steps (numerical rank of ``H``).

    Notes
    -----
    Works on a dense copy of ``H``: O(m n) memory and O(m n^2) time, which on the CL Jacobian
    is O(N^3) memory and O(N^4) time (Theorem 26). The baseline for small ``N`` only.

    References
    ----------
    Dissertation, Chapter 5, Section 5.4, Eqs. (5.16)-(5.28), Algorithm 5.
    """
    m, n = _check_matrix(H)
    A = np.asarray(H.toarray(), dtype=float)
    A = np.asfortranarray(A)
    c = np.einsum("ij,ij->j", A, A)  # Lines 1-3: squared column norms
    c_exact = c.copy()
    perm = np.arange(n)
    tol = _default_tol(float(np.sqrt(c.max(initial=0.0))), m, n, tol)
    rank = 0
    for k in range(n):
        p = k + int(np.argmax(c[k:]))
        if not np.sqrt(max(c[p], 0.0)) > tol:  # Line 5: while c* > epsilon
            break
        if p != k:  # Line 6: swap columns, norms, permutation entries
            A[:, [k, p]] = A[:, [p, k]]
            c[[k, p]] = c[[p, k]]
            c_exact[[k, p]] = c_exact[[p, k]]
            perm[[k, p]] = perm[[p, k]]
        u = A[k:, k]
        cstar = c[k]
        u1 = u[0]
        norm = np.sqrt(cstar)
        r = -norm if u1 >= 0.0 else norm  # Eq. (5.26)
        beta = 1.0 / (cstar + abs(u1) * norm)  # Eq. (5.24)
        v = u.copy()
        v[0] = u1 - r
        if k + 1 < n:
            T = A[k:, k + 1 :]
            delta = beta * (v @ T)  # delta = beta H22^T v
            T -= np.outer(v, delta)  # Eqs. (5.27)-(5.28): s and the trailing update
            s = A[k, k + 1 :]
            c[k + 1 :] -= s * s  # Line 11
            _recompute_dense(A, c, c_exact, k, tol * tol)
        A[k, k] = r
        A[k + 1 :, k] = 0.0
        rank = k + 1
    R = np.triu(A[:rank, :])
    return R, perm, rank


def _recompute_dense(
    A: npt.NDArray[np.float64],
    c: npt.NDArray[np.float64],
    c_exact: npt.NDArray[np.float64],
    k: int,
    tol2: float,
) -> None:
    """Recompute downdated norms that lost accuracy (xLAQP2), dense trailing matrix."""
    ce = c_exact[k + 1 :]
    idx = np.flatnonzero((c[k + 1 :] <= _RECOMPUTE * ce) & (ce > tol2)) + (k + 1)
    if len(idx):
        cols = A[k + 1 :, idx]
        c[idx] = np.einsum("ij,ij->j", cols, cols)
        c_exact[idx] = c[idx]


class _Kernels:
    """Sparse products of Algorithm 6 on the CSR form of H (scipy.sparse's public products).

    (Calling scipy's private ``_sparsetools.csr_matvec`` / ``csc_matvec`` directly saved the
    matrix classes' ~10 us per call, about 15% of a factorization at N = 5 and nothing from
    N = 50 on; small numba loops are as fast at N = 5 but 2-3x slower at N = 100. The compiled
    path of ``cl_update`` is :func:`modified_householder_qr_blocks`, which has neither.)
    """

    def __init__(self, H: sp.spmatrix | sp.sparray) -> None:
        Hr = sp.csr_matrix(H, dtype=float, copy=True)
        Hr.sum_duplicates()
        Hr.sort_indices()
        self.Hr = Hr
        self.HrT = Hr.T  # CSC of H^T on the same arrays, formed once
        self.m, self.n = Hr.shape

    def matvec(self, g: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """H g, shape (m,)."""
        return self.Hr @ g

    def matvec_into(self, g: npt.NDArray[np.float64], out: npt.NDArray[np.float64]) -> None:
        """out += H g, in place (out of shape (m,))."""
        out += self.Hr @ g

    def rmatvec(self, v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """H^T v, shape (n,)."""
        return self.HrT @ v

    fused = False

    def col_norms_sq(self) -> npt.NDArray[np.float64]:
        Hr = self.Hr
        return np.bincount(Hr.indices, weights=Hr.data * Hr.data, minlength=self.n).astype(float)

    def top_dense(self, top: int) -> npt.NDArray[np.float64]:
        return self.Hr[:top].toarray()


class PairBlocks:
    """A CL measurement matrix held as its 2 x 3 blocks (Eq. 5.6), for the fused kernels.

    Row pair ``p`` (rows ``2p``, ``2p+1`` of ``H``) is ``[0 .. A[p] .. B[p] .. 0]`` with
    ``A[p]`` at the columns ``3 a[p] .. 3 a[p] + 2`` and ``B[p]`` at those of robot ``b[p]``
    (a landmark measurement: ``B[p] = 0``, any ``b[p]``; ``a[p] == b[p]`` adds the blocks).

    Parameters
    ----------
    a, b : (P,) array_like of int
        Robot of each block, in ``0 .. n/3 - 1``.
    A, B : (P, 2, 3) array_like
        The blocks.
    n : int
        Number of columns of ``H`` (a multiple of 3).
    """

    def __init__(
        self, a: npt.ArrayLike, b: npt.ArrayLike, A: npt.ArrayLike, B: npt.ArrayLike, n: int
    ) -> None:
        n = int(n)
        if n <= 0 or n % 3:
            raise ValueError(f"n must be a positive multiple of 3, got {n}")
        a = np.asarray(a).reshape(-1)
        b = np.asarray(b).reshape(-1)
        P = len(a)
        A = np.asarray(A, dtype=float)
        B = np.asarray(B, dtype=float)
        if len(b) != P or A.shape != (P, 2, 3) or B.shape != (P, 2, 3):
            raise ValueError(
                f"a, b must have P entries and A, B shape (P, 2, 3); got {len(a)}, {len(b)}, "
                f"{A.shape}, {B.shape}"
            )
        for name, r in (("a", a), ("b", b)):
            if P and (not np.issubdtype(r.dtype, np.integer) or r.min() < 0 or r.max() >= n // 3):
                raise ValueError(f"{name} must hold robot indices 0..{n // 3 - 1}")
        self.n = n
        self.a = np.ascontiguousarray(a, dtype=np.int32)
        self.b = np.ascontiguousarray(b, dtype=np.int32)
        # W[p] = [A[p, 0], B[p, 0], A[p, 1], B[p, 1]]: one contiguous 12-float record per pair.
        W = np.empty((P, 12))
        W[:, 0:3], W[:, 3:6], W[:, 6:9], W[:, 9:12] = A[:, 0], B[:, 0], A[:, 1], B[:, 1]
        self.W = W

    @property
    def shape(self) -> tuple[int, int]:
        return (2 * len(self.a), self.n)

    def padded(self, rows: int) -> PairBlocks:
        """The same matrix with zero row pairs appended up to at least ``rows`` rows."""
        extra = max(0, -(-(rows - self.shape[0]) // 2))
        if not extra:
            return self
        out = PairBlocks.__new__(PairBlocks)
        out.n = self.n
        out.a = np.r_[self.a, np.zeros(extra, np.int32)]
        out.b = np.r_[self.b, np.zeros(extra, np.int32)]
        out.W = np.r_[self.W, np.zeros((extra, 12))]
        return out

    def _coo(
        self, pairs: int | None = None
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.intp], npt.NDArray[np.int64], int]:
        W = self.W if pairs is None else self.W[:pairs]
        a = self.a[: len(W)].astype(np.int64)
        b = self.b[: len(W)].astype(np.int64)
        P = len(W)
        cols6 = np.c_[3 * a, 3 * a + 1, 3 * a + 2, 3 * b, 3 * b + 1, 3 * b + 2]
        rows = np.repeat(np.arange(2 * P), 6)
        cols = np.tile(cols6, (1, 2)).reshape(-1)
        return W.reshape(-1), rows, cols, P

    def tocsr(self) -> sp.csr_matrix:
        """``H`` as a scipy.sparse CSR matrix (duplicates summed, zeros dropped)."""
        vals, rows, cols, P = self._coo()
        H = sp.csr_matrix((vals, (rows, cols)), shape=(2 * P, self.n))
        H.sum_duplicates()
        H.eliminate_zeros()
        return H

    def toarray(self) -> npt.NDArray[np.float64]:
        return self.tocsr().toarray()


class _BlockKernels:
    """Algorithm 6's products on :class:`PairBlocks` (compiled, :mod:`activesense.cl._kernel`)."""

    fused = True

    def __init__(self, Hb: PairBlocks) -> None:
        from activesense.cl import _kernel  # numba: imported on first use

        self.k = _kernel
        self.Hb = Hb
        self.m, self.n = Hb.shape
        self.y = np.zeros(self.n + 3)
        self.gx = np.zeros(self.n + 3)  # g and the dummy robot of the landmark rows (zero)
        self.rel = self._relative_form()

    def _relative_form(self) -> tuple[npt.NDArray[Any], ...] | None:
        """The compact arrays of :func:`~activesense.cl._kernel.fused_step_rel`, or None.

        Applies when every pair is a relative measurement (``B = [-A[:, :2], 0]`` exactly, as
        the whitened blocks of Eqs. 5.4-5.5 are) or a landmark one (``B = 0``).
        """
        W = self.Hb.W.reshape(-1, 2, 6)
        A, B = W[:, :, :3], W[:, :, 3:]
        lm = np.all(B == 0.0, axis=(1, 2))
        rel = np.all(B[:, :, 2] == 0.0, axis=1) & np.all(B[:, :, :2] == -A[:, :, :2], axis=(1, 2))
        if not np.all(lm | rel):
            return None
        D: npt.NDArray[np.float64] = np.empty((len(W), 2, 3))  # reshaped to (P, 6) below
        D[:, :, :2] = -A[:, :, :2]
        D[:, :, 2] = A[:, :, 2]
        a3 = 3 * self.Hb.a.astype(np.int64)
        b3 = np.where(lm & ~rel, self.n, 3 * self.Hb.b.astype(np.int64))
        D = D.reshape(-1, 6)
        # Head: the pairs holding rows 0..n-1 (the only rows a pivot can sit on), row order.
        ph = min(len(W), (self.n - 1) // 2 + 1)
        order = ph + np.argsort(a3[ph:], kind="stable")  # tail, grouped by observer
        ta = a3[order]
        starts = np.flatnonzero(np.r_[True, ta[1:] != ta[:-1]]) if len(ta) else np.zeros(0, int)
        ptr = np.r_[starts, len(ta)].astype(np.int64)
        return (
            np.ascontiguousarray(a3[:ph]),
            np.ascontiguousarray(b3[:ph]),
            np.ascontiguousarray(D[:ph].reshape(-1)),
            ptr,
            np.ascontiguousarray(ta[starts]),
            np.ascontiguousarray(b3[order]),
            np.ascontiguousarray(D[order].reshape(-1)),
        )

    def col_norms_sq(self) -> npt.NDArray[np.float64]:
        Hb = self.Hb
        return self.k.col_norms_sq(Hb.a, Hb.b, Hb.W, self.n)

    def top_dense(self, top: int) -> npt.NDArray[np.float64]:
        vals, rows, cols, _ = self.Hb._coo(-(-top // 2))
        out = np.zeros((2 * (-(-top // 2)), self.n))
        np.add.at(out, (rows, cols), vals)
        return out[:top]

    def matvec(self, g: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        out = np.zeros(self.m)
        Hb = self.Hb
        self.k.matvec(Hb.a, Hb.b, Hb.W, g, out)
        return out

    def row_dot(self, g: npt.NDArray[np.float64], k: int) -> float:
        Hb = self.Hb
        return float(self.k.row_dot(Hb.a, Hb.b, Hb.W, g, k))

    def fused_step(self, g: npt.NDArray[np.float64], k: int, vk: float) -> npt.NDArray[np.float64]:
        """``H^T v``, ``v`` zero above row ``k``, ``vk`` on it, ``(H g)`` below; (n,)."""
        if self.rel is not None:
            self.gx[: self.n] = g
            self.k.fused_step_rel(*self.rel, self.gx, k, vk, self.y)
            return self.y[: self.n]
        Hb = self.Hb
        self.k.fused_step(Hb.a, Hb.b, Hb.W, g, k, vk, self.y)
        return self.y[: self.n]


def modified_householder_qr(
    H: sp.spmatrix | sp.sparray, tol: float | None = None
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.intp], int]:
    """Modified Householder QR with column pivoting, Algorithm 6 (Proposition 27).

    Parameters
    ----------
    H : scipy.sparse matrix, shape (m, n), m >= n
        The matrix to factor; its sparsity is preserved (never densified).
    tol : float, optional
        Stop when the largest remaining column norm is at most ``tol``; default
        ``max(m, n) * eps * max(1, max_j ||h_j||)``.

    Returns
    -------
    R : (rank, n) ndarray
        Upper trapezoidal, diagonal non-increasing in absolute value.
    perm : (n,) ndarray of int
        Column order, ``H[:, perm] = Q R``.
    rank : int
        Number of Householder steps (numerical rank of ``H``; ``3(N-1)`` for relative-only
        CL measurements).

    Notes
    -----
    The trailing matrix after ``l-1`` steps is ``H^{(l-1)}_{2,2} = H_{-(l-1)} [Gamma; I]``
    (Eq. 5.39) and is never formed. Per step: ``u = (h_l)_{-(l-1)} + H^1_{-(l-1)} gamma_l``
    (Eq. 5.48) by one sparse product, ``v`` from ``u`` by changing its first entry
    (Remark 21), ``delta = delta_2 + Gamma_bar^T delta_1`` with ``[delta_1; delta_2] = beta
    H_{-(l-1)}^T v`` (Eq. 5.51), ``s`` by Eq. (5.52), and ``Gamma`` by the rank-one update
    (5.56). Memory: ``H`` (O(N^2) non-zeros), ``Gamma`` and ``R`` (n x n), ``u`` (m): O(N^2).
    Time: O(nnz(H) + n^2) per step, 3N steps: O(N^3).

    References
    ----------
    Dissertation, Chapter 5, Section 5.5, Eqs. (5.39)-(5.56), Algorithm 6, Proposition 27.
    """
    R, perm, rank, _ = modified_householder_qr_info(H, tol)
    return R, perm, rank


def modified_householder_qr_info(
    H: sp.spmatrix | sp.sparray,
    tol: float | None = None,
    block: int = 32,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.intp], int, QRInfo]:
    """:func:`modified_householder_qr`, also returning a :class:`QRInfo` as fourth value.

    ``block`` is the number of rank-one updates of ``Gamma`` (Eq. 5.56) kept pending and
    applied together as one matrix product (the values are those of the one-by-one update;
    only the memory traffic changes); ``block=1`` applies each at once.
    """
    m, n = _check_matrix(H)
    return _mhqr(_Kernels(H), m, n, tol, block)


def modified_householder_qr_blocks(
    Hb: PairBlocks, tol: float | None = None, backend: Backend = "numba"
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.intp], int]:
    """:func:`modified_householder_qr` of a :class:`PairBlocks` matrix.

    The same Algorithm 6, step for step. ``backend="numba"``: the whole loop compiled on the
    2 x 3 blocks (:func:`activesense.cl._kernel.mhqr`, the two sparse products of each step
    one fused pass over the blocks); ``backend="numpy"``: :func:`modified_householder_qr` of
    ``Hb.tocsr()``, the reference the tests hold the kernel to. The same R, perm and rank to
    round-off.
    """
    R, perm, rank, _ = modified_householder_qr_blocks_info(Hb, tol, backend=backend)
    return R, perm, rank


def modified_householder_qr_blocks_info(
    Hb: PairBlocks, tol: float | None = None, block: int = 32, backend: Backend = "numba"
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.intp], int, QRInfo]:
    """:func:`modified_householder_qr_blocks`, also returning a :class:`QRInfo`.

    ``block`` as in :func:`modified_householder_qr_info`; ``backend`` as in
    :func:`modified_householder_qr_blocks` (ValueError for another value).
    """
    backend = check_backend(backend)
    m, n, block = _check_blocks(Hb, tol, block)
    if backend == "numpy":
        return _mhqr(_Kernels(Hb.tocsr()), m, n, tol, block)
    from activesense.cl import _kernel  # numba: imported on first use

    RPt, perm, rank, recomputed, tol_used = _kernel.mhqr(
        Hb.a, Hb.b, Hb.W, n, -1.0 if tol is None else float(tol), block
    )
    R = RPt[:rank][:, perm]
    return R, perm, int(rank), QRInfo(rank=int(rank), tol=float(tol_used), recomputed=recomputed)


def _check_blocks(Hb: PairBlocks, tol: float | None, block: int) -> tuple[int, int, int]:
    if not isinstance(Hb, PairBlocks):
        raise TypeError(f"Hb must be a PairBlocks, got {type(Hb).__name__}")
    m, n = Hb.shape
    if m < n:
        raise ValueError(f"Hb must have m >= n rows, got shape {Hb.shape}")
    if tol is not None:
        _default_tol(1.0, m, n, tol)  # validation only
    block = int(block)
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    return m, n, block


def _mhqr_blocks_reference(
    Hb: PairBlocks, tol: float | None = None, block: int = 32
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.intp], int, QRInfo]:
    """:func:`modified_householder_qr_blocks_info` by the Python loop :func:`_mhqr` over the
    compiled per-step kernels (the implementation before the loop was compiled whole): the
    reference of the tests."""
    m, n, block = _check_blocks(Hb, tol, block)
    return _mhqr(_BlockKernels(Hb), m, n, tol, block)


def _mhqr(
    K: _Kernels | _BlockKernels, m: int, n: int, tol: float | None, block: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.intp], int, QRInfo]:
    """The loop of Algorithm 6 on either kernel set (CSR or 2 x 3 blocks)."""
    block = int(block)
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    # Line 3: squared column norms of H, O(nnz).
    c = K.col_norms_sq()
    c_exact = c.copy()
    tol = _default_tol(float(np.sqrt(c.max(initial=0.0))), m, n, tol)
    top = min(m, n)
    # The rows of H that receive R's rows (row l of H holds rho of Eq. 5.50): dense, n x n.
    Htop = K.top_dense(top)  # columns in H's order, never swapped (read through perm)
    perm = np.arange(n)  # pivot position -> column of H
    # G[:k, j]: Gamma^{(k)} column of pivot position j >= k, minus the pending updates
    # sum_t Gp[t, :k] Dp[t, j] (gamma_t delta_t^T of Eq. 5.56, not yet applied).
    G = np.zeros((n, n))
    Gp = np.zeros((block, n))
    Dp = np.zeros((block, n))
    t = 0
    lo = n  # first column any pending update touches
    Rfull = np.zeros((n, n))  # rows of R, columns in H's order (R = Rfull[:, perm] at the end)
    g_full = np.zeros(n)  # coefficients of one column in terms of the columns of H
    v_full = None if K.fused else np.zeros(m)
    recomputed = 0
    rank = 0

    def flush(rows: int) -> None:
        nonlocal t, lo
        if t:
            G[:rows, lo:] -= Gp[:t, :rows].T @ Dp[:t, lo:]
            t, lo = 0, n

    for k in range(n):
        p = k + int(np.argmax(c[k:]))
        if not math.sqrt(max(c[p], 0.0)) > tol:
            break
        if p != k:  # Line 7: swap columns of H^(l-1), of Gamma, norms and permutation
            perm[k], perm[p] = perm[p], perm[k]
            c[k], c[p] = c[p], c[k]
            c_exact[k], c_exact[p] = c_exact[p], c_exact[k]
            for A, rows in ((G, k), (Dp, t)):
                if rows:
                    A[:rows, [k, p]] = A[:rows, [p, k]]
            lo = min(lo, k)
        gamma = G[:k, k] - Gp[:t, :k].T @ Dp[:t, k] if t else G[:k, k].copy()
        # Line 8, Eq. (5.48): u = (h_l)_{-(l-1)} + H^1_{-(l-1)} gamma_l, rows k.. of H g.
        g_full[perm[:k]] = gamma
        g_full[perm[k]] = 1.0
        # isinstance rather than K.fused (the same test): it tells mypy which methods K has
        if isinstance(K, _BlockKernels):  # u is formed inside the fused pass below; u1 now
            u1 = K.row_dot(g_full, k)
        else:
            assert v_full is not None  # for mypy: allocated for the unfused kernels
            v_full[:] = 0.0
            K.matvec_into(g_full, v_full)  # H g; rows k.. are u
            g_full[perm[: k + 1]] = 0.0
            u1 = float(v_full[k])
        # Line 9, Eqs. (5.24), (5.26): v differs from u in its first entry only.
        cstar = c[k]
        norm = math.sqrt(cstar)
        r = -norm if u1 >= 0.0 else norm
        beta = 1.0 / (cstar + abs(u1) * norm)
        v1 = u1 - r
        Rfull[k, perm[k]] = r
        rank = k + 1
        if k + 1 == n:
            break
        # Line 10, Eq. (5.51): [delta_1; delta_2] = beta H_{-(l-1)}^T v (v_full: zero above
        # row k, v1 at row k, u below).
        if isinstance(K, _BlockKernels):  # one pass: u = H g (Eq. 5.48) and H^T v, v unstored
            y = K.fused_step(g_full, k, v1)
            g_full[perm[: k + 1]] = 0.0
        else:
            assert v_full is not None  # for mypy, as above
            v_full[:k] = 0.0
            v_full[k] = v1
            y = K.rmatvec(v_full)
        yp = y[perm]
        yp *= beta
        d1 = yp[:k]
        d2 = yp[k + 1 :]
        rho = Htop[k, perm]  # row k of H, columns in pivot order
        rho2 = rho[k + 1 :]
        if k:
            # Eqs. (5.51)-(5.52) with one pass over Gamma_bar: Gamma_bar^T [delta_1, rho_1 -
            # v1 delta_1], the pending updates applied to the product.
            X = np.column_stack((d1, rho[:k] - v1 * d1))
            both = G[:k, k + 1 :].T @ X
            if t:
                both -= Dp[:t, k + 1 :].T @ (Gp[:t, :k] @ X)
            delta = d2 + both[:, 0]
            s = rho2 - v1 * d2 + both[:, 1]
            # Line 12, Eq. (5.56): upper part, the rank-one modification gamma delta^T of
            # Gamma_bar, queued.
            Gp[t, :k] = gamma
            Gp[t, k:] = 0.0
            Dp[t, : k + 1] = 0.0
            Dp[t, k + 1 :] = delta
            t += 1
            lo = min(lo, k + 1)
        else:
            delta = d2
            s = rho2 - v1 * d2
        G[k, k + 1 :] = -delta  # Eq. (5.56): last row of Gamma^(l)
        Rfull[k, perm[k + 1 :]] = s  # Line 11
        c[k + 1 :] -= s * s  # Lines 13-15
        if t == block:
            flush(k)
        # Norms that lost accuracy to downdating (see the module docstring); a column whose
        # exact norm is already <= tol can never be chosen again, no need to refresh it.
        ce = c_exact[k + 1 :]
        bad = np.flatnonzero((c[k + 1 :] <= _RECOMPUTE * ce) & (ce > tol * tol)) + (k + 1)
        if len(bad):
            flush(k)
            recomputed += _recompute_sparse(K, G, perm, c, c_exact, k, bad)
    R = Rfull[:rank][:, perm]
    return R, perm, rank, QRInfo(rank=rank, tol=tol, recomputed=recomputed)


def _recompute_sparse(
    K: _Kernels | _BlockKernels,
    G: npt.NDArray[np.float64],
    perm: npt.NDArray[np.intp],
    c: npt.NDArray[np.float64],
    c_exact: npt.NDArray[np.float64],
    k: int,
    bad: npt.NDArray[np.intp],
) -> int:
    """Exact norms of the trailing columns ``bad`` (xLAQP2's recomputation).

    The explicit column j of H^{(k)}_{2,2} is rows k+1.. of H [Gamma_j; e_j] (Eq. 5.47):
    one sparse product each, O(nnz(H)); happens for a handful of columns per factorization.
    """
    for j in bad:
        g = np.zeros(len(c))
        g[perm[: k + 1]] = G[: k + 1, j]
        g[perm[j]] = 1.0
        col = K.matvec(g)[k + 1 :]
        c[j] = float(col @ col)
        c_exact[j] = c[j]
    return len(bad)
