"""Relative and landmark range-bearing measurements and their Jacobians, Eqs. (5.2)-(5.6).

Robot ``i`` measuring robot ``j`` records ``z^{i,j} = [d^{i,j}, theta^{i,j}] + n^{i,j}`` with
``d = ||p^j - p^i||`` and ``theta = atan2(y^j - y^i, x^j - x^i) - phi^i`` (Eq. 5.2). Linearized
(Eq. 5.3) it reads ``Psi^{i,j} x~^i + Upsilon^{i,j} x~^j`` with the 2 x 3 blocks of
Eqs. (5.4)-(5.5); stacking any set of ordered pairs gives the sparse ``H`` of Eq. (5.6), with at
most 9 non-zeros per pair. A known landmark at ``l`` is the same model with a fixed ``p^j = l``:
only the observer's block ``Psi`` remains.

References
----------
Dissertation (shared/seed), Chapter 5, Section 5.3.2, Eqs. (5.2)-(5.6).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from activesense.cl.qr import PairBlocks
from activesense.estimation.angles import wrap_angle


def _check_poses(poses: npt.ArrayLike) -> npt.NDArray[np.float64]:
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3 or not np.all(np.isfinite(poses)):
        raise ValueError(f"poses must be a finite (N, 3) array, got shape {poses.shape}")
    return poses


def _check_pairs(pairs: npt.ArrayLike, N: int) -> npt.NDArray[np.int64]:
    pairs = np.asarray(pairs)
    if pairs.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or not np.issubdtype(pairs.dtype, np.integer):
        raise ValueError(f"pairs must be an (m, 2) integer array, got {pairs.dtype} {pairs.shape}")
    if pairs.min() < 0 or pairs.max() >= N:
        raise ValueError(
            f"pairs must index robots 0..{N - 1}, got range {pairs.min()}..{pairs.max()}"
        )
    if np.any(pairs[:, 0] == pairs[:, 1]):
        bad = pairs[pairs[:, 0] == pairs[:, 1]][0]
        raise ValueError(f"pairs must be ordered pairs of distinct robots, got {bad.tolist()}")
    return pairs.astype(np.int64)


def all_pairs(N: int) -> npt.NDArray[np.int64]:
    """Every ordered pair ``(i, j)``, ``i != j``, in the row order of Eq. (5.6).

    Parameters
    ----------
    N : int
        Number of robots.

    Returns
    -------
    (N (N-1), 2) ndarray of int
        ``[observer, observed]`` rows: for ``i < j`` the pair ``(i, j)`` then ``(j, i)``,
        grouped by ``i`` as in Eq. (5.6).
    """
    N = int(N)
    if N < 2:
        raise ValueError(f"N must be >= 2, got {N}")
    i, j = np.triu_indices(N, k=1)
    return np.stack([np.c_[i, j], np.c_[j, i]], axis=1).reshape(-1, 2).astype(np.int64)


def _geometry(
    p_obs: npt.NDArray[np.float64], p_tgt: npt.NDArray[np.float64]
) -> tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
]:
    d = p_tgt - p_obs
    r2 = np.einsum("ij,ij->i", d, d)
    if np.any(r2 <= 0.0):
        raise ValueError("a measurement joins two coincident positions (zero distance)")
    r = np.sqrt(r2)
    E = d / r[:, None]  # (p^j - p^i)^T / ||.||, Eq. (5.4)
    B = np.c_[-d[:, 1], d[:, 0]] / r2[:, None]  # (p^j - p^i)^T J^T / ||.||^2
    return d, r, E, B


def relative_predict(poses: npt.ArrayLike, pairs: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Predicted relative measurements ``h^{i,j}``, Eq. (5.2).

    Parameters
    ----------
    poses : (N, 3) array_like
    pairs : (m, 2) array_like of int
        ``[observer, observed]``.

    Returns
    -------
    (m, 2) ndarray
        ``[range (m), bearing in the observer's frame (rad, wrapped)]``.

    References
    ----------
    Dissertation, Chapter 5, Eq. (5.2).
    """
    poses = _check_poses(poses)
    pairs = _check_pairs(pairs, len(poses))
    d = poses[pairs[:, 1], :2] - poses[pairs[:, 0], :2]
    rng = np.hypot(d[:, 0], d[:, 1])
    brg = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - poses[pairs[:, 0], 2])
    return np.c_[rng, np.atleast_1d(brg)]


def relative_blocks(
    poses: npt.ArrayLike, pairs: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The 2 x 3 blocks ``Psi^{i,j}`` and ``Upsilon^{i,j}`` of Eqs. (5.4)-(5.5).

    Returns
    -------
    Psi, Upsilon : (m, 2, 3) ndarray
        Jacobians of ``[d, theta]`` with respect to the observer's and the observed pose.
    """
    poses = _check_poses(poses)
    pairs = _check_pairs(pairs, len(poses))
    _, _, E, B = _geometry(poses[pairs[:, 0], :2], poses[pairs[:, 1], :2])
    m = len(pairs)
    Psi = np.zeros((m, 2, 3))
    Ups = np.zeros((m, 2, 3))
    Psi[:, 0, :2] = -E
    Psi[:, 1, :2] = -B
    Psi[:, 1, 2] = -1.0
    Ups[:, 0, :2] = E
    Ups[:, 1, :2] = B
    return Psi, Ups


def jacobian(poses: npt.ArrayLike, pairs: npt.ArrayLike) -> sp.csr_matrix:
    """The sparse measurement matrix ``H`` of Eq. (5.6) for any set of ordered pairs.

    Parameters
    ----------
    poses : (N, 3) array_like
        Linearization point, ``[x, y, phi]`` per robot.
    pairs : (m, 2) array_like of int
        ``[observer, observed]``; rows ``2k, 2k+1`` of ``H`` are range and bearing of pair k.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (2m, 3N)
        ``H^{i,j} = [0 .. Psi^{i,j} .. Upsilon^{i,j} .. 0]`` stacked; 9 non-zeros per pair.

    References
    ----------
    Dissertation, Chapter 5, Eqs. (5.3)-(5.6).
    """
    poses = _check_poses(poses)
    N = len(poses)
    pairs = _check_pairs(pairs, N)
    P = len(pairs)
    if P == 0:
        return sp.csr_matrix((0, 3 * N))
    a, b = pairs[:, 0], pairs[:, 1]
    _, _, E, B = _geometry(poses[a, :2], poses[b, :2])
    # Per pair, 4 entries on the range row then 5 on the bearing row: CSR built directly.
    cols = np.empty((P, 9), dtype=np.int64)
    vals = np.empty((P, 9))
    cols[:, 0], cols[:, 1], cols[:, 2], cols[:, 3] = 3 * a, 3 * a + 1, 3 * b, 3 * b + 1
    vals[:, 0:2], vals[:, 2:4] = -E, E
    cols[:, 4], cols[:, 5], cols[:, 6] = 3 * a, 3 * a + 1, 3 * a + 2
    cols[:, 7], cols[:, 8] = 3 * b, 3 * b + 1
    vals[:, 4:6], vals[:, 6], vals[:, 7:9] = -B, -1.0, B
    indptr = np.zeros(2 * P + 1, dtype=np.int64)
    indptr[1::2] = 4
    indptr[2::2] = 5
    indptr = np.cumsum(indptr)
    H = sp.csr_matrix((vals.ravel(), cols.ravel(), indptr), shape=(2 * P, 3 * N))
    H.sort_indices()
    return H


def jacobian_blocks(poses: npt.ArrayLike, pairs: npt.ArrayLike) -> PairBlocks:
    """``H`` of Eq. (5.6) as its 2 x 3 blocks, for :func:`modified_householder_qr_blocks`.

    Same matrix as :func:`jacobian` (``jacobian_blocks(p, q).tocsr()`` equals
    ``jacobian(p, q)``), held as a :class:`~activesense.cl.qr.PairBlocks`.

    Parameters
    ----------
    poses : (N, 3) array_like
    pairs : (m, 2) array_like of int
        ``[observer, observed]``, at least one pair.

    Returns
    -------
    PairBlocks
    """
    poses = _check_poses(poses)
    pairs = _check_pairs(pairs, len(poses))
    Psi, Ups = relative_blocks(poses, pairs)
    return PairBlocks(pairs[:, 0], pairs[:, 1], Psi, Ups, 3 * len(poses))


def landmark_predict(
    poses: npt.ArrayLike, robots: npt.ArrayLike, landmark_pos: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Predicted range-bearing of known landmarks, Eq. (5.2) with ``p^j`` fixed.

    Parameters
    ----------
    poses : (N, 3) array_like
    robots : (l,) array_like of int
        Observer of each measurement.
    landmark_pos : (l, 2) array_like
        Position of the landmark each measurement sees.

    Returns
    -------
    (l, 2) ndarray
        ``[range, bearing]``.
    """
    poses = _check_poses(poses)
    robots = np.asarray(robots, dtype=np.int64)
    lp = np.asarray(landmark_pos, dtype=float).reshape(-1, 2)
    d = lp - poses[robots, :2]
    brg = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - poses[robots, 2])
    return np.c_[np.hypot(d[:, 0], d[:, 1]), np.atleast_1d(brg)]


def landmark_jacobian(
    poses: npt.ArrayLike, robots: npt.ArrayLike, landmark_pos: npt.ArrayLike
) -> sp.csr_matrix:
    """Sparse Jacobian of landmark measurements with respect to the joint state.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (2l, 3N)
        Row pair k holds ``Psi`` of Eq. (5.4) for observer ``robots[k]`` with ``p^j`` the
        landmark (5 non-zeros).
    """
    poses = _check_poses(poses)
    N = len(poses)
    robots = np.asarray(robots, dtype=np.int64)
    L = len(robots)
    if L == 0:
        return sp.csr_matrix((0, 3 * N))
    lp = np.asarray(landmark_pos, dtype=float).reshape(-1, 2)
    _, _, E, B = _geometry(poses[robots, :2], lp)
    a = robots
    cols = np.empty((L, 5), dtype=np.int64)
    vals = np.empty((L, 5))
    cols[:, 0], cols[:, 1] = 3 * a, 3 * a + 1
    vals[:, 0:2] = -E
    cols[:, 2], cols[:, 3], cols[:, 4] = 3 * a, 3 * a + 1, 3 * a + 2
    vals[:, 2:4], vals[:, 4] = -B, -1.0
    indptr = np.zeros(2 * L + 1, dtype=np.int64)
    indptr[1::2] = 2
    indptr[2::2] = 3
    indptr = np.cumsum(indptr)
    return sp.csr_matrix((vals.ravel(), cols.ravel(), indptr), shape=(2 * L, 3 * N))


def landmark_blocks(
    poses: npt.ArrayLike, robots: npt.ArrayLike, landmark_pos: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """The observer block ``Psi`` (Eq. 5.4) of each landmark measurement.

    Returns
    -------
    (l, 2, 3) ndarray
    """
    poses = _check_poses(poses)
    robots = np.asarray(robots, dtype=np.int64)
    lp = np.asarray(landmark_pos, dtype=float).reshape(-1, 2)
    _, _, E, B = _geometry(poses[robots, :2], lp)
    Psi = np.zeros((len(robots), 2, 3))
    Psi[:, 0, :2] = -E
    Psi[:, 1, :2] = -B
    Psi[:, 1, 2] = -1.0
    return Psi
