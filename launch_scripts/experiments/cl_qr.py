"""``activesense experiment cl-qr``: Tables 5.2-5.3 and Figures 5.1-5.3 on this machine.

The MH-QR column is the compiled block kernel that ``cl_update`` runs
(``modified``: :func:`activesense.cl.modified_householder_qr_blocks`); the generic sparse path
(``modified-generic``) is the second column. Runtimes are process CPU seconds, mean (as the
dissertation's tables) and median over the trials; see :mod:`activesense.experiments.cl_qr`.
"""

from __future__ import annotations

import argparse
import math
import sys

from activesense.launch_scripts.common import (
    add_output_arguments,
    dumps_json,
    out_dir,
    pin_blas_threads,
    print_table,
    pyplot,
    write_csv,
    write_json,
)
from activesense.launch_scripts.validate import names_type

#: the methods of activesense.experiments.cl_qr.METHODS, named here so that parsing the
#: command line does not load numpy before --threads is applied (set_blas_threads)
METHODS = ("modified", "modified-generic", "standard", "suitesparse", "lapack")
#: column titles of the printed table
TITLES = {
    "modified": "MH-QR blocks",
    "modified-generic": "MH-QR generic",
    "standard": "Std HQR",
    "suitesparse": "SS-QR",
    "lapack": "LAPACK",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--ns",
        default=None,
        help="comma-separated team sizes >= 2 (default: every N of Tables 5.2-5.3, 3..1000)",
    )
    parser.add_argument("--max-n", type=int, default=1000, help="drop team sizes above this")
    parser.add_argument(
        "--methods",
        type=names_type(METHODS),
        default=",".join(METHODS),
        help=f"comma-separated subset of {','.join(METHODS)}",
    )
    parser.add_argument(
        "--trials",
        type=int,
        default=120,
        help="largest number of trials per N and method (default 120, as the dissertation)",
    )
    parser.add_argument(
        "--cell-budget",
        type=float,
        default=15.0,
        help="CPU seconds after which an (N, method) cell adds no more trials (default 15; "
        "at least one trial always runs)",
    )
    parser.add_argument(
        "--max-generic", type=int, default=None, help="largest N of the generic MH-QR (500)"
    )
    parser.add_argument(
        "--max-standard", type=int, default=None, help="largest N of the Standard QR (100)"
    )
    parser.add_argument(
        "--max-suitesparse", type=int, default=None, help="largest N of SuiteSparseQR (200)"
    )
    parser.add_argument(
        "--max-lapack", type=int, default=None, help="largest N of dense LAPACK (100)"
    )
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


def main(args: argparse.Namespace) -> int:
    ns = [int(v) for v in args.ns.split(",") if v.strip()] if args.ns else None
    if ns is not None and min(ns) < 2:
        print(
            f"activesense experiment cl-qr: --ns {args.ns!r}: expected team sizes >= 2",
            file=sys.stderr,
        )
        return 2
    set_blas_threads(args.threads)
    from activesense.experiments.cl_qr import (
        DEFAULT_NS,
        DISSERTATION_FITS,
        DISSERTATION_TABLES,
        CLQRConfig,
        run_cl_qr,
        sparsity_patterns,
    )

    ns = [N for N in (ns or DEFAULT_NS) if N <= args.max_n]
    if not ns:
        print(
            f"activesense experiment cl-qr: no team size <= --max-n {args.max_n}", file=sys.stderr
        )
        return 2
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    max_n = {
        k: v
        for k, v in (
            ("modified-generic", args.max_generic),
            ("standard", args.max_standard),
            ("suitesparse", args.max_suitesparse),
            ("lapack", args.max_lapack),
        )
        if v is not None
    }
    cfg = CLQRConfig(
        ns=tuple(ns),
        methods=methods,
        trials=args.trials,
        cell_budget=args.cell_budget,
        max_n=max_n,
        seed=args.seed,
    )
    quiet = args.quiet
    res = run_cl_qr(cfg, report=None if quiet else lambda s: print(s, file=sys.stderr, flush=True))
    for m, why in res["skipped"].items():
        print(f"cl-qr: skipping {m}: {why}", file=sys.stderr)
    out = out_dir(args.out)
    rows = res["rows"]
    write_csv(
        out / "cl_qr.csv",
        [
            "N",
            "method",
            "mean_cpu_s",
            "median_cpu_s",
            "median_wall_s",
            "frob_mean",
            "frob_median",
            "ranks",
            "trials",
        ],
        [
            [
                r.N,
                r.method,
                r.mean_cpu_s,
                r.median_cpu_s,
                r.median_wall_s,
                r.frob_mean,
                r.frob_median,
                " ".join(map(str, r.ranks)),
                r.trials,
            ]
            for r in rows
        ],
    )
    present = [m for m in methods if m not in res["skipped"]]
    by = {(r.N, r.method): r for r in rows}
    nr = {(c.N, c.method): c for c in res["not_run"]}

    def cell(N: int, m: str, key: str) -> object:
        if (N, m) in by:
            return getattr(by[(N, m)], key)
        if (N, m) in nr:
            return nr[(N, m)].text if key == "mean_cpu_s" else "not run"
        return ""

    # Side-by-side table: per N, mean (and median) CPU s and mean Frobenius norm per method,
    # then the dissertation's (SS-QR, MH-QR) of Tables 5.2-5.3.
    header = ["N"]
    header += [f"t_mean_{m}" for m in present] + [f"t_median_{m}" for m in present]
    header += [f"frob_mean_{m}" for m in present] + [f"trials_{m}" for m in present]
    header += ["diss_t_SS", "diss_t_MH", "diss_frob_SS", "diss_frob_MH"]
    table = []
    for N in ns:
        row: list[object] = [N]
        row += [cell(N, m, "mean_cpu_s") for m in present]
        row += [cell(N, m, "median_cpu_s") for m in present]
        row += [cell(N, m, "frob_mean") for m in present]
        row += [cell(N, m, "trials") for m in present]
        row += [_na(v) for v in DISSERTATION_TABLES.get(N, (math.nan,) * 4)]
        table.append(row)
    write_csv(out / "cl_qr_tables.csv", header, table)
    H_nz, HtH_nz = sparsity_patterns(11, args.seed)
    summary = {
        "timer": res["timer"],
        "config": res["config"],
        "rows": [r.__dict__ for r in rows],
        "not_run": [{**c.__dict__, "text": c.text} for c in res["not_run"]],
        "fits_log_t_vs_log_N_for_N_ge_20": res["fits"],
        "dissertation_fits": DISSERTATION_FITS,
        "modified_faster_than_suitesparse": res["modified_faster_than_suitesparse"],
        "figure_5_1": {
            "N": 11,
            "H_shape": list(H_nz.shape),
            "H_nnz": int(H_nz.sum()),
            "HtH_nnz": int(HtH_nz.sum()),
            "HtH_size": int(HtH_nz.size),
        },
        "skipped": res["skipped"],
        "total_wall_s": res["total_wall_s"],
        "total_cpu_s": res["total_cpu_s"],
    }
    write_json(out / "cl_qr.json", summary)
    _plot(out, rows, present, res["fits"], DISSERTATION_TABLES)
    _plot_sparsity(out / "cl_qr_sparsity.png", H_nz, HtH_nz)
    if args.json:
        print(dumps_json(summary))
    else:
        short = ["N"] + [f"{TITLES[m]} mean" for m in present]
        short += ["MH blocks median", "diss SS", "diss MH"]
        short += [f"frob {TITLES[m]}" for m in present] + ["diss frob SS", "diss frob MH"]
        lines = []
        for N in ns:
            d = DISSERTATION_TABLES.get(N, (math.nan,) * 4)
            line: list[object] = [N] + [_fmt(cell(N, m, "mean_cpu_s")) for m in present]
            line += [_fmt(cell(N, "modified", "median_cpu_s")), _fmt(d[0]), _fmt(d[1])]
            line += [_fmt(cell(N, m, "frob_mean")) for m in present] + [_fmt(d[2]), _fmt(d[3])]
            lines.append(line)
        print(f"cl-qr: {res['timer']}; mean over the trials (counts in cl_qr_tables.csv)")
        print_table(short, lines)
        for m, f in res["fits"].items():
            print(f"fit {m}: log t = {f['slope']:.3f} log N + {f['intercept']:.3f} (N >= 20)")
        chk = res["modified_faster_than_suitesparse"]
        if chk["holds"] is None:
            print("MH-QR blocks faster than SS-QR: not compared (no N with both)")
        else:
            ratios = ", ".join(f"{p['N']}: {p['ratio_mean']:.1f}x" for p in chk["per_N"])
            verdict = "yes, at every N" if chk["holds"] else f"NO at N = {chk['slower_at']}"
            print(f"MH-QR blocks faster than SS-QR where both ran: {verdict} ({ratios})")
        print(f"cl-qr: {res['total_wall_s']:.0f} s wall, {res['total_cpu_s']:.0f} s CPU in all")
        print(
            f"wrote {out}/cl_qr.csv, cl_qr_tables.csv, cl_qr.json, cl_qr_runtime.png, "
            "cl_qr_error.png, cl_qr_sparsity.png"
        )
    return 0


def _na(v: float) -> object:
    return "N/A" if isinstance(v, float) and math.isnan(v) else v


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return "N/A" if math.isnan(v) else f"{v:.3e}"
    return str(v)


def _plot(out, rows, methods, fits, diss):
    """Figures 5.2 (mean CPU s) and 5.3 (mean Frobenius norm), the dissertation's dashed."""
    plt = pyplot()
    for key, fname, ylabel in (
        ("mean_cpu_s", "cl_qr_runtime.png", "mean CPU runtime (s)"),
        ("frob_mean", "cl_qr_error.png", "mean ||H^T H - R^T R||_F"),
    ):
        fig, ax = plt.subplots(figsize=(7, 5))
        for m in methods:
            pts = sorted((r.N, getattr(r, key)) for r in rows if r.method == m)
            if not pts:
                continue
            lab = TITLES[m]
            if key == "mean_cpu_s" and m in fits:
                lab += f" (slope {fits[m]['slope']:.2f})"
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", ms=3, label=lab)
        ns = sorted(diss)
        col = 1 if key == "mean_cpu_s" else 3
        for c, style, lab in (
            (col, "k--", "dissertation MH-QR"),
            (col - 1, "k:", "dissertation SS-QR"),
        ):
            pts = [(n, diss[n][c]) for n in ns if not math.isnan(diss[n][c])]
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], style, lw=0.8, label=lab)
        ax.set_xlabel("N (robots)")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)


def _plot_sparsity(path, H_nz, HtH_nz):
    """Figure 5.1: spy plots of H (a) and H^T H (b)."""
    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 6), gridspec_kw={"width_ratios": [1, 2.2]})
    for ax, M, title in (
        (a, H_nz, f"(a) H, {_shape(H_nz)}, nnz = {int(H_nz.sum())}"),
        (b, HtH_nz, f"(b) H^T H, {_shape(HtH_nz)}, nnz = {int(HtH_nz.sum())}"),
    ):
        ax.spy(M, markersize=1.5 if M is H_nz else 3, color="tab:blue", aspect="auto")
        ax.set_title(title, fontsize=9)
    fig.suptitle("Sparsity patterns for N = 11 (Figure 5.1)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _shape(M) -> str:
    return f"{M.shape[0]} x {M.shape[1]}"
