"""``activesense experiment mrclam``: CL on UTIAS MR.CLAM vs odometry only (RMSE, NEES, plots)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from activesense.launch_scripts.common import (
    add_output_arguments,
    dumps_json,
    out_dir,
    print_table,
    pyplot,
    write_csv,
    write_json,
)

DEFAULT_DATASET = "../shared/data/mrclam/Dataset6"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", default=DEFAULT_DATASET, help="an MR.CLAM dataset folder")
    parser.add_argument("--dt", type=float, default=0.05, help="fusion step (s)")
    parser.add_argument("--start", type=float, default=0.0, help="skip this many seconds")
    parser.add_argument("--duration", type=float, default=None, help="only this many seconds")
    parser.add_argument("--sigma-v", type=float, default=None, help="odometry v noise (m/s)")
    parser.add_argument("--sigma-w", type=float, default=None, help="odometry omega noise (rad/s)")
    parser.add_argument("--sigma-range", type=float, default=None, help="range noise (m)")
    parser.add_argument("--sigma-bearing", type=float, default=None, help="bearing noise (rad)")
    parser.add_argument("--gate", type=float, default=None, help="chi2 gate probability")
    parser.add_argument(
        "--method",
        choices=("qr-modified", "qr-standard", "batch", "sequential", "information"),
        default="qr-modified",
        help="cl_update method (activesense.cl.update.METHODS)",
    )
    add_output_arguments(parser, "results/mrclam")


def _config(args):
    from activesense.experiments.mrclam import MrclamConfig

    over = {
        k: v
        for k, v in (
            ("sigma_v", args.sigma_v),
            ("sigma_w", args.sigma_w),
            ("sigma_range", args.sigma_range),
            ("sigma_bearing", args.sigma_bearing),
            ("gate_prob", args.gate),
        )
        if v is not None
    }
    return MrclamConfig(method=args.method, **over)


def main(args: argparse.Namespace) -> int:
    from activesense.datasets import align, load_mrclam
    from activesense.experiments.mrclam import CONFIGS, evaluate, run_filter
    from activesense.launch_scripts.common import progress

    try:
        config = _config(args)
    except ValueError as exc:
        print(f"activesense experiment mrclam: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:  # a file cut short, a garbage line, a file with no data: its name and line
        data = load_mrclam(args.dataset)
    except (OSError, ValueError) as exc:
        print(f"activesense experiment mrclam: --dataset {args.dataset!r}: {exc}", file=sys.stderr)
        return 2
    try:
        run = align(data, args.dt, start=args.start, duration=args.duration)
    except ValueError as exc:
        print(f"activesense experiment mrclam: {exc}", file=sys.stderr)
        return 2
    results = {}
    for mode in progress(CONFIGS, desc="mrclam", quiet=args.quiet):
        est = run_filter(run, config, mode)
        results[mode] = {"est": est, "eval": evaluate(run, est)}
    out = out_dir(args.out)
    N = run.truth.shape[1]
    header = ["mode"] + [f"rmse_r{i + 1}" for i in range(N)] + ["rmse_mean"]
    header += [f"nees_r{i + 1}" for i in range(N)] + ["nees_mean", "accepted", "rejected"]
    rows = []
    for mode, r in results.items():
        ev = r["eval"]
        rows.append(
            [mode, *np.round(ev["rmse"], 4), round(float(ev["rmse"].mean()), 4)]
            + [*np.round(ev["nees"], 2), round(float(np.mean(ev["nees"])), 2)]
            + [r["est"]["accepted"], r["est"]["rejected"]]
        )
    write_csv(out / "mrclam.csv", header, rows)
    # Time series of position errors (one column per mode and robot).
    ts_header = ["t"] + [f"{m}_r{i + 1}" for m in results for i in range(N)]
    ts = np.column_stack([run.times - run.times[0]] + [results[m]["eval"]["err"] for m in results])
    write_csv(out / "mrclam_errors.csv", ts_header, np.round(ts[:: max(1, int(1 / args.dt))], 4))
    summary = {
        "dataset": str(Path(args.dataset)),
        "dt": args.dt,
        "start": args.start,
        "duration_s": float(run.times[-1] - run.times[0]),
        "config": {k: getattr(config, k) for k in config.__dataclass_fields__},
        "dropped_unknown_barcodes": data.dropped,
        "results": {
            m: {
                "rmse": r["eval"]["rmse"],
                "rmse_mean": float(r["eval"]["rmse"].mean()),
                "nees": r["eval"]["nees"],
                "nees_mean": float(np.mean(r["eval"]["nees"])),
                "accepted": r["est"]["accepted"],
                "rejected": r["est"]["rejected"],
            }
            for m, r in results.items()
        },
        "elapsed_s": time.perf_counter() - t0,
    }
    write_json(out / "mrclam.json", summary)
    _plot(out, run, results)
    if args.json:
        print(dumps_json(summary))
    else:
        print_table(
            header[: 2 + N] + ["nees_mean", "accepted", "rejected"],
            [r[: 2 + N] + r[-3:] for r in rows],
        )
        print(f"wrote {out}/mrclam.csv, mrclam.json, mrclam_trajectories.png, mrclam_errors.png")
    return 0


def _plot(out, run, results):
    plt = pyplot()
    N = run.truth.shape[1]
    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 5.5), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (mode, r) in zip(axes[0], results.items(), strict=True):
        for i in range(N):
            c = colors[i % len(colors)]
            ax.plot(run.truth[:, i, 0], run.truth[:, i, 1], "-", color=c, lw=0.8, alpha=0.5)
            ax.plot(
                r["est"]["x"][:, i, 0],
                r["est"]["x"][:, i, 1],
                "--",
                color=c,
                lw=0.8,
                label=f"robot {i + 1}: {r['eval']['rmse'][i]:.2f} m",
            )
        ax.plot(run.landmarks[:, 0], run.landmarks[:, 1], "k*", ms=6, label="landmarks")
        ax.set_title(f"{mode} (solid: ground truth, dashed: estimate)")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(out / "mrclam_trajectories.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(9, 4))
    t = run.times - run.times[0]
    for mode, r in results.items():
        ax.semilogy(t, np.nanmean(r["eval"]["err"], axis=1), label=mode)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mean position error (m)")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "mrclam_errors.png", dpi=110)
    plt.close(fig)
