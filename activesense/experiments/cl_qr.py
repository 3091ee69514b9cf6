"""Runtime and accuracy of the QR factorizations of the CL Jacobian, Section 5.6.

For each team size N, random poses are drawn (positions uniform in a square of side
``10 sqrt(N)`` m, so the density stays constant; headings uniform), every robot measures every
other one (the ``2N(N-1) x 3N`` Jacobian of Eq. 5.6), and each method factors the same ``H``:

* ``modified``: Modified Householder QR, Algorithm 6, on ``H`` held as its 2 x 3 blocks
  (:func:`activesense.cl.modified_householder_qr_blocks` on
  :func:`activesense.cl.jacobian_blocks`, the compiled kernel that ``cl_update`` runs): the
  MH-QR column of Tables 5.2-5.3;
* ``modified-generic``: the same Algorithm 6 on a ``scipy.sparse`` ``H``
  (:func:`activesense.cl.modified_householder_qr`, the path of any other sparse matrix);
* ``standard``: Standard Householder QR, Algorithm 5 (dense, O(N^4));
* ``suitesparse``: SuiteSparseQR through the optional ``sparseqr`` package (multifrontal);
* ``lapack``: LAPACK's dense column-pivoted QR (``scipy.linalg.qr(pivoting=True)``, geqp3).

Timing: process CPU time (:func:`time.process_time`, every thread of the process; BLAS is
pinned to one thread by the command) of the factorization call alone, with the garbage
collector off during the call (as :mod:`timeit` does); the wall time is kept beside it. A
trial times one call on the freshly built ``H`` of that trial, as one EKF update would; at
N <= 10, where a factorization takes microseconds, such a cold call takes about twice as long
as the same call repeated on the same ``H`` (its data then in cache). The
dissertation averages 120 trials per N (Section 5.6); here each (N, method) cell runs up to
``trials`` trials (fresh random poses each, the same ``H`` for every method of a trial) and
stops early once it has spent ``cell_budget`` CPU seconds (always at least one trial), so
that the slow large-N cells run once or a few times. Reported per cell: mean and median CPU
seconds, median wall seconds, mean and median Frobenius norm of ``H^T H - R^T R`` (columns
permuted alike; Table 5.3), the ranks found, the number of trials. The fit
``log t = a log N + b`` (natural logarithms, Eq. 5.57) of the mean CPU time over N >= 20 gives
the estimates printed for the cells above a method's largest N (``not run (est. X s)``).

References
----------
Dissertation (shared/seed), Chapter 5, Section 5.6, Tables 5.2-5.3, Figures 5.1-5.3,
Eqs. (5.6), (5.13), (5.57).
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.linalg as sla
import scipy.sparse as sp

from activesense.cl import (
    PairBlocks,
    all_pairs,
    householder_qr,
    jacobian,
    jacobian_blocks,
    modified_householder_qr,
    modified_householder_qr_blocks,
)

METHODS = ("modified", "modified-generic", "standard", "suitesparse", "lapack")
#: team sizes of Tables 5.2-5.3 (all of them, N = 3 .. 1000)
DEFAULT_NS: tuple[int, ...] = (3, 4, 5, 6, 7, 8, 9, 10, 20, 30, 40, 50)
DEFAULT_NS += (100, 200, 300, 400, 500, 600, 700, 800, 900, 1000)
#: largest N each method runs by default (above it: ``not run``, with the fit's estimate)
DEFAULT_MAX_N = {
    "modified": 1000,
    "modified-generic": 500,
    "standard": 100,
    "suitesparse": 200,
    "lapack": 100,
}
#: trials per N of the dissertation (Section 5.6), the default cap of every cell
DEFAULT_TRIALS = 120
#: CPU seconds after which a cell stops adding trials (default)
DEFAULT_CELL_BUDGET = 15.0
#: how the runtimes are measured (written into the results)
TIMER = (
    "process CPU time (time.process_time) of the factorization call, gc off during the call; "
    "BLAS pinned to the command's --threads"
)

#: Tables 5.2-5.3 of the dissertation: N -> (SS-QR s, MH-QR s, SS-QR frob, MH-QR frob); NaN
#: where the dissertation has N/A (SuiteSparseQR ran out of memory above N = 500)
_NA = float("nan")
DISSERTATION_TABLES: dict[int, tuple[float, float, float, float]] = {
    3: (3.4478e-05, 2.2894e-06, 8.1188e-14, 6.2962e-14),
    4: (3.6947e-05, 6.0830e-06, 3.1230e-13, 2.3758e-13),
    5: (4.8356e-05, 1.2463e-05, 8.7691e-13, 3.9107e-13),
    6: (6.1540e-05, 2.1875e-05, 7.8818e-13, 5.4605e-13),
    7: (7.8234e-05, 3.5728e-05, 1.3542e-12, 7.4759e-13),
    8: (9.8992e-05, 5.5599e-05, 1.7164e-12, 1.0002e-12),
    9: (1.2526e-04, 8.1345e-05, 3.3196e-12, 1.6660e-12),
    10: (1.5649e-04, 1.1524e-04, 6.1658e-12, 3.2150e-12),
    20: (1.2550e-03, 1.1416e-03, 3.1072e-11, 1.1443e-11),
    30: (4.2463e-03, 3.8503e-03, 2.0070e-10, 5.6430e-11),
    40: (1.0732e-02, 9.5553e-03, 4.9004e-10, 1.3051e-10),
    50: (2.1999e-02, 1.8594e-02, 1.1505e-09, 2.4006e-10),
    100: (2.1057e-01, 1.5690e-01, 1.9087e-08, 2.6235e-09),
    200: (2.4867e00, 1.3535e00, 6.1207e-07, 4.7511e-08),
    300: (1.0515e01, 5.7690e00, 1.0625e-06, 4.2499e-08),
    400: (3.4640e01, 1.6350e01, 9.3274e-06, 3.0049e-07),
    500: (6.2230e03, 3.4965e01, 1.2407e-05, 3.7327e-07),
    600: (_NA, 6.4883e01, _NA, 1.4607e-06),
    700: (_NA, 1.0704e02, _NA, 2.4464e-06),
    800: (_NA, 1.6659e02, _NA, 1.0321e-06),
    900: (_NA, 2.4353e02, _NA, 4.2254e-06),
    1000: (_NA, 3.4350e02, _NA, 5.1291e-06),
}
#: Eq. (5.57): ``log t = slope log N + intercept`` of the dissertation (natural logarithms)
DISSERTATION_FITS = {
    "suitesparse": {"slope": 3.854, "intercept": -18.529},
    "modified": {"slope": 3.240, "intercept": -16.607},
}


def suitesparse_available() -> bool:
    """Whether the optional ``sparseqr`` package (SuiteSparseQR) can be imported."""
    try:
        import sparseqr  # noqa: F401
    except (ImportError, OSError):
        return False
    return True


def random_poses(N: int, rng: np.random.Generator) -> npt.NDArray[np.float64]:
    """Random poses of Section 5.6: ``(N, 3)``, positions uniform in a square of side
    ``10 sqrt(N)`` m, headings uniform in ``[-pi, pi)``."""
    N = int(N)
    if N < 2:
        raise ValueError(f"N must be >= 2, got {N}")
    side = 10.0 * np.sqrt(N)
    return np.c_[rng.uniform(0.0, side, (N, 2)), rng.uniform(-np.pi, np.pi, N)]


def random_jacobian(N: int, rng: np.random.Generator) -> sp.csr_matrix:
    """The all-pairs CL Jacobian of Eq. (5.6) at random poses (:func:`random_poses`).

    Returns
    -------
    scipy.sparse.csr_matrix, shape (2N(N-1), 3N)
    """
    return jacobian(random_poses(N, rng), all_pairs(N))


def random_problem(N: int, rng: np.random.Generator) -> tuple[sp.csr_matrix, PairBlocks]:
    """One trial's ``H`` of Eq. (5.6), at random poses, in both forms.

    Returns
    -------
    H : scipy.sparse.csr_matrix, shape (2N(N-1), 3N)
        For the generic methods.
    Hb : PairBlocks
        The same matrix as its 2 x 3 blocks, for the block kernel (``Hb.tocsr()`` equals
        ``H``).
    """
    poses = random_poses(N, rng)
    pairs = all_pairs(N)
    return jacobian(poses, pairs), jacobian_blocks(poses, pairs)


@dataclass(frozen=True)
class Factorization:
    """One timed factorization ``H[:, perm] = Q R``.

    Attributes
    ----------
    R : (rank, n) ndarray
        Upper trapezoidal factor, columns in pivot order.
    perm : (n,) ndarray of int
        Column order.
    rank : int
        Numerical rank found.
    cpu_s : float
        Process CPU seconds of the call.
    wall_s : float
        Wall seconds of the call.
    """

    R: npt.NDArray[np.float64]
    perm: npt.NDArray[np.intp]
    rank: int
    cpu_s: float
    wall_s: float


def _timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    """``fn()``, its process CPU and wall seconds, the garbage collector off meanwhile."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        c, w = time.process_time(), time.perf_counter()
        out = fn()
        w, c = time.perf_counter() - w, time.process_time() - c
    finally:
        if enabled:
            gc.enable()
    return out, c, w


def factor(method: str, H: sp.csr_matrix | None, Hb: PairBlocks | None = None) -> Factorization:
    """Factor the CL Jacobian by ``method`` (one of :data:`METHODS`), timing the call only.

    Parameters
    ----------
    method : str
        ``modified`` needs ``Hb``; every other method needs ``H``.
    H : scipy.sparse.csr_matrix or None
        The matrix, shape (m, n).
    Hb : PairBlocks, optional
        The same matrix as its 2 x 3 blocks.

    Returns
    -------
    Factorization
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "modified":
        if Hb is None:
            raise ValueError("method 'modified' factors the 2 x 3 blocks: pass Hb (PairBlocks)")
        (R, perm, rank), c, w = _timed(lambda: modified_householder_qr_blocks(Hb))
        return Factorization(R, perm, int(rank), c, w)
    if H is None:
        raise ValueError(f"method {method!r} factors a scipy.sparse H: pass H")
    if method == "modified-generic":
        (R, perm, rank), c, w = _timed(lambda: modified_householder_qr(H))
        return Factorization(R, perm, int(rank), c, w)
    if method == "standard":
        (R, perm, rank), c, w = _timed(lambda: householder_qr(H))
        return Factorization(R, perm, int(rank), c, w)
    if method == "suitesparse":
        import sparseqr

        Hc = H.tocoo()
        B = np.zeros((H.shape[0], 1))
        # SPQR's default rank tolerance (tolerance=-2)
        (_, Rs, E, rank), c, w = _timed(lambda: sparseqr.rz(Hc, B, tolerance=-2.0))
        perm = np.arange(H.shape[1]) if E is None else np.asarray(E)
        return Factorization(Rs.toarray()[:rank], perm, int(rank), c, w)
    # lapack
    Hd = H.toarray()
    (R, perm), c, w = _timed(lambda: sla.qr(Hd, mode="r", pivoting=True))
    d = np.abs(np.diag(R))
    rank = int(np.count_nonzero(d > max(Hd.shape) * np.finfo(float).eps * d[0]))
    return Factorization(R[:rank], perm, rank, c, w)


def gram_error(
    HtH: npt.NDArray[np.float64], R: npt.NDArray[np.float64], perm: npt.NDArray[np.intp]
) -> float:
    """Frobenius norm of ``(H^T H)[perm][:, perm] - R^T R`` (Table 5.3).

    Parameters
    ----------
    HtH : (n, n) ndarray
        ``H^T H`` in ``H``'s column order (dense).
    R : (rank, n) ndarray
        Columns in the order ``perm``.
    perm : (n,) ndarray of int
    """
    return float(np.linalg.norm(HtH[np.ix_(perm, perm)] - R.T @ R))


@dataclass(frozen=True)
class Row:
    """One (N, method) cell of Tables 5.2-5.3.

    Attributes
    ----------
    N : int
        Team size.
    method : str
        One of :data:`METHODS`.
    mean_cpu_s, median_cpu_s : float
        Mean and median of the per-trial CPU seconds (Table 5.2 is the mean).
    median_wall_s : float
        Median of the per-trial wall seconds.
    frob_mean, frob_median : float
        Mean and median of ``||H^T H - R^T R||_F`` (Table 5.3 is the mean).
    ranks : tuple of int
        The distinct ranks found (``3(N-1)`` expected, Section 5.3.2).
    trials : int
        Trials run.
    """

    N: int
    method: str
    mean_cpu_s: float
    median_cpu_s: float
    median_wall_s: float
    frob_mean: float
    frob_median: float
    ranks: tuple[int, ...]
    trials: int


@dataclass(frozen=True)
class NotRun:
    """A cell above a method's largest N: the runtime the fit predicts, not a measurement.

    Attributes
    ----------
    N : int
    method : str
    estimate_s : float or None
        ``exp(a log N + b)`` of this run's fit for the method (None without a fit).
    """

    N: int
    method: str
    estimate_s: float | None

    @property
    def text(self) -> str:
        """``not run (est. X s)``, the table's entry."""
        if self.estimate_s is None:
            return "not run (no fit)"
        return f"not run (est. {self.estimate_s:.3g} s)"


@dataclass(frozen=True)
class CLQRConfig:
    """Settings of :func:`run_cl_qr`, validated.

    Attributes
    ----------
    ns : tuple of int
        Team sizes, each >= 2.
    methods : tuple of str
        Subset of :data:`METHODS`.
    trials : int
        Largest number of trials per (N, method), >= 1.
    cell_budget : float
        CPU seconds after which a cell adds no more trials (> 0; one trial always runs).
    max_n : dict
        Largest N per method (the others: :data:`DEFAULT_MAX_N`).
    seed : int
        Seed of the poses, >= 0.
    """

    ns: tuple[int, ...] = DEFAULT_NS
    methods: tuple[str, ...] = METHODS
    trials: int = DEFAULT_TRIALS
    cell_budget: float = DEFAULT_CELL_BUDGET
    max_n: Mapping[str, int] = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self) -> None:
        ns = tuple(int(N) for N in self.ns)
        if not ns or min(ns) < 2:
            raise ValueError(f"ns must be team sizes >= 2, got {self.ns!r}")
        methods = tuple(self.methods)
        bad = [m for m in methods if m not in METHODS]
        if bad or not methods:
            raise ValueError(f"methods must be a non-empty subset of {METHODS}, got {methods!r}")
        if isinstance(self.trials, bool) or int(self.trials) != self.trials or self.trials < 1:
            raise ValueError(f"trials must be an integer >= 1, got {self.trials!r}")
        budget = float(self.cell_budget)
        if not math.isfinite(budget) or budget <= 0.0:
            raise ValueError(f"cell_budget must be a finite number > 0, got {self.cell_budget!r}")
        unknown = [m for m in self.max_n if m not in METHODS]
        if unknown:
            raise ValueError(f"max_n keys must be in {METHODS}, got {unknown!r}")
        bad_n = {m: v for m, v in self.max_n.items() if int(v) != v or v < 1}
        if bad_n:
            raise ValueError(f"max_n values must be integers >= 1, got {bad_n!r}")
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        object.__setattr__(self, "ns", ns)
        object.__setattr__(self, "methods", methods)
        object.__setattr__(self, "trials", int(self.trials))
        object.__setattr__(self, "cell_budget", budget)
        object.__setattr__(
            self, "max_n", {**DEFAULT_MAX_N, **{k: int(v) for k, v in self.max_n.items()}}
        )


def _warm_up(methods: Iterable[str]) -> None:
    """One untimed factorization per method at N = 3 (compiled kernels, libraries loaded)."""
    H, Hb = random_problem(3, np.random.default_rng(12345))
    for m in methods:
        factor(m, H, Hb)


def fit_log_log(points: Iterable[tuple[int, float]]) -> dict[str, float] | None:
    """Least squares ``log t = slope log N + intercept`` (natural logs, Eq. 5.57), or None
    with fewer than two distinct N."""
    pts = sorted(points)
    if len({p[0] for p in pts}) < 2:
        return None
    x = np.log([p[0] for p in pts])
    y = np.log([p[1] for p in pts])
    slope, intercept = np.polyfit(x, y, 1)
    return {"slope": float(slope), "intercept": float(intercept), "points": len(pts)}


def faster_check(
    rows: Iterable[Row], fast: str = "modified", slow: str = "suitesparse"
) -> dict[str, Any]:
    """Whether ``fast`` beat ``slow`` (mean CPU s) at every N where both ran (Section 5.6:
    MH-QR faster than SS-QR at every N of Table 5.2).

    Returns
    -------
    dict
        ``holds`` (bool, or None when no N has both), ``by``, ``per_N`` (list of ``{N,
        slow_s, fast_s, ratio}``, ratio = slow / fast on the mean CPU seconds, with the median
        ratio beside it), ``slower_at`` (the N where it does not hold).
    """
    by = {(r.N, r.method): r for r in rows}
    per = []
    for N in sorted({N for N, m in by if m == fast and (N, slow) in by}):
        f, s = by[(N, fast)], by[(N, slow)]
        per.append(
            {
                "N": N,
                f"{slow}_mean_cpu_s": s.mean_cpu_s,
                f"{fast}_mean_cpu_s": f.mean_cpu_s,
                "ratio_mean": s.mean_cpu_s / f.mean_cpu_s,
                "ratio_median": s.median_cpu_s / f.median_cpu_s,
            }
        )
    slower = [p["N"] for p in per if not p["ratio_mean"] > 1.0]
    return {
        "fast": fast,
        "slow": slow,
        "by": "mean process CPU seconds per trial",
        "holds": (not slower) if per else None,
        "slower_at": slower,
        "per_N": per,
    }


def run_cl_qr(
    config: CLQRConfig | None = None,
    report: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Tables 5.2-5.3 on this machine.

    Parameters
    ----------
    config : CLQRConfig, optional
        The team sizes, methods, trials, cell budget, largest N per method and seed (defaults:
        every N of Tables 5.2-5.3, every method, 120 trials, 15 CPU s per cell).
    report : callable, optional
        Called with one line of progress per finished cell.

    Returns
    -------
    dict
        ``rows`` (list of :class:`Row`), ``not_run`` (list of :class:`NotRun`, the cells above
        a method's largest N), ``fits`` (method -> {"slope", "intercept", "points"} of
        log t vs log N over N >= 20, mean CPU s), ``skipped`` (method -> reason),
        ``modified_faster_than_suitesparse`` (:func:`faster_check`), ``timer``, ``config``,
        ``total_wall_s`` and ``total_cpu_s`` (the whole run, warm-up and error norms included).
    """
    cfg = config or CLQRConfig()
    say = report or (lambda s: None)
    methods = list(cfg.methods)
    skipped = {}
    if "suitesparse" in methods and not suitesparse_available():
        methods.remove("suitesparse")
        skipped["suitesparse"] = (
            "sparseqr not importable (pip install '.[suitesparse]' with libsuitesparse-dev)"
        )
    wall0, cpu0 = time.perf_counter(), time.process_time()
    _warm_up(methods)
    rng = np.random.default_rng(cfg.seed)
    rows: list[Row] = []
    t0 = time.perf_counter()
    for N in cfg.ns:
        active = [m for m in methods if N <= cfg.max_n[m]]
        cpu: dict[str, list[float]] = {m: [] for m in active}
        wall: dict[str, list[float]] = {m: [] for m in active}
        errs: dict[str, list[float]] = {m: [] for m in active}
        ranks: dict[str, set[int]] = {m: set() for m in active}
        for _ in range(cfg.trials):
            todo = [m for m in active if sum(cpu[m]) < cfg.cell_budget]
            if not todo:
                break
            H, Hb = random_problem(N, rng)
            HtH = (H.T @ H).toarray()
            for m in todo:
                f = factor(m, H, Hb)
                cpu[m].append(f.cpu_s)
                wall[m].append(f.wall_s)
                errs[m].append(gram_error(HtH, f.R, f.perm))
                ranks[m].add(f.rank)
            del H, Hb, HtH
        for m in active:
            row = Row(
                N,
                m,
                float(np.mean(cpu[m])),
                float(np.median(cpu[m])),
                float(np.median(wall[m])),
                float(np.mean(errs[m])),
                float(np.median(errs[m])),
                tuple(sorted(ranks[m])),
                len(cpu[m]),
            )
            rows.append(row)
            say(
                f"cl-qr: N={N:<4} {m:<16} {row.trials:>3} trials  mean {row.mean_cpu_s:.3e} s"
                f"  median {row.median_cpu_s:.3e} s CPU  frob {row.frob_mean:.2e}"
                f"  ({time.perf_counter() - t0:.0f} s elapsed)"
            )
    fits = {}
    for m in methods:
        fit = fit_log_log((r.N, r.mean_cpu_s) for r in rows if r.method == m and r.N >= 20)
        if fit is not None:
            fits[m] = fit
    not_run = []
    for m in methods:
        for N in cfg.ns:
            if N > cfg.max_n[m]:
                fm = fits.get(m)
                est = None if fm is None else math.exp(fm["slope"] * math.log(N) + fm["intercept"])
                not_run.append(NotRun(N, m, est))
    return {
        "rows": rows,
        "not_run": not_run,
        "fits": fits,
        "skipped": skipped,
        "modified_faster_than_suitesparse": faster_check(rows),
        "timer": TIMER,
        "config": {**asdict(cfg), "max_n": dict(cfg.max_n)},
        "total_wall_s": time.perf_counter() - wall0,
        "total_cpu_s": time.process_time() - cpu0,
    }


def sparsity_patterns(
    N: int = 11, seed: int = 0
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """The non-zero patterns of ``H`` and ``H^T H`` of Figure 5.1 (all pairs, random poses).

    Parameters
    ----------
    N : int
        Team size (11 in Figure 5.1).
    seed : int
        Seed of the poses (:func:`random_poses`).

    Returns
    -------
    H_nz : (2N(N-1), 3N) ndarray of bool
        ``H != 0``, rows in the order of Eq. (5.6).
    HtH_nz : (3N, 3N) ndarray of bool
        ``H^T H != 0``.

    References
    ----------
    Dissertation, Chapter 5, Eq. (5.6), Figure 5.1.
    """
    H = random_jacobian(N, np.random.default_rng(seed))
    Hd = H.toarray()
    return Hd != 0.0, (Hd.T @ Hd) != 0.0
