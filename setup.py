"""The one compiled module of the package, activesense.runtime._wire (the compiled path of the
codec and of the mailbox, docs/cpu.md). Everything else is in pyproject.toml.

It is optional: where no C compiler is found the package installs without it and every
message takes the Python path (the same acceptance, slower). ``ACTIVESENSE_REQUIRE_WIRE=1``
(set by .ci/run) makes a failed build an error instead.
"""

from __future__ import annotations

import os

import numpy
from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "activesense.runtime._wire",
            ["activesense/runtime/_wire.c"],
            include_dirs=[numpy.get_include()],
            extra_compile_args=["-O2", "-std=c11"],
            optional=not os.environ.get("ACTIVESENSE_REQUIRE_WIRE"),
        )
    ]
)
