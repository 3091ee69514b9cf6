"""How the numerical packages pick and compile their backends.

Every algorithm with a compiled kernel (numba) has one public function taking
``backend: Literal["numba", "numpy"] = "numba"``: ``"numba"`` runs the kernel, ``"numpy"`` the
numpy reference the tests hold the kernel to. Those functions are
:func:`activesense.tracking.optimal_single` (and ``single.solve_single``),
:func:`activesense.tracking.gsr`, :func:`activesense.formation.ram` /
:func:`~activesense.formation.ram_solve`, :func:`activesense.cl.cl_update`,
:func:`activesense.cl.modified_householder_qr_blocks` (``_info``) and
:func:`activesense.cl.motion.propagate_robot_ticks`. Where a kernel does not cover an input
(obstacles in tracking; inputs RAM's kernel refuses as borderline), the numpy path runs and
the result says so (documented per function).

:func:`ensure_compiled` compiles (or loads from numba's on-disk cache) every kernel once, so
that a launcher can show the compilation before it spawns processes that would otherwise each
compile the same kernels at the same time. This module imports numba only inside it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Literal

Backend = Literal["numba", "numpy"]
#: the accepted values of every ``backend`` argument
BACKENDS: tuple[str, ...] = ("numba", "numpy")


def check_backend(backend: object) -> Backend:
    """``backend`` if it is one of :data:`BACKENDS`, else ValueError naming it.

    Parameters
    ----------
    backend : str

    Returns
    -------
    str
    """
    if backend == "numba":
        return "numba"
    if backend == "numpy":
        return "numpy"
    raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")


def _tracking_kernels() -> list[Any]:
    from activesense.tracking import _kernel

    return [_kernel.single, _kernel.gsr_ring]


def _tracking() -> None:
    import numpy as np

    from activesense.estimation.measurement import Sensor
    from activesense.tracking import gsr, optimal_single

    s = Sensor(sigma_d=0.3, sigma_theta=0.05)
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    optimal_single(P, np.array([5.0, 1.0]), 1.2, 2.0, s)
    gsr(P, np.array([[5.0, 1.0], [-4.0, 3.0]]), 1.2, 2.0, [s, s])


def _formation_kernels() -> list[Any]:
    from activesense.formation import _kernel

    return [_kernel.ram_core]


def _formation() -> None:
    import numpy as np

    from activesense.formation import ram

    ram(np.diag([1.0, 2.0, 0.1]) + 0.1, np.array([2.0, 1.0]), 0.5, 0.05)


def _cl() -> None:
    import numpy as np

    from activesense.cl import _kernel
    from activesense.cl.motion import propagate_robot_ticks

    _kernel.warm_up()  # every kernel on tiny inputs, with the types cl_update passes
    one = np.array([0.1])
    propagate_robot_ticks(np.zeros(3), np.eye(3), np.eye(3), one, one, one, np.eye(2) * 0.01)


def _cl_kernels() -> list[Any]:
    from activesense.cl import _kernel

    return [
        _kernel.row_dot,
        _kernel.fused_step,
        _kernel.matvec,
        _kernel.col_norms_sq,
        _kernel.fused_step_rel,
        _kernel.mhqr,
        _kernel.cl_whiten,
        _kernel.propagate_ticks,
    ]


#: name -> (its entry-point dispatchers, a run of each on a small input of the types the
#: package passes them)
_KERNELS: tuple[tuple[str, Callable[[], list[Any]], Callable[[], None]], ...] = (
    ("tracking", _tracking_kernels, _tracking),
    ("formation", _formation_kernels, _formation),
    ("cl", _cl_kernels, _cl),
)


def ensure_compiled(
    progress: Callable[[str, int, int], None] | None = None,
) -> list[tuple[str, float, bool]]:
    """Compile, or load from numba's cache, every numba kernel of the package, once.

    Parameters
    ----------
    progress : callable(name, i, n), optional
        Called before each kernel module is compiled: its name, its index i (0-based) and the
        number n of them.

    Returns
    -------
    list of (name, seconds, cold)
        Per kernel module: "tracking", "formation", "cl"; the wall time it took; and whether
        anything was compiled (``cold``: the cache held no valid entry) rather than loaded.
    """
    out = []
    n = len(_KERNELS)
    for i, (name, kernels, run) in enumerate(_KERNELS):
        if progress is not None:
            progress(name, i, n)
        t = time.perf_counter()
        dispatchers = kernels()  # numba's import and the module's own set-up count too
        misses = [sum(d.stats.cache_misses.values()) for d in dispatchers]
        run()
        dt = time.perf_counter() - t
        cold = any(
            sum(d.stats.cache_misses.values()) > m for d, m in zip(dispatchers, misses, strict=True)
        )
        out.append((name, dt, cold))
    return out


def kernel_dispatchers() -> dict[str, list[Any]]:
    """The entry-point dispatchers :func:`ensure_compiled` compiles, by kernel module."""
    return {name: kernels() for name, kernels, _ in _KERNELS}
