"""``activesense experiment formation``: Figures 2.4 and 2.5 of the dissertation (Section 2.5).

Writes to --out (default results/formation/): mean_trace.csv (mean weighted trace over time per
strategy), trajectories.csv (trial 0: estimated and true follower, leader, 3-sigma axes),
fig_2_4_mean_trace.png, fig_2_5_trajectories.png and summary.json.
"""

from __future__ import annotations

import argparse

import numpy as np

from activesense.estimation.metrics import ellipse_xy
from activesense.experiments.formation import STRATEGIES, FormationConfig, collect, summary, trials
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
from activesense.launch_scripts.validate import names_type


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_output_arguments(parser, "results/formation")
    add_formation_arguments(parser, "steps shown in Fig. 2.5 (40)")


def add_formation_arguments(parser: argparse.ArgumentParser, traj_help: str) -> None:
    """The flags of a :class:`FormationConfig` (trials, steps, seed, GBS cells, strategies)
    and ``--traj-steps``; shared with ``experiment formation-team``."""
    d = FormationConfig()
    parser.add_argument(
        "--trials", type=int, default=d.trials, help=f"Monte Carlo trials ({d.trials})"
    )
    parser.add_argument("--steps", type=int, default=d.steps, help=f"steps per trial ({d.steps})")
    parser.add_argument("--seed", type=int, default=d.seed, help="seed")
    parser.add_argument("--gbs-cells", type=int, default=d.gbs_cells, help="GBS cells per diameter")
    parser.add_argument("--traj-steps", type=int, default=40, help=traj_help)
    parser.add_argument(
        "--strategies",
        type=names_type(STRATEGIES),
        default=",".join(STRATEGIES),
        help="comma-separated subset of RAM,GBS,MME,CRM,MTF",
    )


def formation_config(args: argparse.Namespace, **more) -> FormationConfig:
    """The :class:`FormationConfig` of :func:`add_formation_arguments`' flags (``more``: other
    fields)."""
    return FormationConfig(
        trials=args.trials,
        steps=args.steps,
        seed=args.seed,
        gbs_cells=args.gbs_cells,
        strategies=tuple(s.strip().upper() for s in args.strategies.split(",") if s.strip()),
        **more,
    )


def main(args: argparse.Namespace) -> int:
    cfg = formation_config(args)
    out = out_dir(args.out)
    res = collect(cfg, progress(trials(cfg), total=cfg.trials, desc="formation", quiet=args.quiet))
    mean = res.mean_trace()
    names = list(cfg.strategies)
    write_csv(
        out / "mean_trace.csv",
        ["time_s", *names],
        ([float(t), *(float(mean[s][i]) for s in names)] for i, t in enumerate(res.time)),
    )
    rows = []
    for s in names:
        for i, t in enumerate(res.time):
            g = res.leader[i]
            e, tr, C = res.est[s][i], res.truth[s][i], res.cov[s][i]
            w, _ = np.linalg.eigh(C)
            rows.append(
                [s, float(t), *g, g[0] + e[0], g[1] + e[1], e[2], g[0] + tr[0], g[1] + tr[1],
                 3 * np.sqrt(max(w[1], 0)), 3 * np.sqrt(max(w[0], 0)), C[0, 0], C[0, 1], C[1, 1]]
            )  # fmt: skip
    write_csv(
        out / "trajectories.csv",
        ["strategy", "time_s", "leader_x", "leader_y", "est_x", "est_y", "est_phi", "true_x",
         "true_y", "sigma3_major", "sigma3_minor", "Pxx", "Pxy", "Pyy"],
        rows,
    )  # fmt: skip
    summ = summary(res)
    summ["config"] = {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}
    write_json(out / "summary.json", summ)

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    styles = {"RAM": "-", "GBS": "--", "MME": "-.", "CRM": ":", "MTF": "-"}
    for s in names:
        ax.plot(res.time[1:], mean[s][1:], styles.get(s, "-"), label=s)
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("mean tr(W P W)")
    ax.set_title(f"Figure 2.4: mean weighted trace, {cfg.trials} trials")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "fig_2_4_mean_trace.png", dpi=120)
    plt.close(fig)

    shown = [s for s in ("RAM", "GBS", "MME") if s in names] or names[:1]
    fig, axes = plt.subplots(len(shown), 1, figsize=(8, 2.6 * len(shown)), squeeze=False)
    # the first 2 s, like Figure 2.5: the zigzag is ~r against v_L dt = 5 cm a step
    n_show = min(cfg.steps, args.traj_steps) + 1
    every = max(1, n_show // 20)
    for ax, s in zip(axes[:, 0], shown, strict=True):
        g = res.leader[:n_show]
        e = res.est[s][:n_show]
        ax.plot(g[:, 0], g[:, 1], "k-", label="leader")
        ax.plot(g[:, 0] + e[:, 0], g[:, 1] + e[:, 1], "b-", lw=0.8, label="follower (estimate)")
        ax.plot(g[:, 0] + cfg.p0[0], g[:, 1] + cfg.p0[1], "g--", lw=0.6, label="slot p0")
        for i in range(0, len(g), every):
            ex, ey = ellipse_xy(g[i] + e[i, :2], res.cov[s][i], 3.0, 40)
            ax.plot(ex, ey, "r-", lw=0.5)
        ax.set_aspect("equal")
        for i in (0, n_show - 1):
            a = np.linspace(0, 2 * np.pi, 60)
            cx, cy = g[i, 0] + cfg.p0[0], g[i, 1] + cfg.p0[1]
            ax.plot(cx + cfg.r * np.cos(a), cy + cfg.r * np.sin(a), color="0.6", lw=0.6)
        ax.set_title(f"{s}: trajectories, 3-sigma ellipses, disk at start and end (trial 0)")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    axes[0, 0].legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig_2_5_trajectories.png", dpi=120)
    plt.close(fig)

    if args.json:
        print(dumps_json(summ))
    else:
        print_table(
            ["strategy", "final mean trace", "time-mean trace"],
            [[s, summ[s]["final_mean_trace"], summ[s]["time_mean_trace"]] for s in names],
        )
        print(f"wrote {out}/")
    return 0
