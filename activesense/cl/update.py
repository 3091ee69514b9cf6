"""The CL measurement update: batch EKF, sequential EKF, information filter, QR-compressed.

All five methods linearize once, at the prior ``x_{k|k-1}``, and process every accepted
measurement at that point, so on a well-conditioned problem they give the same posterior to
round-off:

* ``"batch"``: ``K = P H^T S^{-1}``, ``S = H P H^T + C_n`` (Eqs. 5.7-5.8), dense ``S``.
* ``"sequential"``: one 2-D measurement at a time, same ``H`` and residuals (the innovation of
  each is taken against the running estimate through the fixed ``H``); O(N^2) per
  measurement, O(N^4) per step for all pairs.
* ``"information"``: ``P+ = (P^{-1} + H^T H)^{-1}``, ``x+ = x + P+ H^T z~`` (Eqs. 5.9-5.10).
* ``"qr-modified"`` / ``"qr-standard"``: ``H Pi = Q R`` by the Modified (Algorithm 6, on the
  2 x 3 blocks of ``H``: :func:`~activesense.cl.qr.modified_householder_qr_blocks`) or
  Standard (Algorithm 5) Householder QR, then ``P+ = P - P Pi R^T Sigma^{-1} R Pi^T P`` with
  ``Sigma = R Pi^T P Pi R^T + I`` (Eq. 5.14) and ``x+ = x + P+ H^T z~`` (Eq. 5.15).

Backends: ``"qr-modified"`` with ``backend="numba"`` (the default) runs compiled end to end
(``_qr_modified``: blocks, residuals, NIS, gate and whitening in one pass, then the whole
Algorithm 6 in one call, then Eq. 5.14 with LAPACK); with ``backend="numpy"`` the numpy path
below (numpy measurement side, Algorithm 6 on the CSR matrix,
:func:`~activesense.cl.qr.modified_householder_qr`), which computes the same to round-off and
is its reference in the tests. The other methods have no kernel: ``backend`` does not change
them.

The measurement noise of each measurement is whitened first (``C_n = I`` as in the
dissertation), so any 2 x 2 positive definite ``R`` per measurement is accepted. Bearing
residuals are wrapped to (-pi, pi]. Optional chi-square gating drops a measurement whose own
NIS ``z~^T (H_k P H_k^T + R_k)^{-1} z~`` exceeds the ``gate_prob`` quantile of chi2(2).

References
----------
Dissertation (shared/seed), Chapter 5, Sections 5.3.3-5.3.4, Eqs. (5.7)-(5.10), (5.13)-(5.15).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs

from activesense._compile import Backend, check_backend
from activesense.cl.measurement import (
    landmark_blocks,
    landmark_predict,
    relative_blocks,
    relative_predict,
)
from activesense.cl.qr import PairBlocks, householder_qr, modified_householder_qr_blocks
from activesense.estimation.angles import wrap_angle

METHODS = ("qr-modified", "qr-standard", "batch", "sequential", "information")


def _check_noise(R: npt.ArrayLike, m: int, name: str) -> npt.NDArray[np.float64]:
    R = np.asarray(R, dtype=float)
    if R.shape != (m, 2, 2):
        raise ValueError(f"{name} must be a finite ({m}, 2, 2) array, got shape {R.shape}")
    # one covariance for every measurement (np.broadcast_to, as the fusion center passes it,
    # 380 of them a step at 20 robots): checking one is checking all
    Rc = R[:1] if m and R.strides[0] == 0 else R
    if not np.all(np.isfinite(Rc)):
        raise ValueError(f"{name} must be a finite ({m}, 2, 2) array, got shape {R.shape}")
    if m and not np.allclose(Rc, np.swapaxes(Rc, 1, 2), rtol=1e-10, atol=1e-14):
        raise ValueError(f"{name} must hold symmetric 2 x 2 covariances")
    if m and np.any(np.linalg.eigvalsh(Rc)[:, 0] <= 0.0):
        k = int(np.argmin(np.linalg.eigvalsh(Rc)[:, 0]))
        raise ValueError(f"{name}[{k}] must be positive definite, got {R[k].tolist()}")
    return R


@dataclass(frozen=True)
class RelativeObservations:
    """Robot-to-robot range and bearing measurements of one step, Eq. (5.2).

    Attributes
    ----------
    pairs : (m, 2) ndarray of int
        ``[observer, observed]`` robot indices, distinct.
    z : (m, 2) ndarray
        ``[range (m), bearing (rad) in the observer's frame]``.
    R : (m, 2, 2) ndarray
        Noise covariance ``C_n^{i,j}`` of each measurement, positive definite.
    """

    pairs: np.ndarray
    z: np.ndarray
    R: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        pairs = np.asarray(self.pairs)
        if pairs.size == 0:
            pairs = np.zeros((0, 2), dtype=np.int64)
        if pairs.ndim != 2 or pairs.shape[1] != 2 or not np.issubdtype(pairs.dtype, np.integer):
            raise ValueError(f"pairs must be an (m, 2) int array, got {pairs.dtype} {pairs.shape}")
        if np.any(pairs < 0) or np.any(pairs[:, 0] == pairs[:, 1]):
            raise ValueError(
                f"pairs must be non-negative distinct robot indices, got {pairs.tolist()}"
            )
        m = len(pairs)
        z = np.asarray(self.z, dtype=float) if m else np.zeros((0, 2))
        if z.shape != (m, 2) or not np.all(np.isfinite(z)):
            raise ValueError(f"z must be a finite ({m}, 2) array, got shape {np.shape(self.z)}")
        if m and np.any(z[:, 0] <= 0.0):
            raise ValueError(f"z ranges must be > 0, got {z[:, 0].min()!r}")
        R = _check_noise(self.R if m else np.zeros((0, 2, 2)), m, "R")
        object.__setattr__(self, "pairs", pairs.astype(np.int64))
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "R", R)

    def __len__(self) -> int:
        return len(self.pairs)


@dataclass(frozen=True)
class LandmarkObservations:
    """Range and bearing measurements of known landmarks.

    Attributes
    ----------
    robots : (l,) ndarray of int
        Observer of each measurement.
    landmarks : (l,) ndarray of int
        Row of the landmark position array (``landmarks`` argument of :func:`cl_update`).
    z : (l, 2) ndarray
        ``[range (m), bearing (rad)]``.
    R : (l, 2, 2) ndarray
        Noise covariance of each measurement, positive definite.
    """

    robots: np.ndarray
    landmarks: np.ndarray
    z: np.ndarray
    R: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        robots = np.asarray(self.robots).reshape(-1)
        lms = np.asarray(self.landmarks).reshape(-1)
        for name, a in (("robots", robots), ("landmarks", lms)):
            if a.size and (not np.issubdtype(a.dtype, np.integer) or np.any(a < 0)):
                raise ValueError(f"{name} must be non-negative integers, got {a.tolist()}")
        m = len(robots)
        if len(lms) != m:
            raise ValueError(f"landmarks must have {m} entries like robots, got {len(lms)}")
        z = np.asarray(self.z, dtype=float) if m else np.zeros((0, 2))
        if z.shape != (m, 2) or not np.all(np.isfinite(z)):
            raise ValueError(f"z must be a finite ({m}, 2) array, got shape {np.shape(self.z)}")
        R = _check_noise(self.R if m else np.zeros((0, 2, 2)), m, "R")
        object.__setattr__(self, "robots", robots.astype(np.int64))
        object.__setattr__(self, "landmarks", lms.astype(np.int64))
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "R", R)

    def __len__(self) -> int:
        return len(self.robots)


@dataclass(frozen=True)
class CLUpdateResult:
    """Posterior of one CL update.

    Attributes
    ----------
    x : (3N,) ndarray
        Posterior joint state, headings wrapped.
    P : (3N, 3N) ndarray
        Posterior covariance (symmetric).
    nis : (m_rel + m_lm,) ndarray
        Each measurement's own normalized innovation squared against the prior (relative
        measurements first, then landmark ones).
    accepted : (m_rel + m_lm,) ndarray of bool
        Which measurements passed the gate (all when ``gate_prob`` is None).
    rank : int
        Rank of the whitened Jacobian found by the QR's pivoting (``qr-*`` methods); -1 for
        the methods that do not factor it.
    """

    x: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray
    rank: int


def _blocks_and_cols(
    poses: npt.NDArray[np.float64],
    rel: RelativeObservations | None,
    lm: LandmarkObservations | None,
    landmarks: Any,  # (L, 2) float ndarray when lm has measurements (cl_update checks it)
) -> tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.int64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
]:
    """Dense 2 x 6 Jacobian blocks and the 6 state columns each touches, per measurement."""
    blocks: list[npt.NDArray[np.float64]] = []
    cols: list[npt.NDArray[np.int64]] = []
    resid: list[npt.NDArray[np.float64]] = []
    noise: list[npt.NDArray[np.float64]] = []
    if rel is not None and len(rel):
        Psi, Ups = relative_blocks(poses, rel.pairs)
        a, b = rel.pairs[:, 0], rel.pairs[:, 1]
        blocks.append(np.concatenate([Psi, Ups], axis=2))
        cols.append(np.c_[3 * a, 3 * a + 1, 3 * a + 2, 3 * b, 3 * b + 1, 3 * b + 2])
        h = relative_predict(poses, rel.pairs)
        resid.append(np.c_[rel.z[:, 0] - h[:, 0], wrap_angle(rel.z[:, 1] - h[:, 1])])
        noise.append(rel.R)
    if lm is not None and len(lm):
        lp = landmarks[lm.landmarks]
        a = lm.robots
        blk = np.zeros((len(a), 2, 6))
        blk[:, :, :3] = landmark_blocks(poses, a, lp)
        blocks.append(blk)
        c3 = np.c_[3 * a, 3 * a + 1, 3 * a + 2]
        cols.append(np.c_[c3, c3])  # second half has zero blocks
        h = landmark_predict(poses, lm.robots, lp)
        resid.append(np.c_[lm.z[:, 0] - h[:, 0], wrap_angle(lm.z[:, 1] - h[:, 1])])
        noise.append(lm.R)
    if not blocks:
        return np.zeros((0, 2, 6)), np.zeros((0, 6), int), np.zeros((0, 2)), np.zeros((0, 2, 2))
    return (
        np.concatenate(blocks),
        np.concatenate(cols),
        np.concatenate(resid),
        np.concatenate(noise),
    )


def cl_update(
    x: npt.ArrayLike,
    P: npt.ArrayLike,
    rel: RelativeObservations | None = None,
    lm: LandmarkObservations | None = None,
    landmarks: npt.ArrayLike | None = None,
    method: str = "qr-modified",
    gate_prob: float | None = None,
    backend: Backend = "numba",
) -> CLUpdateResult:
    """One CL measurement update of the joint state of N robots.

    Parameters
    ----------
    x : (3N,) array_like
        Prior joint state ``[x1, y1, phi1, ..., xN, yN, phiN]``.
    P : (3N, 3N) array_like
        Prior covariance.
    rel : RelativeObservations, optional
        Robot-to-robot measurements (any subset of ordered pairs).
    lm : LandmarkObservations, optional
        Measurements of known landmarks; needs ``landmarks``.
    landmarks : (L, 2) array_like, optional
        Landmark positions (m).
    method : {"qr-modified", "qr-standard", "batch", "sequential", "information"}
        How to process the stacked measurements (see the module docstring).
    gate_prob : float in (0, 1), optional
        Chi-square gate: drop measurements whose NIS exceeds ``chi2.ppf(gate_prob, 2)``.
    backend : {"numba", "numpy"}
        For ``"qr-modified"``: the compiled path or the numpy reference (module docstring).

    Returns
    -------
    CLUpdateResult

    Raises
    ------
    ValueError
        Ill-shaped or non-finite x, P; an unknown method or backend; gate_prob outside
        (0, 1); indices out of range; a measurement between coincident positions.
    TypeError
        rel or lm of the wrong type.

    References
    ----------
    Dissertation, Chapter 5, Eqs. (5.7)-(5.10), (5.13)-(5.15).
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or len(x) % 3 or not len(x) or not np.all(np.isfinite(x)):
        raise ValueError(f"x must be a finite (3N,) array, got shape {x.shape}")
    n = len(x)
    N = n // 3
    P = np.asarray(P, dtype=float)
    if P.shape != (n, n) or not np.all(np.isfinite(P)):
        raise ValueError(f"P must be a finite ({n}, {n}) array, got shape {P.shape}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    backend = check_backend(backend)
    if gate_prob is not None and not 0.0 < float(gate_prob) < 1.0:
        raise ValueError(f"gate_prob must be in (0, 1), got {gate_prob!r}")
    if rel is not None and not isinstance(rel, RelativeObservations):
        raise TypeError(f"rel must be RelativeObservations, got {type(rel).__name__}")
    if lm is not None and not isinstance(lm, LandmarkObservations):
        raise TypeError(f"lm must be LandmarkObservations, got {type(lm).__name__}")
    if rel is not None and len(rel) and rel.pairs.max() >= N:
        raise ValueError(f"rel.pairs must index robots 0..{N - 1}, got {rel.pairs.max()}")
    if lm is not None and len(lm):
        if landmarks is None:
            raise ValueError("landmarks (L, 2) positions are needed with lm")
        landmarks = np.asarray(landmarks, dtype=float)
        if landmarks.ndim != 2 or landmarks.shape[1] != 2:
            raise ValueError(f"landmarks must be an (L, 2) array, got shape {landmarks.shape}")
        if lm.robots.max() >= N or lm.landmarks.max() >= len(landmarks):
            raise ValueError(
                f"lm indices out of range: robots < {N}, landmarks < {len(landmarks)}, got "
                f"{lm.robots.max()} and {lm.landmarks.max()}"
            )
    if method == "qr-modified" and backend == "numba":
        out = _qr_modified(x, P, rel, lm, landmarks, gate_prob)
        if out is not None:
            return out
        # None: a measurement between coincident positions; the path below raises for it
    poses = x.reshape(N, 3)
    blocks, cols, resid, noise = _blocks_and_cols(poses, rel, lm, landmarks)
    M = len(resid)
    if M == 0:
        return CLUpdateResult(x.copy(), P.copy(), np.zeros(0), np.zeros(0, bool), 0)
    # Each measurement's own innovation covariance against the prior, for NIS and gating.
    Psub = P[cols[:, :, None], cols[:, None, :]]
    S_k = blocks @ Psub @ np.swapaxes(blocks, 1, 2) + noise
    nis = np.einsum("ki,ki->k", resid, np.linalg.solve(S_k, resid[:, :, None])[:, :, 0])
    if gate_prob is None:
        accepted = np.ones(M, dtype=bool)
    else:
        accepted = nis <= _chi2_threshold(float(gate_prob))
    if not np.any(accepted):
        return CLUpdateResult(wrap_states(x), P.copy(), nis, accepted, 0)
    # Whitening: L_k^{-1} of each C_n = L L^T, so that the noise is I (as in Section 5.3).
    keep = np.flatnonzero(accepted)
    Linv = np.linalg.inv(np.linalg.cholesky(noise[keep]))
    rw = np.einsum("kij,kj->ki", Linv, resid[keep]).ravel()
    if method == "sequential":
        Bw = Linv @ blocks[keep]
        x_new, P_new = _sequential(x, P, Bw, cols[keep], rw.reshape(-1, 2))
        return CLUpdateResult(wrap_states(x_new), P_new, nis, accepted, -1)
    K = len(keep)
    Bw = Linv @ blocks[keep]  # whitened 2 x 6 blocks
    # A relative measurement's blocks have Upsilon = [-Psi[:, :2], 0] (Eqs. 5.4-5.5), and so
    # have their whitened ones; the batched product need not negate exactly, so the identity
    # is restored (a round-off-level change) for the block form of the QR to recognize it.
    n_rel = 0 if rel is None else len(rel)
    is_rel = keep < n_rel
    Bw[is_rel, :, 0:2] = -Bw[is_rel, :, 3:5]
    # CSR straight from the blocks: 6 entries per row (a landmark row repeats its observer's
    # columns against zero entries, which sum_duplicates merges), structural zeros dropped.
    idx = np.repeat(cols[keep], 2, axis=0)
    Hw = sp.csr_matrix(
        (Bw.reshape(-1).copy(), idx.reshape(-1), np.arange(0, 12 * K + 1, 6)), shape=(2 * K, n)
    )
    Hw.sum_duplicates()
    Hw.eliminate_zeros()
    rank = -1
    if method == "batch":
        Hd = Hw.toarray()
        HP = Hd @ P
        S = HP @ Hd.T + np.eye(2 * K)  # Eq. (5.8)
        cS = sla.cho_factor(S)
        Kt = sla.cho_solve(cS, HP)  # K^T = S^{-1} H P
        x_new = x + Kt.T @ rw  # Eq. (5.7)
        P_new = P - HP.T @ Kt  # P - K S K^T = P - P H^T S^{-1} H P
    elif method == "information":
        cP = sla.cho_factor(P)
        Y = sla.cho_solve(cP, np.eye(n)) + (Hw.T @ Hw).toarray()  # Eq. (5.9)
        P_new = sla.cho_solve(sla.cho_factor(Y), np.eye(n))
        x_new = x + P_new @ (Hw.T @ rw)  # Eq. (5.10)
    else:
        if Hw.shape[0] < n:  # zero rows change neither R nor the rank; the QR wants m >= n
            Hw = sp.vstack([Hw, sp.csr_matrix((n - Hw.shape[0], n))], format="csr")
        if method == "qr-modified":  # the 2 x 3 block form
            c3 = cols[keep]
            Hb = PairBlocks(c3[:, 0] // 3, c3[:, 3] // 3, Bw[:, :, :3], Bw[:, :, 3:], n)
            R, perm, rank = modified_householder_qr_blocks(Hb.padded(n), backend=backend)
        else:
            R, perm, rank = householder_qr(Hw)
        Rt = np.zeros_like(R)
        Rt[:, perm] = R  # R Pi^T
        RP = Rt @ P
        Sigma = RP @ Rt.T + np.eye(rank)  # Eq. (5.14)
        Kt = sla.cho_solve(sla.cho_factor(Sigma), RP)
        P_new = P - RP.T @ Kt
        x_new = x + P_new @ (Hw.T @ np.r_[rw, np.zeros(Hw.shape[0] - len(rw))])  # Eq. (5.15)
    P_new = 0.5 * (P_new + P_new.T)
    return CLUpdateResult(wrap_states(x_new), P_new, nis, accepted, int(rank))


def _c(a: npt.NDArray[Any]) -> npt.NDArray[np.float64]:
    """``a`` as a writable C-contiguous float64 array (one compiled signature of the kernels)."""
    if a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=np.float64, order="C")


def _qr_modified(
    x: npt.NDArray[np.float64],
    P: npt.NDArray[np.float64],
    rel: RelativeObservations | None,
    lm: LandmarkObservations | None,
    landmarks: Any,  # (L, 2) float ndarray when lm has measurements (cl_update checks it)
    gate_prob: float | None,
) -> CLUpdateResult | None:
    """``method="qr-modified"`` with the measurement side and Algorithm 6 compiled.

    The same computation as the general path below (which the tests hold it to): blocks,
    residuals, NIS, gate and whitening in one pass (:func:`activesense.cl._kernel.cl_whiten`),
    the whole Modified Householder QR in one call (:func:`activesense.cl._kernel.mhqr`, as
    :func:`~activesense.cl.qr.modified_householder_qr_blocks`), then Eqs. (5.14)-(5.15) with
    LAPACK's Cholesky. Returns None when a measurement joins two coincident positions: the
    general path then raises its error.
    """
    from activesense.cl import _kernel  # numba: imported on first use

    n_rel = 0 if rel is None else len(rel)
    n_lm = 0 if lm is None else len(lm)
    M = n_rel + n_lm
    if M == 0:
        return CLUpdateResult(x.copy(), P.copy(), np.zeros(0), np.zeros(0, bool), 0)
    # the tests on rel / lm name them (not only n_rel / n_lm) so that mypy sees them not None
    if lm is not None and n_lm:
        if rel is not None and n_rel:
            obs = np.concatenate([rel.pairs[:, 0], lm.robots])
            tgt = np.concatenate([rel.pairs[:, 1], lm.robots])
            z = np.concatenate([rel.z, lm.z])
            Rn = np.concatenate([rel.R, lm.R])
        else:
            obs, tgt, z, Rn = lm.robots, lm.robots, lm.z, lm.R
        lm_pos = _c(landmarks[lm.landmarks])
    elif rel is not None:  # M > 0 and no landmark measurement: all are relative
        obs, tgt, z, Rn = rel.pairs[:, 0], rel.pairs[:, 1], rel.z, rel.R
        lm_pos = _NO_LANDMARKS
    else:  # not reached: M > 0 needs rel or lm
        raise AssertionError(f"{M} measurements with neither rel nor lm")
    thr = np.inf if gate_prob is None else _chi2_threshold(float(gate_prob))
    Pc = _c(P)
    ok, nis, accepted, a, b, W, rw, Htr = _kernel.cl_whiten(
        _c(x), Pc, _i64(obs), _i64(tgt), n_rel, lm_pos, _c(z), _c(Rn), thr
    )
    if not ok:
        return None
    if not len(rw):
        return CLUpdateResult(wrap_states(x), P.copy(), nis, accepted, 0)
    n = len(x)
    Rt, _, rank, _, _ = _kernel.mhqr(a, b, W, n, -1.0, 32)
    Rt = Rt[:rank]  # R Pi^T
    RP = Rt @ Pc
    Sigma = RP @ Rt.T  # Eq. (5.14)
    Sigma.flat[:: rank + 1] += 1.0
    cS, info = _potrf(Sigma, lower=False, overwrite_a=True)
    if info:
        raise np.linalg.LinAlgError(f"Sigma of Eq. (5.14) is not positive definite (potrf {info})")
    Kt, _ = _potrs(cS, RP, lower=False)
    P_new = Pc - RP.T @ Kt
    x_new = x + P_new @ Htr  # Eq. (5.15)
    P_new += P_new.T
    P_new *= 0.5
    x_new[2::3] = wrap_angle(x_new[2::3])
    return CLUpdateResult(x_new, P_new, nis, accepted, int(rank))


_NO_LANDMARKS = np.zeros((0, 2))


def _i64(a: npt.NDArray[Any]) -> npt.NDArray[np.int64]:
    return a if a.dtype == np.int64 and a.flags.c_contiguous else np.ascontiguousarray(a, np.int64)


@lru_cache(maxsize=64)
def _chi2_threshold(prob: float) -> float:
    # The chi2(2) quantile in closed form, -2 ln(1 - p): scipy.stats would cost every robot
    # process about 1 s of CPU and 70 MB at import for this one number.
    return -2.0 * math.log1p(-prob)


def _sequential(
    x: npt.NDArray[np.float64],
    P: npt.NDArray[np.float64],
    Bw: npt.NDArray[np.float64],
    cols: npt.NDArray[np.int64],
    rw: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Sequential EKF over whitened 2-D measurements at a fixed linearization point."""
    x_prior = x
    x = x.copy()
    P = P.copy()
    I2 = np.eye(2)
    for k in range(len(rw)):
        c = cols[k]
        Hk = Bw[k]
        PH = P[:, c] @ Hk.T  # (n, 2)
        S = Hk @ PH[c] + I2
        e = rw[k] - Hk @ (x[c] - x_prior[c])
        Kk = np.linalg.solve(S, PH.T).T
        x += Kk @ e
        P -= Kk @ PH.T
    return x, 0.5 * (P + P.T)


def wrap_states(x: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Joint state with every heading wrapped to (-pi, pi].

    Parameters
    ----------
    x : (3N,) array_like

    Returns
    -------
    (3N,) ndarray
    """
    x = np.array(x, dtype=float)
    x[2::3] = wrap_angle(x[2::3])
    return x
