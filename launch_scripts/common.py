"""Shared pieces of the commands: output folders, CSV/JSON writers, progress, figures."""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")

#: the environment variables that set the BLAS libraries' thread counts (OpenBLAS, OpenMP, MKL)
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def pin_blas_threads(n: int = 1, *, force: bool = False) -> bool:
    """Set the BLAS thread count of this process and of the children it spawns.

    The problems here are small (2x2 to a few hundred square) and every session runs several
    processes on few cores: threaded BLAS only adds contention (OpenBLAS's spinning workers
    made a 180x180 solve 8x slower, small solves 7-50x slower on the 2-core machine under
    load). Effective only before numpy first loads its BLAS.

    Parameters
    ----------
    n : int
        Threads, >= 1.
    force : bool
        Replace a count the user set in the environment (a benchmark's ``--threads``); without
        it, a count already set is kept (the user's choice wins).

    Returns
    -------
    bool
        Whether it can take effect: False if numpy was already imported.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"BLAS threads {n!r}: expected an integer >= 1")
    for var in BLAS_THREAD_VARS:
        if force:
            os.environ[var] = str(n)
        else:
            os.environ.setdefault(var, str(n))
    return "numpy" not in sys.modules


def add_output_arguments(parser: argparse.ArgumentParser, default_out: str) -> None:
    """The flags every experiment and benchmark shares: --out, --quiet, --json."""
    parser.add_argument("--out", default=default_out, help=f"output folder (default {default_out})")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")


def out_dir(path: str | Path) -> Path:
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for row in rows:
            w.writerow(row)
    return path


def _jsonable(obj: Any) -> Any:
    try:
        import numpy as np
    except ImportError:  # pragma: no cover
        np = None  # type: ignore[assignment]  # numpy is optional here
    if np is not None:
        if isinstance(obj, np.ndarray):
            return obj.tolist()
        if isinstance(obj, np.generic):
            return obj.item()
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: Path, data: Any) -> Path:
    with open(path, "w") as f:
        json.dump(_jsonable(data), f, indent=2, sort_keys=False)
        f.write("\n")
    return path


def dumps_json(data: Any) -> str:
    return json.dumps(_jsonable(data), indent=2)


def progress(
    items: Iterable[T], total: int | None = None, desc: str = "", quiet: bool = False
) -> Iterator[T]:
    """A progress bar on stderr (only when stderr is a terminal or ``quiet`` is false).

    Draws ``desc [#####.....] i/total  elapsed  eta``; redraws at most 10 times a second. The
    ETA's clock starts when the first item is done, so that a start-up (a session's processes
    starting, a first compile) does not count as the pace of every item: the ETA is the mean
    time of items 2..i times the items left (``?`` until the second item is done).
    """
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    if quiet:
        yield from items
        return
    stream = sys.stderr
    start = time.monotonic()
    first: float | None = None  # when the first item was done
    last = 0.0
    width = 30
    i = 0

    def draw(final: bool = False) -> None:
        now = time.monotonic()
        elapsed = now - start
        if total:
            frac = min(1.0, i / total)
            bar = "#" * int(frac * width) + "." * (width - int(frac * width))
            if i >= total:
                eta = f"{0.0:6.1f}s"
            elif i >= 2 and first is not None:  # first is set once an item is done
                eta = f"{(now - first) / (i - 1) * (total - i):6.1f}s"
            else:
                eta = f"{'?':>6} "
            text = f"\r{desc} [{bar}] {i}/{total} {elapsed:6.1f}s eta {eta}"
        else:
            text = f"\r{desc} {i} {elapsed:6.1f}s"
        stream.write(text + ("\n" if final else ""))
        stream.flush()

    for item in items:
        yield item
        i += 1
        now = time.monotonic()
        if first is None:
            first = now
        if now - last > 0.1:
            last = now
            draw()
    draw(final=True)


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def print_table(header: Sequence[str], rows: Iterable[Sequence[Any]], file=None) -> None:
    """Print rows as an aligned text table."""
    file = file or sys.stdout

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    rows = [[fmt(v) for v in row] for row in rows]
    head = [str(h) for h in header]
    widths = [
        max(len(h), *(len(r[j]) for r in rows)) if rows else len(h) for j, h in enumerate(head)
    ]
    print("  ".join(h.rjust(w) for h, w in zip(head, widths, strict=True)), file=file)
    for r in rows:
        print("  ".join(v.rjust(w) for v, w in zip(r, widths, strict=True)), file=file)
