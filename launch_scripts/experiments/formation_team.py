"""``activesense experiment formation-team``: Chapter 2 with a leader and several followers.

Each follower runs the one-follower experiment's machinery (its own bearing-only EKF of its
pose relative to the leader, RAM or a baseline of Section 2.5 in its own disk) from its slot of
a V or line formation; see :mod:`activesense.experiments.formation_team`.

Writes to --out (default results/formation-team/): mean_trace.csv (mean weighted trace over
time per follower and strategy), trajectories.csv (trial 0, global frame: leader, each
follower's estimate and truth, 3-sigma axes), fig_team_trajectories.png (the formation's
paths: the whole run under RAM, then the first --traj-steps steps of RAM, GBS and MME with
3-sigma ellipses and the disks), fig_team_mean_trace.png (one panel per follower, every
strategy) and summary.json.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from activesense.estimation.metrics import ellipse_xy
from activesense.experiments.formation import FormationConfig
from activesense.experiments.formation_team import (
    LAYOUTS,
    TeamConfig,
    TeamResult,
    collect_team,
    team_summary,
    trials,
)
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
from activesense.launch_scripts.experiments.formation import (
    add_formation_arguments,
    formation_config,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_output_arguments(parser, "results/formation-team")
    d, t = FormationConfig(), TeamConfig()
    parser.add_argument(
        "--followers", type=int, default=t.followers, help=f"followers ({t.followers})"
    )
    parser.add_argument(
        "--layout", choices=LAYOUTS, default=t.layout, help="v (the runtime's) or line (echelon)"
    )
    parser.add_argument(
        "--distance",
        type=float,
        default=t.distance,
        help="slot spacing, m (sqrt(5) = ||[-1, 2]||, the dissertation's)",
    )
    parser.add_argument(
        "--leader-turn",
        type=float,
        default=d.omega_leader,
        help="leader turn rate, rad/s (0: Section 2.5's straight line)",
    )
    add_formation_arguments(parser, "steps in the zoomed panels")


def config_from(args: argparse.Namespace) -> TeamConfig:
    base = formation_config(args, omega_leader=args.leader_turn)
    return TeamConfig(
        base=base, followers=args.followers, layout=args.layout, distance=args.distance
    )


def _rotate(th: float, C: np.ndarray) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    R = np.array([[c, -s], [s, c]])
    return R @ C @ R.T


def _write_tables(res: TeamResult, out) -> None:
    cfg = res.config
    names = list(cfg.base.strategies)
    n = cfg.followers
    t = res.followers[0].time
    means = [fr.mean_trace() for fr in res.followers]
    write_csv(
        out / "mean_trace.csv",
        ["time_s", *(f"F{j + 1}_{s}" for j in range(n) for s in names)],
        (
            [float(ti), *(float(means[j][s][i]) for j in range(n) for s in names)]
            for i, ti in enumerate(t)
        ),
    )
    rows = []
    for s in names:
        for j, fr in enumerate(res.followers):
            est, tru = res.to_global(fr.est[s][:, :2]), res.to_global(fr.truth[s][:, :2])
            for i, ti in enumerate(t):
                L = res.leader[i]
                C = _rotate(float(L[2]), fr.cov[s][i])
                w = np.linalg.eigvalsh(C)
                rows.append(
                    [s, j + 1, float(ti), *L, *est[i], fr.est[s][i, 2], *tru[i],
                     3 * math.sqrt(max(w[1], 0.0)), 3 * math.sqrt(max(w[0], 0.0))]
                )  # fmt: skip
    write_csv(
        out / "trajectories.csv",
        ["strategy", "follower", "time_s", "leader_x", "leader_y", "leader_heading", "est_x",
         "est_y", "est_phi_rel", "true_x", "true_y", "sigma3_major", "sigma3_minor"],
        rows,
    )  # fmt: skip


def _circle(center: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0.0, 2.0 * np.pi, 60)
    return center[0] + r * np.cos(a), center[1] + r * np.sin(a)


def _plot_trajectories(res: TeamResult, out, traj_steps: int) -> None:
    plt = pyplot()
    cfg = res.config
    names = list(cfg.base.strategies)
    shown = [s for s in ("RAM", "GBS", "MME") if s in names] or names[:1]
    full = "RAM" if "RAM" in names else names[0]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, axes = plt.subplots(1 + len(shown), 1, figsize=(9, 3.2 * (1 + len(shown))), squeeze=False)
    n_all = cfg.base.steps + 1
    n_show = min(cfg.base.steps, traj_steps) + 1
    every = max(1, n_show // 10)
    panels = [(full, n_all, False)] + [(s, n_show, True) for s in shown]
    for ax, (s, n, zoom) in zip(axes[:, 0], panels, strict=True):
        L = res.leader[:n]
        ax.plot(L[:, 0], L[:, 1], "k-", lw=1.2, label="leader")
        ax.plot(L[-1, 0], L[-1, 1], "k>", ms=6)
        for j, fr in enumerate(res.followers):
            col = colors[j % len(colors)]
            fc = cfg.follower_config(j)
            est = res.to_global(fr.est[s][:n, :2])
            tru = res.to_global(fr.truth[s][:n, :2])
            slot = res.to_global(np.tile(np.asarray(fc.p0), (n, 1)))
            ax.plot(tru[:, 0], tru[:, 1], "-", color=col, lw=0.9, label=f"F{j + 1} true")
            ax.plot(est[:, 0], est[:, 1], ":", color=col, lw=0.9)
            ax.plot(slot[:, 0], slot[:, 1], "--", color="0.6", lw=0.5)
            for i in (0, n - 1):
                ax.plot(*_circle(slot[i], fc.r), color="0.5", lw=0.5)
            if zoom:
                for i in range(0, n, every):
                    C = _rotate(float(L[i, 2]), fr.cov[s][i])
                    ex, ey = ellipse_xy(est[i], C, 3.0, 40)
                    ax.plot(ex, ey, "r-", lw=0.4)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        what = (
            f"first {n - 1} steps, estimates dotted, 3-sigma ellipses (red)"
            if zoom
            else f"whole run ({n - 1} steps), estimates dotted"
        )
        ax.set_title(f"{s}: {cfg.followers} followers, {cfg.layout} layout, {what}", fontsize=9)
    ax0 = axes[0, 0]
    ax0.plot([], [], "k:", lw=0.9, label="estimates (dotted)")
    ax0.plot([], [], "--", color="0.6", lw=0.5, label="slots p0_j")
    ax0.plot([], [], "-", color="0.5", lw=0.5, label="disks at start, end")
    ax0.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig_team_trajectories.png", dpi=120)
    plt.close(fig)


def _plot_traces(res: TeamResult, out) -> None:
    plt = pyplot()
    cfg = res.config
    names = list(cfg.base.strategies)
    n = cfg.followers
    cols = min(n, 3)
    rows_ = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows_, cols, figsize=(4.4 * cols, 3.3 * rows_), squeeze=False, sharey=True
    )
    styles = {"RAM": "-", "GBS": "--", "MME": "-.", "CRM": ":", "MTF": "-"}
    for j, fr in enumerate(res.followers):
        ax = axes[j // cols, j % cols]
        m = fr.mean_trace()
        fc = cfg.follower_config(j)
        for s in names:
            ax.plot(fr.time[1:], m[s][1:], styles.get(s, "-"), label=s)
        ax.set_yscale("log")
        ax.set_title(
            f"F{j + 1}: p0 = ({fc.p0[0]:.2f}, {fc.p0[1]:.2f}), d0 = {np.hypot(*fc.p0):.2f} m",
            fontsize=9,
        )
        ax.set_xlabel("time [s]")
        ax.grid(True, which="both", alpha=0.3)
        if j % cols == 0:
            ax.set_ylabel("mean tr(W P W)")
    for k in range(n, rows_ * cols):
        axes[k // cols, k % cols].axis("off")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(
        f"mean weighted trace per follower (cf. Figure 2.4), {cfg.base.trials} trials", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(out / "fig_team_mean_trace.png", dpi=120)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    out = out_dir(args.out)
    res = collect_team(
        cfg, progress(trials(cfg), total=cfg.base.trials, desc="formation-team", quiet=args.quiet)
    )
    _write_tables(res, out)
    summ = team_summary(res)
    base = {k: getattr(cfg.base, k) for k in cfg.base.__dataclass_fields__ if k != "p0"}
    summ["config"] = {
        "followers": cfg.followers,
        "layout": cfg.layout,
        "distance": cfg.distance,
        "slots": cfg.slots.tolist(),
        **base,
    }
    write_json(out / "summary.json", summ)
    _plot_trajectories(res, out, args.traj_steps)
    _plot_traces(res, out)
    if args.json:
        print(dumps_json(summ))
        return 0
    names = list(cfg.base.strategies)
    print("time-mean of the mean weighted trace tr(W P W), per follower")
    print_table(
        ["follower", "d0 m", *names, *(["RAM/GBS"] if "RAM" in names and "GBS" in names else [])],
        [
            [f"F{j + 1}", f["d0"], *(f[s]["time_mean_trace"] for s in names)]
            + (
                [summ["RAM_over_GBS_time_mean"][f"F{j + 1}"]]
                if "RAM" in names and "GBS" in names
                else []
            )
            for j, f in enumerate(summ["followers"].values())
        ],
    )
    print_table(
        ["strategy", "sum over followers", "min follower gap m", "min leader gap m"],
        [
            [
                s,
                *(
                    v[k]
                    for k in (
                        "sum_time_mean_trace",
                        "min_follower_separation_m",
                        "min_leader_distance_m",
                    )
                ),
            ]
            for s, v in summ["team"].items()
        ],
    )
    print(f"wrote {out}/")
    return 0
