"""``activesense experiment consistency``: Monte Carlo NEES of the target filter and of CL on a
scenario, against the 95% chi-square bounds (issue 7). The study itself is
:mod:`activesense.experiments.consistency`; this module is its command.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from activesense.experiments.consistency import PROB, run_study


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from activesense.launch_scripts.common import add_output_arguments

    add_output_arguments(parser, "results/consistency")
    parser.add_argument("--runs", type=int, default=50, help="Monte Carlo runs (50)")
    parser.add_argument("--steps", type=int, default=None, help="steps per run (scenario's)")
    parser.add_argument("--seed", type=int, default=0, help="first seed (runs use seed..)")
    parser.add_argument("--scenario", default="default", help="scenario name or .toml path")


def _plot(plt, study: dict, dt: float, path) -> None:
    names = list(study["eps"])
    fig, axes = plt.subplots(len(names), 1, figsize=(7.0, 1.9 * len(names)), sharex=True)
    axes = np.atleast_1d(axes)
    for ax, name in zip(axes, names, strict=True):
        v = study["verdicts"][name]
        avg = np.nanmean(study["eps"][name], axis=0)
        t = dt * np.arange(avg.size)
        ax.plot(t, avg, color="tab:blue", linewidth=1.2, label="average NEES")
        ax.axhline(v.dof, color="k", linewidth=0.8, linestyle=":", label=f"dof = {v.dof}")
        ax.axhline(v.lo, color="tab:red", linewidth=0.8, linestyle="--", label="95% bounds")
        ax.axhline(v.hi, color="tab:red", linewidth=0.8, linestyle="--")
        tag = "inside" if v.consistent else "OUTSIDE"
        ax.set_title(
            f"{name}: {100 * v.inside:.0f}% of steps inside, mean {v.mean:.2f} ({tag})",
            fontsize=9,
        )
        ax.grid(True, alpha=0.3)
        ax.set_ylabel("NEES")
    axes[0].legend(fontsize=7, loc="best")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    from activesense.launch_scripts.common import (
        dumps_json,
        out_dir,
        print_table,
        progress,
        pyplot,
        write_csv,
        write_json,
    )
    from activesense.runtime import scenario as sc

    try:
        scn = sc.load(args.scenario)
        if args.steps is not None:
            scn = scn.with_overrides(steps=args.steps)
        if scn.robots.role in ("replay", "formation"):
            raise ValueError(f"role {scn.robots.role!r} is not supported (tracker, cl, multistep)")
        if args.runs < 2:
            raise ValueError(f"--runs must be >= 2 for a Monte Carlo average, got {args.runs}")
    except (sc.ScenarioError, ValueError) as exc:
        print(f"activesense experiment consistency: {exc}", file=sys.stderr)
        return 2
    study = run_study(scn, args.runs, args.seed, quiet=args.quiet, progress=progress)
    out = out_dir(args.out)
    names = list(study["eps"])
    avg = {n: np.nanmean(study["eps"][n], axis=0) for n in names}
    write_csv(
        out / "nees.csv",
        ["step", "time"] + [f"{n}_avg" for n in names],
        [[k, k * scn.dt] + [avg[n][k] for n in names] for k in range(scn.steps)],
    )
    verdicts = [study["verdicts"][n] for n in names]
    summary = {
        "scenario": scn.name,
        "runs": args.runs,
        "steps": scn.steps,
        "seeds": [args.seed, args.seed + args.runs - 1],
        "prob": PROB,
        "criterion": "consistent: average NEES inside its 95% bounds at >= 90% of the steps",
        "estimators": {v.name: v.as_dict() for v in verdicts},
    }
    write_json(out / "summary.json", summary)
    _plot(pyplot(), study, scn.dt, out / "nees.png")
    if args.json:
        print(dumps_json(summary))
    else:
        print_table(
            [
                "estimator",
                "dof",
                "95% bounds",
                "inside",
                "above",
                "below",
                "time mean",
                "its 95% CI",
                "verdict",
            ],
            [
                [
                    v.name,
                    v.dof,
                    f"[{v.lo:.2f}, {v.hi:.2f}]",
                    f"{100 * v.inside:.0f}%",
                    f"{100 * v.above:.0f}%",
                    f"{100 * v.below:.0f}%",
                    f"{v.mean:.2f}",
                    f"[{v.mean_lo:.2f}, {v.mean_hi:.2f}]",
                    "consistent" if v.consistent else "INCONSISTENT",
                ]
                for v in verdicts
            ],
        )
        print(f"{args.runs} runs x {scn.steps} steps of {scn.name!r}; written to {out}")
    bad = [v.name for v in verdicts if not v.consistent]
    if bad:
        print(
            f"outside the 95% bounds at more than 10% of the steps: {', '.join(bad)}",
            file=sys.stderr,
        )
    return 0
