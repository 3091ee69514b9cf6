"""Every public function of the numerical packages and the roles is annotated (the package
ships py.typed): each parameter and the return. mypy's disallow_untyped_defs on these packages
([tool.mypy] in pyproject.toml) holds the same rule for a checker; this holds it for anyone
running the tests."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from collections.abc import Callable, Iterator
from typing import Any

import pytest

PACKAGES = (
    "activesense.tracking",
    "activesense.formation",
    "activesense.cl",
    "activesense.estimation",
    "activesense.roles",
)


def _public_modules(package: str) -> Iterator[str]:
    """The package and its public modules (no part starting with an underscore)."""
    pkg = importlib.import_module(package)
    yield package
    for info in pkgutil.iter_modules(pkg.__path__, package + "."):
        if not info.name.rsplit(".", 1)[-1].startswith("_"):
            yield info.name


def _python_function(obj: Any) -> Callable[..., Any] | None:
    """The Python function behind ``obj``: itself, or a numba dispatcher's ``py_func``."""
    if inspect.isfunction(obj):
        return obj
    py_func = getattr(obj, "py_func", None)  # numba's CPUDispatcher: check what it compiles
    return py_func if inspect.isfunction(py_func) else None


def _functions() -> Iterator[tuple[str, Callable[..., Any]]]:
    """(dotted name, function) of every public function defined in those modules, module
    level and methods of their public classes (re-exports of another module left out)."""
    for modname in sorted({m for p in PACKAGES for m in _public_modules(p)}):
        module = importlib.import_module(modname)
        for name, obj in vars(module).items():
            if name.startswith("_"):
                continue
            fn = _python_function(obj)
            if fn is not None and fn.__module__ == modname:
                yield f"{modname}.{name}", fn
            elif inspect.isclass(obj) and obj.__module__ == modname:
                for attr, member in vars(obj).items():
                    if attr.startswith("_"):
                        continue
                    if isinstance(member, (staticmethod, classmethod)):
                        member = member.__func__
                    fn = _python_function(member)
                    # a dataclass's generated methods carry no annotations of their own
                    if fn is not None and fn.__module__ == modname:
                        yield f"{modname}.{name}.{attr}", fn


FUNCTIONS = dict(_functions())


def _missing(fn: Callable[..., Any]) -> list[str]:
    fn = inspect.unwrap(fn)  # functools.lru_cache and wraps keep the original here
    hints = fn.__annotations__  # strings under `from __future__ import annotations`: enough
    params = list(inspect.signature(fn).parameters.values())
    if params and params[0].name in ("self", "cls"):
        params = params[1:]
    missing = [p.name for p in params if p.name not in hints]
    if "return" not in hints:
        missing.append("return")
    return missing


def test_there_are_functions_to_check() -> None:
    assert len(FUNCTIONS) > 50, sorted(FUNCTIONS)
    assert "activesense.tracking.multi.gsr" in FUNCTIONS
    assert "activesense.roles.fusion.step" in FUNCTIONS


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_public_function_is_annotated(name: str) -> None:
    missing = _missing(FUNCTIONS[name])
    assert not missing, f"{name}: no annotation for {', '.join(missing)}"
