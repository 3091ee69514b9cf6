"""Readers of recorded data sets (file I/O lives here, never in the numerical packages)."""

from activesense.datasets.mrclam import (
    AlignedRun,
    MrclamData,
    align,
    dataset_name,
    load_mrclam,
    sub_run,
)
from activesense.datasets.mrclam_noise import NoiseFit, fit_noise

__all__ = [
    "AlignedRun",
    "MrclamData",
    "NoiseFit",
    "align",
    "dataset_name",
    "fit_noise",
    "load_mrclam",
    "sub_run",
]
