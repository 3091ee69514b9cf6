"""``activesense experiment cl-qr``: Tables 5.2-5.3 and Figures 5.2-5.3 on this machine."""

from __future__ import annotations

import argparse
import sys

from activesense.launch_scripts.common import (
    add_output_arguments,
    dumps_json,
    out_dir,
    pin_blas_threads,
    print_table,
    progress,
    pyplot,
    write_csv,
    write_json,
)
from activesense.launch_scripts.validate import names_type

#: the methods of activesense.experiments.cl_qr.METHODS, named here so that parsing the
#: command line does not load numpy before --threads is applied (set_blas_threads)
METHODS = ("modified", "standard", "suitesparse", "lapack")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--ns", default=None, help="comma-separated team sizes (default: 3..10, 20..50, 100..1000)"
    )
    parser.add_argument("--max-n", type=int, default=1000, help="drop team sizes above this")
    parser.add_argument(
        "--methods",
        type=names_type(METHODS),
        default=",".join(METHODS),
        help=f"comma-separated subset of {','.join(METHODS)}",
    )
    parser.add_argument("--trials", type=int, default=5, help="trials per N (fewer for N >= 100)")
    parser.add_argument(
        "--max-standard", type=int, default=None, help="largest N of the Standard QR"
    )
    parser.add_argument(
        "--max-suitesparse", type=int, default=None, help="largest N of SuiteSparseQR"
    )
    parser.add_argument("--max-lapack", type=int, default=None, help="largest N of dense LAPACK")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="BLAS threads for every method (default 1: fair and less noisy on a shared machine)",
    )
    add_output_arguments(parser, "results/cl-qr")


def set_blas_threads(n: int) -> None:
    """Limit BLAS threads (OpenBLAS/OpenMP), effective only before numpy loads its BLAS."""
    if not pin_blas_threads(n, force=True):
        print("cl-qr: numpy already loaded, --threads has no effect", file=sys.stderr)


# Tables 5.2-5.3 of the dissertation (SS-QR, MH-QR), for the side-by-side columns.
DISSERTATION = {
    3: (3.4478e-05, 2.2894e-06, 8.1188e-14, 6.2962e-14),
    4: (3.6947e-05, 6.0830e-06, 3.1230e-13, 2.3758e-13),
    5: (4.8356e-05, 1.2463e-05, 8.7691e-13, 3.9107e-13),
    6: (6.1540e-05, 2.1875e-05, 7.8818e-13, 5.4605e-13),
    7: (7.8234e-05, 3.5728e-05, 1.3542e-12, 7.4759e-13),
    8: (9.8992e-05, 5.5599e-05, 1.7164e-12, 1.0002e-12),
    9: (1.2526e-04, 8.1345e-05, 3.3196e-12, 1.6660e-12),
    10: (1.5649e-04, 1.1524e-04, 6.1658e-12, 3.2150e-12),
    20: (1.2550e-03, 1.1416e-03, 3.1072e-11, 1.1443e-11),
    30: (4.2463e-03, 3.8503e-03, 2.0070e-10, 5.6430e-11),
    40: (1.0732e-02, 9.5553e-03, 4.9004e-10, 1.3051e-10),
    50: (2.1999e-02, 1.8594e-02, 1.1505e-09, 2.4006e-10),
    100: (2.1057e-01, 1.5690e-01, 1.9087e-08, 2.6235e-09),
    200: (2.4867e00, 1.3535e00, 6.1207e-07, 4.7511e-08),
    300: (1.0515e01, 5.7690e00, 1.0625e-06, 4.2499e-08),
    500: (6.2230e03, 3.4965e01, 1.2407e-05, 3.7327e-07),
    1000: (float("nan"), 3.4350e02, float("nan"), 5.1291e-06),
}


def main(args: argparse.Namespace) -> int:
    set_blas_threads(args.threads)
    from activesense.experiments.cl_qr import DEFAULT_NS, run_cl_qr

    ns = [int(v) for v in args.ns.split(",")] if args.ns else list(DEFAULT_NS)
    ns = [N for N in ns if N <= args.max_n]
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    max_n = {
        k: v
        for k, v in (
            ("standard", args.max_standard),
            ("suitesparse", args.max_suitesparse),
            ("lapack", args.max_lapack),
        )
        if v is not None
    }
    res = run_cl_qr(
        ns,
        methods,
        args.trials,
        max_n,
        args.seed,
        progress=lambda it, total, desc: progress(it, total=total, desc=desc, quiet=args.quiet),
    )
    for m, why in res["skipped"].items():
        print(f"cl-qr: skipping {m}: {why}", file=sys.stderr)
    out = out_dir(args.out)
    rows = res["rows"]
    write_csv(
        out / "cl_qr.csv",
        ["N", "method", "median_s", "frob_HtH_minus_RtR", "rank", "trials"],
        [[r.N, r.method, r.median_s, r.frob, r.rank, r.trials] for r in rows],
    )
    # Side-by-side table: one row per N, runtime and error per method, then the dissertation.
    present = [m for m in methods if any(r.method == m for r in rows)]
    by = {(r.N, r.method): r for r in rows}
    header = ["N"] + [f"t_{m}" for m in present] + [f"frob_{m}" for m in present]
    header += ["diss_t_SS", "diss_t_MH", "diss_frob_SS", "diss_frob_MH"]
    table = []
    for N in sorted({r.N for r in rows}):
        row = [N]
        row += [by[(N, m)].median_s if (N, m) in by else "" for m in present]
        row += [by[(N, m)].frob if (N, m) in by else "" for m in present]
        row += list(DISSERTATION.get(N, ("",) * 4))
        table.append(row)
    write_csv(out / "cl_qr_tables.csv", header, table)
    summary = {
        "rows": [r.__dict__ for r in rows],
        "fits_log_t_vs_log_N_for_N_ge_20": res["fits"],
        "dissertation_fits": {"suitesparse": 3.854, "modified": 3.240},
        "skipped": res["skipped"],
    }
    write_json(out / "cl_qr.json", summary)
    _plot(out, rows, present, res["fits"])
    if args.json:
        print(dumps_json(summary))
    else:
        print_table(header, table)
        for m, f in res["fits"].items():
            print(f"fit {m}: log t = {f['slope']:.3f} log N + {f['intercept']:.3f} (N >= 20)")
        print(
            f"wrote {out}/cl_qr.csv, cl_qr_tables.csv, cl_qr.json, "
            "cl_qr_runtime.png, cl_qr_error.png"
        )
    return 0


def _plot(out, rows, methods, fits):
    import numpy as np

    plt = pyplot()
    for key, fname, ylabel in (
        ("median_s", "cl_qr_runtime.png", "median runtime (s)"),
        ("frob", "cl_qr_error.png", "||H^T H - R^T R||_F"),
    ):
        fig, ax = plt.subplots(figsize=(7, 5))
        for m in methods:
            pts = sorted((r.N, getattr(r, key)) for r in rows if r.method == m)
            lab = m
            if key == "median_s" and m in fits:
                lab += f" (slope {fits[m]['slope']:.2f})"
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label=lab)
        ns = sorted(DISSERTATION)
        col = 1 if key == "median_s" else 3
        ax.loglog(ns, [DISSERTATION[n][col] for n in ns], "k--", lw=0.8, label="dissertation MH-QR")
        ax.loglog(
            ns, [DISSERTATION[n][col - 1] for n in ns], "k:", lw=0.8, label="dissertation SS-QR"
        )
        ax.set_xlabel("N (robots)")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)
    del np
