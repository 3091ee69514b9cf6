"""Readers of recorded data sets (file I/O lives here, never in the numerical packages)."""

from activesense.datasets.mrclam import AlignedRun, MrclamData, align, load_mrclam

__all__ = ["AlignedRun", "MrclamData", "align", "load_mrclam"]
