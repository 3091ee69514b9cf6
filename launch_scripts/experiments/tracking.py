"""``activesense experiment tracking-2`` / ``tracking-3``: Section 3.7's Monte Carlo studies.

tracking-2: two identical distance-and-bearing sensors (Section 3.7.2, Figures 3.8-3.11);
tracking-3: distance-and-bearing, bearing-only and distance-only sensors (Section 3.7.3,
Figures 3.12-3.14). Writes CSV, PNG and a JSON summary under results/<name>/.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from activesense.launch_scripts.common import (
    add_output_arguments,
    dumps_json,
    out_dir,
    print_table,
    progress,
    pyplot,
    write_csv,
    write_json,
)

FIGS = {
    "tracking-2": {
        "trace_typical": "3.8",
        "trace_mean": "3.9",
        "trajectories": "3.10",
        "error_typical": "3.11",
        "error_mean": "3.11 (mean)",
    },
    "tracking-3": {
        "trace_typical": "3.12",
        "trace_mean": "3.12 (mean)",
        "trajectories": "3.13",
        "error_typical": "3.14",
        "error_mean": "3.14 (mean)",
    },
}
STYLE = {
    "GBES": ("tab:blue", "-"),
    "GDC": ("tab:green", "--"),
    "GSR": ("tab:red", ":"),
    "RM": ("tab:gray", "-."),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    name = parser.prog.split()[-1] if parser.prog else "tracking-2"
    add_output_arguments(parser, f"results/{name}")
    parser.add_argument("--trials", type=int, default=50, help="Monte Carlo trials (50)")
    parser.add_argument("--steps", type=int, default=50, help="time steps per trial (50)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    parser.add_argument(
        "--methods",
        nargs="+",
        choices=list(STYLE),
        default=["GBES", "GDC", "GSR", "RM"],
        help="strategies to run",
    )


def _plot(plt, data, key, title, ylabel, path, mean=True):
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    t = data["time"]
    for m in data["methods"]:
        y = data[m][f"mean_{key}"] if mean else data[m]["typical"][key]
        color, ls = STYLE[m]
        ax.plot(t, y, color=color, linestyle=ls, label=m, linewidth=1.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_trajectories(plt, data, title, path):
    methods = data["methods"]
    fig, axes = plt.subplots(1, len(methods), figsize=(4.0 * len(methods), 4.0), squeeze=False)
    for ax, m in zip(axes[0], methods, strict=True):
        d = data[m]["typical"]
        ax.plot(d["target"][:, 0], d["target"][:, 1], "k-", label="target (true)")
        ax.plot(d["estimate"][:, 0], d["estimate"][:, 1], "b--", label="target (estimate)")
        for i in range(d["sensors"].shape[1]):
            ax.plot(d["sensors"][:, i, 0], d["sensors"][:, i, 1], "-", label=f"sensor {i + 1}")
        for k in range(0, d["pos_cov"].shape[0], 10):  # 3-sigma ellipses
            w, V = np.linalg.eigh(d["pos_cov"][k])
            th = np.linspace(0, 2 * np.pi, 60)
            e = V @ (3 * np.sqrt(w)[:, None] * np.stack([np.cos(th), np.sin(th)]))
            ax.plot(d["estimate"][k, 0] + e[0], d["estimate"][k, 1] + e[1], "b-", lw=0.6)
        ax.set_title(f"{m}", fontsize=10)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    from activesense.experiments.tracking import (
        run_study,
        summary,
        three_sensor_config,
        two_sensor_config,
    )

    name = args.name
    make = two_sensor_config if name == "tracking-2" else three_sensor_config
    cfg = make(trials=args.trials, steps=args.steps, seed=args.seed, methods=tuple(args.methods))
    data = run_study(
        cfg, progress=lambda it, total: progress(it, total, desc=name, quiet=args.quiet)
    )
    out = out_dir(args.out)
    methods = data["methods"]
    t = data["time"]
    header = (
        ["time_s"] + [f"{m}_mean_trace" for m in methods] + [f"{m}_mean_error" for m in methods]
    )
    rows = [
        [t[k]]
        + [data[m]["mean_trace"][k] for m in methods]
        + [data[m]["mean_error"][k] for m in methods]
        for k in range(t.size)
    ]
    write_csv(out / "mean.csv", header, rows)
    header = ["time_s"] + [f"{m}_trace" for m in methods] + [f"{m}_error" for m in methods]
    rows = [
        [t[k]]
        + [data[m]["typical"]["trace"][k] for m in methods]
        + [data[m]["typical"]["error"][k] for m in methods]
        for k in range(t.size)
    ]
    write_csv(out / "typical.csv", header, rows)
    figs = FIGS[name]
    team = "two-sensor" if name == "tracking-2" else "three-sensor"
    plt = pyplot()
    _plot(
        plt,
        data,
        "trace",
        f"[{team}] trace of P_pos, trial 0 (Fig. {figs['trace_typical']})",
        "tr(P) [m^2]",
        out / "trace_typical.png",
        mean=False,
    )
    _plot(
        plt,
        data,
        "trace",
        f"[{team}] mean trace of P_pos, {cfg.trials} trials (Fig. {figs['trace_mean']})",
        "mean tr(P) [m^2]",
        out / "trace_mean.png",
    )
    _plot(
        plt,
        data,
        "error",
        f"[{team}] position error, trial 0 (Fig. {figs['error_typical']})",
        "||p_T - p_hat|| [m]",
        out / "error_typical.png",
        mean=False,
    )
    _plot(
        plt,
        data,
        "error",
        f"[{team}] mean position error, {cfg.trials} trials (Fig. {figs['error_mean']})",
        "mean ||p_T - p_hat|| [m]",
        out / "error_mean.png",
    )
    _plot_trajectories(
        plt,
        data,
        f"[{team}] trajectories, trial 0 (Fig. {figs['trajectories']})",
        out / "trajectories.png",
    )
    summ = {
        "experiment": name,
        "config": {
            "trials": cfg.trials,
            "steps": cfg.steps,
            "dt": cfg.dt,
            "q": cfg.q,
            "v_max": cfg.v_max,
            "rho": cfg.rho,
            "seed": cfg.seed,
            "sensors": [[s.sigma_d, s.sigma_theta] for s in cfg.sensors],
            "P0_diag": cfg.P0_diag,
            "sensor_center": cfg.sensor_center,
        },
        "summary": summary(data),
    }
    write_json(out / "summary.json", summ)
    if args.json:
        print(dumps_json(summ))
    else:
        s = summ["summary"]
        print_table(
            ["method", "mean tr(P) [m^2]", "final tr(P)", "mean error [m]", "final error", "NEES"],
            [
                [
                    m,
                    s[m]["mean_trace"],
                    s[m]["final_mean_trace"],
                    s[m]["mean_error"],
                    s[m]["final_mean_error"],
                    s[m]["mean_nees"],
                ]
                for m in methods
            ],
        )
        print(f"wrote {out}/ (mean.csv, typical.csv, *.png, summary.json)", file=sys.stderr)
    return 0
