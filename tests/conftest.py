"""Test-wide settings: single-threaded BLAS (as the `activesense` command sets it)."""

from activesense.launch_scripts.common import pin_blas_threads

pin_blas_threads(1)
