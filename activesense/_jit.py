"""The numba side shared by the package's kernels: compile options and a cache key that follows
the kernels' dependencies.

numba's on-disk cache (``cache=True``) keys a compiled function on its own source file (time
stamp and size) and bytecode only. A kernel that calls a function of another module, or reads
a module-level array of another module (frozen into the machine code as a constant), would be
loaded stale from the cache after that other module changed: a regenerated
``formation/_coeffs.py``, an edited :mod:`activesense._poly` or
``estimation/bernstein.py``. :func:`kernel` therefore compiles with the SHA-256 of those
dependencies' sources in the function's qualified name, which numba puts in the names of the
cache files: changed dependencies give new cache files (the kernel recompiles once), unchanged
ones the same files (loaded as before). The kernel's own file needs no tag (numba's stamp).

Dependency note: the dependency rule of docs/architecture.md lets the numerical packages import
numpy, scipy, the standard library and, for their compiled kernels only, numba (pure
computation, no I/O but its cache). Modules importing this one are imported on first use, never
by ``import activesense.<pkg>``.
"""

from __future__ import annotations

import hashlib
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

from numba import njit

#: compile options of every kernel of the package
JIT_OPTIONS: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy"}


def source_tag(*modules: types.ModuleType) -> str:
    """The first 12 hex digits of the SHA-256 of the modules' source files (and this one's).

    Parameters
    ----------
    *modules : module
        Modules whose code or module-level constants a kernel compiles in.

    Returns
    -------
    str
    """
    h = hashlib.sha256()
    for path in (Path(__file__), *(Path(m.__file__) for m in modules if m.__file__)):
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


def kernel(*deps: types.ModuleType) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit(**JIT_OPTIONS)`` whose cache follows the sources of ``deps`` too.

    The function is copied (the original, e.g. the numpy path's generated function, stays as
    it is) with ``__qualname__`` suffixed by :func:`source_tag` of ``deps``; numba names the
    cache files after the qualified name (``<module>.<qualname>-<line>.pyXY.nbi``).

    Parameters
    ----------
    *deps : module
        The modules the kernel depends on besides its own file.

    Returns
    -------
    callable
        A decorator: function -> numba dispatcher.
    """
    tag = source_tag(*deps)

    def decorate(fn: Callable[..., Any]) -> Any:
        if not isinstance(fn, types.FunctionType):
            raise TypeError(f"kernel() decorates a Python function, got {fn!r}")
        copy = types.FunctionType(
            fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__
        )
        copy.__doc__ = fn.__doc__
        copy.__module__ = fn.__module__
        copy.__qualname__ = f"{fn.__qualname__}_{tag}"
        return njit(**JIT_OPTIONS)(copy)

    return decorate
