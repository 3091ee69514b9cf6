"""Runtime and accuracy of the QR factorizations of the CL Jacobian, Section 5.6.

For each team size N, random poses are drawn (positions uniform in a square of side
``10 sqrt(N)`` m, so the density stays constant; headings uniform), every robot measures every
other one (``2N(N-1) x 3N`` Jacobian of Eq. 5.6), and each method factors the same ``H``:

* ``modified``: Modified Householder QR, Algorithm 6 (this package);
* ``standard``: Standard Householder QR, Algorithm 5 (dense, O(N^4));
* ``suitesparse``: SuiteSparseQR through the optional ``sparseqr`` package (multifrontal);
* ``lapack``: LAPACK's dense column-pivoted QR (``scipy.linalg.qr(pivoting=True)``, geqp3).

Reported per N and method: median CPU-wall runtime over the trials, median Frobenius norm of
``H^T H - R^T R`` (columns permuted alike; Table 5.3), the rank found, and a least-squares fit
of ``log t = a log N + b`` (Eq. 5.57).

References
----------
Dissertation (shared/seed), Chapter 5, Section 5.6, Tables 5.2-5.3, Figures 5.2-5.3, Eq. (5.57).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from activesense.cl import all_pairs, householder_qr, jacobian, modified_householder_qr

METHODS = ("modified", "standard", "suitesparse", "lapack")
#: team sizes of Tables 5.2-5.3 (here up to 1000)
DEFAULT_NS = (3, 4, 5, 6, 7, 8, 9, 10, 20, 30, 40, 50, 100, 200, 300, 500, 1000)
#: largest N each method runs by default (the dense / O(N^4) ones are slow)
DEFAULT_MAX_N = {"modified": 1000, "standard": 50, "suitesparse": 300, "lapack": 100}


def suitesparse_available() -> bool:
    """Whether the optional ``sparseqr`` package (SuiteSparseQR) can be imported."""
    try:
        import sparseqr  # noqa: F401
    except (ImportError, OSError):
        return False
    return True


def random_jacobian(N: int, rng: np.random.Generator) -> sp.csr_matrix:
    """The all-pairs CL Jacobian of Eq. (5.6) at random poses.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (2N(N-1), 3N)
    """
    side = 10.0 * np.sqrt(N)
    poses = np.c_[rng.uniform(0.0, side, (N, 2)), rng.uniform(-np.pi, np.pi, N)]
    return jacobian(poses, all_pairs(N))


def factor(method: str, H: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray, int, float]:
    """Factor ``H`` by ``method``; returns ``(R (rank, n) ndarray, perm (n,), rank, seconds)``."""
    if method == "modified":
        t = time.perf_counter()
        R, perm, rank = modified_householder_qr(H)
        return R, perm, rank, time.perf_counter() - t
    if method == "standard":
        t = time.perf_counter()
        R, perm, rank = householder_qr(H)
        return R, perm, rank, time.perf_counter() - t
    if method == "suitesparse":
        import sparseqr

        Hc = H.tocoo()
        B = np.zeros((H.shape[0], 1))
        t = time.perf_counter()
        _, R, E, rank = sparseqr.rz(Hc, B, tolerance=-2.0)  # SPQR's default rank tolerance
        dt = time.perf_counter() - t
        perm = np.arange(H.shape[1]) if E is None else np.asarray(E)
        return R.toarray()[:rank], perm, int(rank), dt
    if method == "lapack":
        Hd = H.toarray()
        t = time.perf_counter()
        R, perm = sla.qr(Hd, mode="r", pivoting=True)
        dt = time.perf_counter() - t
        d = np.abs(np.diag(R))
        rank = int(np.count_nonzero(d > max(Hd.shape) * np.finfo(float).eps * d[0]))
        return R[:rank], perm, rank, dt
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def gram_error(H: sp.csr_matrix, R: np.ndarray, perm: np.ndarray) -> float:
    """Frobenius norm of ``(H^T H)[perm][:, perm] - R^T R`` (Table 5.3)."""
    HtH = (H.T @ H).toarray()[np.ix_(perm, perm)]
    return float(np.linalg.norm(HtH - R.T @ R))


@dataclass(frozen=True)
class Row:
    """One (N, method) entry of Tables 5.2-5.3."""

    N: int
    method: str
    median_s: float
    frob: float
    rank: int
    trials: int


def trials_for(N: int, trials: int) -> int:
    """Fewer trials for the large teams (their runtime is long and stable)."""
    if N >= 200:
        return 1
    if N >= 100:
        return min(trials, 3)
    return trials


def run_cl_qr(
    ns: Iterable[int] = DEFAULT_NS,
    methods: Iterable[str] = METHODS,
    trials: int = 5,
    max_n: Mapping[str, int] | None = None,
    seed: int = 0,
    progress: Callable[..., Iterable[int]] | None = None,
) -> dict[str, Any]:
    """Tables 5.2-5.3 on this machine.

    Parameters
    ----------
    ns : sequence of int
        Team sizes.
    methods : sequence of str
        Subset of :data:`METHODS`; ``suitesparse`` is skipped when not importable.
    trials : int
        Trials per N (random poses each); fewer for N >= 100 (:func:`trials_for`).
    max_n : dict, optional
        Largest N per method (default :data:`DEFAULT_MAX_N`).
    seed : int
        Seed of the poses.
    progress : callable, optional
        ``progress(iterable, total=..., desc=...)`` wrapper for a progress bar.

    Returns
    -------
    dict
        ``rows`` (list of :class:`Row`), ``fits`` (method -> {"slope", "intercept"} of
        log t vs log N for N >= 20), ``skipped`` (method -> reason).
    """
    max_n = {**DEFAULT_MAX_N, **(max_n or {})}
    methods = list(methods)
    skipped = {}
    if "suitesparse" in methods and not suitesparse_available():
        methods.remove("suitesparse")
        skipped["suitesparse"] = (
            "sparseqr not importable (pip install '.[suitesparse]' with libsuitesparse-dev)"
        )
    rng = np.random.default_rng(seed)
    rows = []
    ns = [int(N) for N in ns]
    it = progress(ns, total=len(ns), desc="cl-qr") if progress else ns
    for N in it:
        times: dict[str, list[float]] = {m: [] for m in methods}
        errs: dict[str, list[float]] = {m: [] for m in methods}
        ranks = {m: 0 for m in methods}
        for _ in range(trials_for(N, trials)):
            H = random_jacobian(N, rng)
            for m in methods:
                if N > max_n.get(m, 0):
                    continue
                R, perm, rank, dt = factor(m, H)
                times[m].append(dt)
                errs[m].append(gram_error(H, R, perm))
                ranks[m] = rank
        for m in methods:
            if times[m]:
                rows.append(
                    Row(
                        N,
                        m,
                        float(np.median(times[m])),
                        float(np.median(errs[m])),
                        ranks[m],
                        len(times[m]),
                    )
                )
    fits = {}
    for m in methods:
        pts = [(r.N, r.median_s) for r in rows if r.method == m and r.N >= 20]
        if len(pts) >= 2:
            x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
            slope, intercept = np.polyfit(x, y, 1)
            fits[m] = {"slope": float(slope), "intercept": float(intercept), "points": len(pts)}
    return {"rows": rows, "fits": fits, "skipped": skipped}
