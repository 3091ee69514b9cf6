"""The ``activesense`` command and the sessions' Python API (installed as
``activesense.launch_scripts``).

    from activesense.launch_scripts import SessionOptions, run_session
    summary = run_session("default", SessionOptions(steps=20, inprocess=True))

Loaded on first use (the launcher imports zenoh and the runtime; ``activesense --help`` does
not need them).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .launcher import SessionOptions, Summary, run_session

__all__ = ["SessionOptions", "Summary", "run_session"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from . import launcher

        return getattr(launcher, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
