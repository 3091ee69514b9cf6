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

import numpy as np
import scipy.sparse as sp

try:  # compiled kernels of scipy.sparse without the per-call overhead of the matrix classes
    from scipy.sparse._sparsetools import csc_matvec as _csc_matvec
    from scipy.sparse._sparsetools import csr_matvec as _csr_matvec
except ImportError:  # pragma: no cover - a scipy without the private module: public API below
    _csc_matvec = None
    _csr_matvec = None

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


def _check_matrix(H, name: str = "H"):
    if not sp.issparse(H):
        raise TypeError(f"{name} must be a scipy.sparse matrix, got {type(H).__name__}")
    m, n = H.shape
    if m < n:
        raise ValueError(f"{name} must have m >= n rows, got shape {H.shape}")
    if n == 0:
        raise ValueError(f"{name} must have at least one column, got shape {H.shape}")
    return m, n


def _default_tol(col_norm_max: float, m: int, n: int, tol) -> float:
    if tol is None:
        return max(m, n) * _EPS * max(col_norm_max, 1.0)
    tol = float(tol)
    if not np.isfinite(tol) or tol < 0.0:
        raise ValueError(f"tol must be a finite number >= 0, got {tol!r}")
    return tol


def householder_qr(H, tol=None):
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


def _recompute_dense(A, c, c_exact, k, tol2):
    """Recompute downdated norms that lost accuracy (xLAQP2), dense trailing matrix."""
    ce = c_exact[k + 1 :]
    idx = np.flatnonzero((c[k + 1 :] <= _RECOMPUTE * ce) & (ce > tol2)) + (k + 1)
    if len(idx):
        cols = A[k + 1 :, idx]
        c[idx] = np.einsum("ij,ij->j", cols, cols)
        c_exact[idx] = c[idx]


class _Kernels:
    """Sparse products of Algorithm 6 on the CSR form of H, without per-call overhead."""

    def __init__(self, H):
        Hr = sp.csr_matrix(H, dtype=float, copy=True)
        Hr.sum_duplicates()
        Hr.sort_indices()
        self.Hr = Hr
        self.m, self.n = Hr.shape

    def matvec(self, g):
        """H g, shape (m,)."""
        if _csr_matvec is None:  # pragma: no cover
            return self.Hr @ g
        out = np.zeros(self.m)
        _csr_matvec(self.m, self.n, self.Hr.indptr, self.Hr.indices, self.Hr.data, g, out)
        return out

    def matvec_into(self, g, out):
        """out += H g, in place (out of shape (m,))."""
        if _csr_matvec is None:  # pragma: no cover
            out += self.Hr @ g
            return
        _csr_matvec(self.m, self.n, self.Hr.indptr, self.Hr.indices, self.Hr.data, g, out)

    def rmatvec(self, v):
        """H^T v, shape (n,) (reads v row by row: CSR of H is CSC of H^T)."""
        if _csc_matvec is None:  # pragma: no cover
            return self.Hr.T @ v
        out = np.zeros(self.n)
        _csc_matvec(self.n, self.m, self.Hr.indptr, self.Hr.indices, self.Hr.data, v, out)
        return out


def modified_householder_qr(H, tol=None):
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


def modified_householder_qr_info(H, tol=None, block=32):
    """:func:`modified_householder_qr`, also returning a :class:`QRInfo` as fourth value.

    ``block`` is the number of rank-one updates of ``Gamma`` (Eq. 5.56) kept pending and
    applied together as one matrix product (the values are those of the one-by-one update;
    only the memory traffic changes); ``block=1`` applies each at once.
    """
    m, n = _check_matrix(H)
    block = int(block)
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    K = _Kernels(H)
    Hr = K.Hr
    # Line 3: squared column norms of H, O(nnz).
    c = np.bincount(Hr.indices, weights=Hr.data * Hr.data, minlength=n).astype(float)
    c_exact = c.copy()
    tol = _default_tol(float(np.sqrt(c.max(initial=0.0))), m, n, tol)
    top = min(m, n)
    # The rows of H that receive R's rows (row l of H holds rho of Eq. 5.50): dense, n x n.
    Htop = Hr[:top].toarray()  # columns kept in pivot-position order (swapped below)
    perm = np.arange(n)  # pivot position -> column of H
    # G[:k, j]: Gamma^{(k)} column of pivot position j >= k, minus the pending updates
    # sum_t Gp[t, :k] Dp[t, j] (gamma_t delta_t^T of Eq. 5.56, not yet applied).
    G = np.zeros((n, n))
    Gp = np.zeros((block, n))
    Dp = np.zeros((block, n))
    t = 0
    lo = n  # first column any pending update touches
    Rfull = np.zeros((n, n))  # rows of R, columns in pivot-position order
    g_full = np.zeros(n)  # coefficients of one column in terms of the columns of H
    v_full = np.zeros(m)
    recomputed = 0
    rank = 0

    def flush(rows):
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
            for A, rows in ((G, k), (Dp, t), (Rfull, k), (Htop, top)):
                if rows:
                    A[:rows, [k, p]] = A[:rows, [p, k]]
            lo = min(lo, k)
        gamma = G[:k, k] - Gp[:t, :k].T @ Dp[:t, k] if t else G[:k, k].copy()
        # Line 8, Eq. (5.48): u = (h_l)_{-(l-1)} + H^1_{-(l-1)} gamma_l, rows k.. of H g.
        g_full[perm[:k]] = gamma
        g_full[perm[k]] = 1.0
        v_full[:] = 0.0
        K.matvec_into(g_full, v_full)  # H g; rows k.. are u
        g_full[perm[: k + 1]] = 0.0
        # Line 9, Eqs. (5.24), (5.26): v differs from u in its first entry only.
        cstar = c[k]
        u1 = float(v_full[k])
        norm = math.sqrt(cstar)
        r = -norm if u1 >= 0.0 else norm
        beta = 1.0 / (cstar + abs(u1) * norm)
        v1 = u1 - r
        Rfull[k, k] = r
        rank = k + 1
        if k + 1 == n:
            break
        # Line 10, Eq. (5.51): [delta_1; delta_2] = beta H_{-(l-1)}^T v (v_full: zero above
        # row k, v1 at row k, u below).
        v_full[:k] = 0.0
        v_full[k] = v1
        y = K.rmatvec(v_full)
        yp = y[perm]
        yp *= beta
        d1 = yp[:k]
        d2 = yp[k + 1 :]
        rho = Htop[k]  # columns already in pivot order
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
        Rfull[k, k + 1 :] = s  # Line 11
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
    R = Rfull[:rank].copy()
    return R, perm, rank, QRInfo(rank=rank, tol=tol, recomputed=recomputed)


def _recompute_sparse(K, G, perm, c, c_exact, k, bad):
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
