"""The compiled modules of the package (docs/cpu.md); everything else is in pyproject.toml:
- activesense.runtime._wire, the compiled path of the codec and of the mailbox;
- activesense.cl._ownblock, a robot's own CL block (Eq. 5.1) without numba's dispatch.

Both are optional: where no C compiler is found the package installs without them, every
message takes the Python path and a robot's propagation the numba loop (the same results,
slower). ``ACTIVESENSE_REQUIRE_WIRE=1`` (set by .ci/run) makes a failed build an error instead.
"""

from __future__ import annotations

import os

import numpy
from setuptools import Extension, setup


def _extension(name: str) -> Extension:
    return Extension(
        name,
        [name.replace(".", "/") + ".c"],
        include_dirs=[numpy.get_include()],
        extra_compile_args=["-O2", "-std=c11"],
        optional=not os.environ.get("ACTIVESENSE_REQUIRE_WIRE"),
    )


setup(ext_modules=[_extension("activesense.runtime._wire"), _extension("activesense.cl._ownblock")])
