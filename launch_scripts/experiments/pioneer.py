"""``activesense experiment pioneer``: Section 3.8's Pioneer II experiment, in simulation.

Two distance-and-bearing sensors driven by GSR track a constant-velocity target with the
dissertation's parameters (:mod:`activesense.experiments.pioneer`, which states the choices the
text leaves open). Trial 0 is the figure run; ``--trials`` repeat it with fresh noise draws for
the spread of every quoted number; the variant ``speed_0.1`` (the text's "approximately
0.1 m/sec" instead of its x_T(0)'s 0.051 m/s) is run with the same trials. Writes under
``--out`` (results/pioneer):

- ``fig3_16_setup.png`` (the set-up: region, starts, rho), ``fig3_17_trace.png`` (trace of
  the position covariance and the per-axis sigma), ``fig3_18_error.png`` (the error and its
  3-sigma bounds), ``fig3_19_trajectories.png`` (true and estimated target, sensors, 3-sigma
  ellipses);
- ``series.csv`` (the figure run, per step), ``trials.csv`` (per step over the trials),
  ``quoted_trials.csv`` (the quoted numbers per trial and variant), ``summary.json`` (the
  text's numbers beside ours).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

#: variant name -> target speed (None: the text's x_T(0))
VARIANTS: dict[str, float | None] = {"as_stated": None, "speed_0.1": 0.1}
#: rows of the printed table and of docs/results.md: key, label
ROWS = (
    ("initial_error_m", "error at t = 0 [m]"),
    ("first_step_error_m", "error after the first step [m]"),
    ("frac_later_below_0.05", "fraction of later steps with error < 0.05 m"),
    ("steady_sigma_per_axis_m", "steady-state sigma per axis, sqrt(tr P / 2) [m]"),
    ("steady_sqrt_trace_m", "steady-state sqrt(tr P) [m]"),
    ("frac_inside_3sigma", "fraction of steps inside the 3-sigma ellipse"),
    ("target_speed_mps", "target speed [m/s]"),
    ("duration_s", "duration [s]"),
    ("final_sensor_distance_m", "final sensor-target distance [m]"),
    ("outside_region_m", "farthest excursion outside [0,4] x [0,3] [m]"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from activesense.launch_scripts.common import add_output_arguments

    add_output_arguments(parser, "results/pioneer")
    parser.add_argument(
        "--trials", type=int, default=100, help="runs with fresh noise draws; 0 is the figure's"
    )
    parser.add_argument("--steps", type=int, default=60, help="time steps (60: 30 s at 0.5 s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw")


def _ellipse(ax, mean, cov, **kw) -> None:
    from activesense.estimation.metrics import ellipse_xy

    x, y = ellipse_xy(mean, cov, nsigma=3.0, n=60)
    ax.plot(np.append(x, x[0]), np.append(y, y[0]), **kw)


def _fig_setup(plt, cfg, path: Path) -> None:
    from activesense.experiments.pioneer import REGION

    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    ax.add_patch(
        plt.Rectangle((0, 0), REGION[0], REGION[1], fill=False, ls="--", color="0.5", lw=1)
    )
    x0 = np.asarray(cfg.x0)
    ax.plot(*x0[:2], "ks", ms=9, label="target x_T(0)")
    ax.annotate(
        "", xy=x0[:2] + 10 * x0[2:], xytext=x0[:2], arrowprops={"arrowstyle": "->", "lw": 1.2}
    )
    ax.plot(*np.asarray(cfg.x_hat0)[:2], "bx", ms=9, mew=2, label="estimate x_hat(0|0)")
    th = np.linspace(0, 2 * np.pi, 100)
    ax.plot(x0[0] + cfg.rho * np.cos(th), x0[1] + cfg.rho * np.sin(th), "k:", lw=0.8,
            label=f"rho = {cfg.rho:g} m")  # fmt: skip
    for i, p in enumerate(cfg.sensor_start):
        ax.plot(*p, "o", ms=9, color=f"C{i + 1}", label=f"sensor {i + 1} p_S{i + 1}(0)")
    ax.set_xlim(-1.2, REGION[0] + 0.3)
    ax.set_ylim(-1.2, REGION[1] + 0.3)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(
        "Fig. 3.16 (simulated): set-up, region ~4 m x 3 m (dashed), arrow: 10 s of x_T(0)'s "
        "velocity",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fig_trace(plt, data, path: Path) -> None:
    from activesense.experiments.pioneer import TEXT

    t = data["time"]
    tr = data["run"]["trace"]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.semilogy(t, tr, "r-", lw=1.6, label="tr(P_{k|k,11}), figure run")
    if data["trace"].shape[0] > 1:
        ax.semilogy(t, data["trace"].mean(axis=0), "k:", lw=1.2, label="mean over trials")
    level = 2 * TEXT["steady_sigma_per_axis_m"] ** 2
    ax.axhline(level, color="0.4", ls="--", lw=1, label="text: sigma 0.02 m per axis")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tr(P) [m^2]")
    right = ax.secondary_yaxis(
        "right", functions=(lambda v: np.sqrt(np.maximum(v, 1e-30) / 2), lambda s: 2 * s * s)
    )
    right.set_ylabel("sigma per axis, sqrt(tr P / 2) [m]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Fig. 3.17 (simulated): trace of the target's position covariance, GSR",
                 fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fig_error(plt, data, path: Path) -> None:
    from activesense.experiments.pioneer import ERROR_LEVEL

    t = data["time"]
    run = data["run"]
    err = run["estimate"] - run["target"]
    P = run["pos_cov"]
    lam = np.linalg.eigvalsh(P)[:, -1]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.4, 6.4), sharex=True)
    if data["error"].shape[0] > 1:
        lo, hi = np.percentile(data["error"], [5, 95], axis=0)
        a1.fill_between(t, lo, hi, color="0.85", label="5-95% over trials")
        a1.plot(t, np.median(data["error"], axis=0), "k:", lw=1, label="median over trials")
    a1.plot(t, run["error"], "r.-", lw=1.4, label="||p_T - p_hat||, figure run")
    a1.plot(t, 3 * np.sqrt(lam), "b--", lw=1, label="3 sqrt(lambda_max(P)) (3-sigma)")
    a1.axhline(ERROR_LEVEL, color="0.4", ls="-.", lw=1, label="0.05 m")
    a1.set_ylabel("error [m]")
    a1.set_ylim(0, max(0.3, float(run["error"].max()) * 1.05))
    a1.grid(True, alpha=0.3)
    a1.legend(fontsize=7)
    a1.set_title("Fig. 3.18 (simulated): estimation error, GSR", fontsize=9)
    for j, (name, c) in enumerate((("x", "C0"), ("y", "C1"))):
        s = 3 * np.sqrt(P[:, j, j])
        a2.plot(t, err[:, j], "-", color=c, lw=1.2, label=f"{name} error")
        a2.plot(t, s, "--", color=c, lw=0.8, label=f"+-3 sigma_{name}")
        a2.plot(t, -s, "--", color=c, lw=0.8)
    a2.set_ylim(-0.15, 0.15)
    a2.set_xlabel("time [s]")
    a2.set_ylabel("p_hat - p_T [m]")
    a2.grid(True, alpha=0.3)
    a2.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fig_trajectories(plt, data, path: Path) -> None:
    from activesense.experiments.pioneer import REGION

    run = data["run"]
    tgt, est, S, P = run["target"], run["estimate"], run["sensors"], run["pos_cov"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11.0, 4.8), width_ratios=(1.6, 1.0))
    for ax in (a1, a2):
        ax.plot(tgt[:, 0], tgt[:, 1], "k-", lw=1.6, label="target (true)")
        ax.plot(est[:, 0], est[:, 1], "b.--", lw=0.9, ms=3, label="target (estimate)")
    for i in range(S.shape[1]):
        a1.plot(S[:, i, 0], S[:, i, 1], "-", color=f"C{i + 1}", lw=1.4, label=f"sensor {i + 1}")
        a1.plot(*S[0, i], "o", color=f"C{i + 1}")
    a1.plot(*tgt[0], "ks")
    for k in range(1, tgt.shape[0], 5):
        _ellipse(a1, est[k], P[k], color="b", lw=0.6)
    a1.add_patch(
        plt.Rectangle((0, 0), REGION[0], REGION[1], fill=False, ls="--", color="0.6", lw=0.8)
    )
    a1.set_aspect("equal", adjustable="datalim")
    a1.grid(True, alpha=0.3)
    a1.legend(fontsize=7, loc="upper right")
    a1.set_xlabel("x [m]")
    a1.set_ylabel("y [m]")
    a1.set_title("Fig. 3.19 (simulated): trajectories, 3-sigma ellipses every 5 steps",
                 fontsize=9)  # fmt: skip
    last = range(max(1, tgt.shape[0] - 10), tgt.shape[0])
    for k in last:
        _ellipse(a2, est[k], P[k], color="b", lw=0.6)
    a2.plot(tgt[list(last), 0], tgt[list(last), 1], "k+", ms=7, label="true position")
    lo = np.min([tgt[list(last)].min(0), est[list(last)].min(0)], axis=0) - 0.06
    hi = np.max([tgt[list(last)].max(0), est[list(last)].max(0)], axis=0) + 0.06
    a2.set_xlim(lo[0], hi[0])
    a2.set_ylim(lo[1], hi[1])
    a2.set_aspect("equal", adjustable="box")
    a2.grid(True, alpha=0.3)
    a2.legend(fontsize=7)
    a2.set_xlabel("x [m]")
    a2.set_title("zoom: the last 10 steps, every 3-sigma ellipse", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def main(args: argparse.Namespace) -> int:
    from activesense.experiments.pioneer import pioneer_config, run_study, summary
    from activesense.launch_scripts.common import (
        dumps_json,
        out_dir,
        print_table,
        progress,
        pyplot,
        write_csv,
        write_json,
    )

    studies: dict[str, dict[str, Any]] = {}
    cfgs = {}
    for name, speed in VARIANTS.items():
        cfg = pioneer_config(speed, trials=args.trials, steps=args.steps, seed=args.seed)
        cfgs[name] = cfg
        studies[name] = run_study(
            cfg,
            progress=lambda it, total, n=name: progress(
                it, total, desc=f"pioneer {n}", quiet=args.quiet
            ),
        )
    out = out_dir(args.out)
    data, cfg = studies["as_stated"], cfgs["as_stated"]
    t, run = data["time"], data["run"]
    header = ["k", "time_s", "target_x", "target_y", "estimate_x", "estimate_y"]
    header += [f"sensor{i + 1}_{c}" for i in range(run["sensors"].shape[1]) for c in "xy"]
    header += ["P11", "P12", "P22", "trace", "sigma_per_axis", "error", "nees"]
    rows = []
    for k in range(t.size):
        P = run["pos_cov"][k]
        rows.append(
            [k, t[k], *run["target"][k], *run["estimate"][k], *run["sensors"][k].ravel()]
            + [P[0, 0], P[0, 1], P[1, 1], run["trace"][k], np.sqrt(run["trace"][k] / 2)]
            + [run["error"][k], run["nees"][k]]
        )
    write_csv(out / "series.csv", header, rows)
    e = data["error"]
    p5, p50, p95 = np.percentile(e, [5, 50, 95], axis=0)
    write_csv(
        out / "trials.csv",
        ["k", "time_s", "error_median", "error_p5", "error_p95", "trace_mean", "nees_mean"],
        [
            [k, t[k], p50[k], p5[k], p95[k], data["trace"][:, k].mean(), data["nees"][:, k].mean()]
            for k in range(t.size)
        ],
    )
    keys = [k for k, _ in ROWS]
    write_csv(
        out / "quoted_trials.csv",
        ["variant", "trial", *keys],
        [
            [name, i, *[q[k] if q[k] is not None else "" for k in keys]]
            for name, st in studies.items()
            for i, q in enumerate(st["quoted"])
        ],
    )
    plt = pyplot()
    _fig_setup(plt, cfg, out / "fig3_16_setup.png")
    _fig_trace(plt, data, out / "fig3_17_trace.png")
    _fig_error(plt, data, out / "fig3_18_error.png")
    _fig_trajectories(plt, data, out / "fig3_19_trajectories.png")
    summ = {
        "experiment": "pioneer",
        "section": "3.8",
        "config": {
            "trials": cfg.trials,
            "steps": cfg.steps,
            "seed": cfg.seed,
            "dt": cfg.dt,
            "q": cfg.q,
            "v_max": cfg.v_max,
            "rho": cfg.rho,
            "sensors": [[s.sigma_d, s.sigma_theta] for s in cfg.sensors],
            "x0": {n: list(c.x0) for n, c in cfgs.items()},
            "x_hat0": list(cfg.x_hat0),
            "sensor_start": [list(p) for p in cfg.sensor_start],
            "P0_diag (assumed)": list(cfg.P0_diag),
        },
        **{name: summary(st) for name, st in studies.items()},
    }
    write_json(out / "summary.json", summ)
    if args.json:
        print(dumps_json(summ))
    else:
        a, b = summ["as_stated"]["compare"], summ["speed_0.1"]["compare"]
        print_table(
            ["quantity", "text", "run 0", "median", "5-95%", "0.1 m/s: median"],
            [
                [
                    label,
                    _fmt(a[k]["text"]),
                    _fmt(a[k]["run0"]),
                    _fmt(a[k]["median"]),
                    f"{_fmt(a[k]['p5'])}-{_fmt(a[k]['p95'])}",
                    _fmt(b[k]["median"]),
                ]
                for k, label in ROWS
            ],
        )
        c = summ["as_stated"].get("consistency")
        if c:
            print(
                f"position NEES over {c['runs']} trials: mean {c['mean']:.3f} (2 if consistent),"
                f" {100 * c['inside']:.0f}% of steps inside the 95% bounds "
                f"[{c['lo']:.3f}, {c['hi']:.3f}]"
            )
        print(f"wrote {out}/ (fig3_16..19 *.png, *.csv, summary.json)", file=sys.stderr)
    return 0
