"""``activesense experiment multistep``: Section 4.5, Tables 4.1-4.2 and Figures 4.3-4.9.

Runs GSR (Algorithm 4 from one start, the previous plan shifted), OSA (Chapter 3's one-step
solver) and GBES (K <= 3) for K = 2..8 at q = 1 (Table 4.1) and q = 1e-6 (Table 4.2), 50 trials
x 150 steps by default, on both cores (one process per core, deterministic per-trial seeds: the
numbers do not depend on --workers), plus the K = 3, q = 1e-6 runs without the variance
inflation of Eq. (4.12) (Figures 4.3-4.4). ``--methods ... GSR-multistart`` adds the 8-start
variant. Prints and records, per method, the RMS error with its 95 % bootstrap interval over the
trials, the average position NEES and per-trial diagnostics (closest approach to the true
target, final error, sensor-target distance), each row against the dissertation's (cells within
25 %, the methods' order, whether the trials decide it: :func:`~activesense.experiments.
multistep.bootstrap_rms`), and the Figure 4.9 check of the start circle (the figure's axes
against our trajectories' ranges). ``--p0`` sets P(0|0), which the text does not give. Writes
CSV, PNG and JSON into --out (results/multistep/).
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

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

#: (figure numbers, K, inflate, methods, what) of Figures 4.3-4.8, all at the smallest q
FIGURES = (
    ((4.3, 4.4), 3, False, ("GBES", "GSR", "OSA"), "K = 3, no inflation"),
    ((4.5, 4.6), 3, True, ("GBES", "GSR", "OSA"), "K = 3, inflation (4.12)"),
    ((4.7, 4.8), 5, True, ("GSR", "OSA"), "K = 5, inflation (4.12)"),
)

ALL_METHODS = ("GBES", "GSR", "GSR-multistart", "OSA")
#: the columns of the tables, in the dissertation's order (GSR-multistart only if run)
TABLE_METHODS = ("GBES", "GSR", "OSA", "GSR-multistart")
#: Figure 4.9 shows the first 50 steps
FIG49_STEPS = 50
#: a trial "came close" when the sensor measured within this of the TRUE target [m]
CLOSE = 0.3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_output_arguments(parser, "results/multistep")
    parser.add_argument("--trials", type=int, default=50, help="Monte Carlo trials per row")
    parser.add_argument("--steps", type=int, default=150, help="time steps per trial")
    parser.add_argument("--ks", type=int, nargs="+", default=list(range(2, 9)), help="horizons")
    parser.add_argument("--qs", type=float, nargs="+", default=[1.0, 1e-6], help="q values")
    parser.add_argument("--gbes-max-k", type=int, default=3, help="largest K for GBES")
    parser.add_argument("--no-figures", action="store_true", help="skip Figures 4.3-4.8 runs")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes")
    parser.add_argument("--seed", type=int, default=0, help="base seed")
    parser.add_argument(
        "--methods",
        nargs="+",
        choices=list(ALL_METHODS),
        default=["GBES", "GSR", "OSA"],
        help="strategies to run (GSR-multistart: the 8-start variant, off by default)",
    )
    parser.add_argument(
        "--gsr-starts", type=int, default=8, help="initial guesses of GSR-multistart"
    )
    parser.add_argument(
        "--no-warm-start",
        action="store_true",
        help="GSR from Algorithm 4's p_k = c_bar_0 every step, not from the previous plan",
    )
    parser.add_argument(
        "--rho-sigmas",
        type=float,
        default=3.0,
        help="minimum distance rho + this many predicted position sigmas (0: Eq. 4.14 as is)",
    )
    parser.add_argument(
        "--sensor-center",
        type=float,
        nargs=2,
        default=None,
        help="centre of the start circle (default: 20 m ahead of the target, (-16, 12))",
    )
    parser.add_argument(
        "--p0",
        type=float,
        nargs=4,
        default=None,
        metavar=("PX", "PY", "VX", "VY"),
        help="diagonal of P(0|0), which the text does not give (default 4 4 100 100)",
    )
    parser.add_argument(
        "--bootstrap",
        type=int,
        default=2000,
        help="bootstrap resamples of each row's trials for its 95%% intervals (0: none)",
    )


def _box(*trajs: np.ndarray) -> list[float]:
    pts = np.vstack([t[: FIG49_STEPS + 1] for t in trajs])
    return [
        float(pts[:, 0].min()),
        float(pts[:, 0].max()),
        float(pts[:, 1].min()),
        float(pts[:, 1].max()),
    ]


def _work(task):
    """One trial in a worker process: key, trial, per-step series, diagnostics, trajectory."""
    from activesense.experiments import multistep as ex

    (q, K, method, inflate, trial, steps, seed, center, starts, warm, rho_sigmas, p0) = task
    setup = ex.MultistepSetup(
        q=q,
        steps=steps,
        sensor_center=center,
        gsr_starts=starts,
        warm_start=warm,
        rho_sigmas=rho_sigmas,
        **({} if p0 is None else {"P0_diag": p0}),
    )
    rng = np.random.default_rng(ex.trial_seed(seed, q, K, trial))
    t0 = time.perf_counter()
    res = ex.run_trial(setup, method, K, inflate, rng)
    dt = time.perf_counter() - t0
    traj = (res.sensor, res.truth, res.estimate, res.pos_cov) if trial == 0 else None
    diag = {
        "trial": trial,
        "rms_over_steps": float(np.sqrt(np.mean(res.errors**2))),
        "final_error": float(res.errors[-1]),
        "max_error": float(res.errors.max()),
        "mean_nees": float(res.nees.mean()),
        "min_true_distance": float(res.true_distance.min()),
        "median_true_distance": float(np.median(res.true_distance)),
        "final_true_distance": float(res.true_distance[-1]),
        "steps_within_0.3m": int(np.sum(res.true_distance < CLOSE)),
        "box_first_50": _box(res.sensor, res.truth),
        "sensor_start": [float(v) for v in res.sensor[0]],
    }
    key = (q, K, method, inflate)
    return key, trial, res.errors, res.traces, res.nees, diag, traj, dt


def _keys(args) -> list[tuple]:
    keys = []
    for q in args.qs:
        for K in args.ks:
            keys.append((q, K, "GSR", True))
            keys.append((q, K, "GSR-multistart", True))
            keys.append((q, K, "OSA", False))
            if K <= args.gbes_max_k:
                keys.append((q, K, "GBES", True))
    if not args.no_figures:
        qf = min(args.qs)
        for _, K, inflate, methods, _ in FIGURES:
            for m in methods:
                key = (qf, K, m, inflate if m != "OSA" else False)
                if key not in keys:
                    keys.append(key)
    keys = [k for k in keys if k[2] in args.methods]
    # rough relative cost, to schedule the big ones first
    cost = {"GBES": 40.0, "GSR": 1.0, "GSR-multistart": 8.0, "OSA": 0.1}
    keys.sort(
        key=lambda k: -cost[k[2]] * (k[1] if k[2] != "OSA" else 1) ** (3 if k[2] == "GBES" else 1)
    )
    return keys


def _tasks(args) -> list[tuple]:
    center = None if args.sensor_center is None else tuple(args.sensor_center)
    return [
        (
            q,
            K,
            m,
            inf,
            j,
            args.steps,
            args.seed,
            center,
            args.gsr_starts,
            not args.no_warm_start,
            args.rho_sigmas,
            None if args.p0 is None else tuple(args.p0),
        )
        for (q, K, m, inf) in _keys(args)
        for j in range(args.trials)
    ]


def run(args: argparse.Namespace) -> dict:
    from activesense.experiments import multistep as ex

    tasks = _tasks(args)
    series: dict = {"E": {}, "T": {}, "N": {}, "D": {}}
    trajs: dict = {}
    cpu: dict = {}

    def take(out) -> None:
        key, j, e, tr, nees, diag, traj, dt = out
        for name, val in (("E", e), ("T", tr), ("N", nees), ("D", diag)):
            series[name].setdefault(key, {})[j] = val
        cpu[key] = cpu.get(key, 0.0) + dt
        if traj is not None:
            trajs[key] = traj

    if args.workers > 1:
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            futs = [pool.submit(_work, t) for t in tasks]
            for fut in progress(
                as_completed(futs), total=len(futs), desc="multistep", quiet=args.quiet
            ):
                take(fut.result())
    else:
        for t in progress(tasks, desc="multistep", quiet=args.quiet):
            take(_work(t))
    E = {k: np.array([v[j] for j in sorted(v)]) for k, v in series["E"].items()}
    T = {k: np.array([v[j] for j in sorted(v)]) for k, v in series["T"].items()}
    N = {k: np.array([v[j] for j in sorted(v)]) for k, v in series["N"].items()}
    D = {k: [v[j] for j in sorted(v)] for k, v in series["D"].items()}
    rms = {k: ex.rms_error(e) for k, e in E.items()}
    nees = {k: ex.nees_summary(n) for k, n in N.items()}
    tables = {}
    for q in args.qs:
        rows = []
        for K in args.ks:
            diss = ex.DISSERTATION_TABLES.get(q, {}).get(K, (None, None, None))
            row: dict = {"K": K}
            for m in TABLE_METHODS:
                key = (q, K, m, m != "OSA")
                row[m] = rms.get(key)
                row[f"{m}_nees"] = nees[key]["mean"] if key in nees else None
            row.update(diss_GBES=diss[0], diss_GSR=diss[1], diss_OSA=diss[2])
            row.update(_row_statistics(row, q, K, E, args.bootstrap, args.seed))
            rows.append(row)
        tables[q] = rows
    return {
        "E": E,
        "T": T,
        "N": N,
        "D": D,
        "rms": rms,
        "nees": nees,
        "tables": tables,
        "trajs": trajs,
        "cpu": cpu,
    }


#: the methods of the dissertation's tables, whose order within a row is compared
DISS_METHODS = ("GBES", "GSR", "OSA")
#: a cell "matches" within this relative distance of the dissertation's
CELL_TOLERANCE = 0.25


def _row_statistics(row: dict, q: float, K: int, E: dict, n_boot: int, seed: int) -> dict:
    """A row's comparison with the dissertation: cells within 25 %, the orders of the methods
    (ours, theirs), and with ``n_boot`` resamples the cells' 95 % bootstrap intervals and
    whether the trials decide each adjacent pair of our order (paired intervals of the
    difference that exclude 0) and of theirs (the dissertation's gap, relative to its row's
    mean, against our paired interval's half-width relative to ours)."""
    from activesense.experiments import multistep as ex

    out: dict = {}
    ours = {m: row[m] for m in DISS_METHODS if row.get(m) is not None}
    diss = {m: row[f"diss_{m}"] for m in ours if row.get(f"diss_{m}") is not None}
    for m in ours:
        d = diss.get(m)
        out[f"{m}_within_25"] = None if d is None else abs(ours[m] / d - 1.0) <= CELL_TOLERANCE
    order, dorder = ex.row_order(ours), ex.row_order(diss)
    out["order"] = " < ".join(order)
    out["diss_order"] = " < ".join(dorder)
    out["order_matches"] = order == dorder if len(ours) > 1 and set(diss) == set(ours) else None
    if n_boot and ours:
        errs = {m: E[(q, K, m, m != "OSA")] for m in ours}
        b = ex.bootstrap_rms(errs, n_boot=n_boot, seed=seed + K)
        for m, (lo, hi) in b["ci"].items():
            out[f"{m}_lo"], out[f"{m}_hi"] = lo, hi
        pairs = list(zip(order, order[1:], strict=False))
        out["order_decided"] = all(b["resolved"][p] for p in pairs) if pairs else None
        # the dissertation's adjacent gaps, against what 50 trials like ours can tell apart
        gaps = []
        for x, y in zip(dorder, dorder[1:], strict=False):
            lo, hi = b["diff"][(x, y)]
            gap = (diss[y] - diss[x]) / np.mean(list(diss.values()))
            gaps.append((float(gap), 0.5 * (hi - lo) / float(np.mean(list(ours.values())))))
        out["diss_gaps_rel"] = [g for g, _ in gaps]
        out["our_halfwidths_rel"] = [w for _, w in gaps]
        out["diss_order_resolvable"] = all(g > w for g, w in gaps) if gaps else None
    return out


def _fmt(v):
    return "N/A" if v is None else f"{v:.4f}"


def _key_name(k) -> str:
    return f"q={k[0]:g} K={k[1]} {k[2]} inflate={k[3]}"


def figure_4_9_check(res: dict, args, centre: tuple[float, float]) -> dict:
    """Figure 4.9's axis ranges against the first 50 steps of our K = 5 trajectories.

    For trial 0 (the plotted one) and over all trials: the bounding box of the sensor's and the
    true target's positions, and whether it lies in the figure's axes. (The estimate is left
    out: it starts at x_hat_T(0|0) = (2, -2), outside Figure 4.9(a)'s own axes, so the figure
    cannot show its first points either.)
    """
    from activesense.experiments import multistep as ex

    qf = min(args.qs)
    out: dict = {
        "centre": list(centre),
        "radius": 5.0,
        "circle_x_range": [centre[0] - 5.0, centre[0] + 5.0],
        "circle_y_range": [centre[1] - 5.0, centre[1] + 5.0],
        "old_centre_12_16_x_min": 7.0,
        "methods": {},
    }
    for m, ((x0, x1), (y0, y1)) in ex.FIGURE_4_9_AXES.items():
        key = (qf, 5, m, m != "OSA")
        if key not in res["D"]:
            continue
        boxes = np.array([d["box_first_50"] for d in res["D"][key]])
        inside = (
            (boxes[:, 0] >= x0) & (boxes[:, 1] <= x1) & (boxes[:, 2] >= y0) & (boxes[:, 3] <= y1)
        )
        out["methods"][m] = {
            "figure_axes": [x0, x1, y0, y1],
            "trial0_box": boxes[0].tolist(),
            "trial0_inside": bool(inside[0]),
            "all_trials_box": [
                float(boxes[:, 0].min()),
                float(boxes[:, 1].max()),
                float(boxes[:, 2].min()),
                float(boxes[:, 3].max()),
            ],
            "fraction_of_trials_inside": float(inside.mean()),
        }
    # the circle alone must fit every figure's axes for any start to be shown
    out["circle_fits_axes"] = {
        m: bool(
            centre[0] - 5.0 >= x0
            and centre[0] + 5.0 <= x1
            and centre[1] - 5.0 >= y0
            and centre[1] + 5.0 <= y1
        )
        for m, ((x0, x1), (y0, y1)) in ex.FIGURE_4_9_AXES.items()
    }
    return out


def _ellipse(ax, mean, cov, nsig=3.0, **kw) -> None:
    from activesense.estimation.metrics import ellipse_xy

    x, y = ellipse_xy(mean, cov, nsigma=nsig, n=60)
    ax.plot(np.append(x, x[0]), np.append(y, y[0]), **kw)


def _plot_fig_4_9(plt, res, args, out) -> None:
    from activesense.experiments import multistep as ex

    qf = min(args.qs)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, m in zip(axes, ("GSR", "OSA"), strict=True):
        k = (qf, 5, m, m == "GSR")
        if k not in res["trajs"]:
            continue
        s, t, e, P = res["trajs"][k]
        n = min(FIG49_STEPS, len(s) - 1) + 1
        ax.plot(t[:n, 0], t[:n, 1], "b-", label="target true")
        ax.plot(e[:n, 0], e[:n, 1], "k:", label="target est.")
        ax.plot(s[:n, 0], s[:n, 1], "r--", label="sensor")
        for i in range(0, n, 5):
            _ellipse(ax, e[i], P[i], color="g", lw=0.7, label="3-sigma" if i == 0 else None)
        (x0, x1), (y0, y1) = ex.FIGURE_4_9_AXES[m]
        ax.plot(
            [x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="0.6", lw=0.8, label="Fig. 4.9's axes"
        )
        ax.set_title(f"{m}, K = 5, q = {qf:g}, trial 0, first {n - 1} steps")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig_4_9.png", dpi=120)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    from activesense.experiments import multistep as ex

    t0 = time.perf_counter()
    res = run(args)
    wall = time.perf_counter() - t0
    out = out_dir(args.out)
    centre = (
        ex.start_circle_centre(ex.MultistepSetup().x0)
        if args.sensor_center is None
        else (float(args.sensor_center[0]), float(args.sensor_center[1]))
    )
    summary: dict = {
        "trials": args.trials,
        "steps": args.steps,
        "seed": args.seed,
        "sensor_center": list(centre),
        "gsr": "Algorithm 4, one start: "
        + ("c_bar_0 every step" if args.no_warm_start else "the previous plan shifted"),
        "gsr_multistart_starts": args.gsr_starts,
        "rho_sigmas": args.rho_sigmas,
        "P0_diag": list(args.p0) if args.p0 is not None else list(ex.MultistepSetup().P0_diag),
        "bootstrap": args.bootstrap,
        "methods": args.methods,
        "wall_s": wall,
        "tables": {},
        "nees": {_key_name(k): v for k, v in res["nees"].items()},
        "rms": {_key_name(k): v for k, v in res["rms"].items()},
        "cpu_s": {_key_name(k): v for k, v in res["cpu"].items()},
        "per_trial": {_key_name(k): v for k, v in res["D"].items()},
    }
    cols = [m for m in TABLE_METHODS if m in args.methods]
    dcols = [m for m in DISS_METHODS if m in args.methods]
    header = ["K", *cols, *[f"{m}_nees" for m in cols], "diss_GBES", "diss_GSR", "diss_OSA"]
    header += [f"{m}_within_25" for m in dcols] + ["order", "diss_order", "order_matches"]
    if args.bootstrap:
        header += [f"{m}_{b}" for m in dcols for b in ("lo", "hi")]
        header += ["order_decided", "diss_order_resolvable"]
    tally = {"cells": 0, "cells_within_25": 0, "rows": 0, "orders_match": 0,
             "orders_decided": 0, "diss_orders_resolvable": 0}  # fmt: skip
    for q, rows in res["tables"].items():
        name = {1.0: "table_4_1", 1e-6: "table_4_2"}.get(q, f"table_q{q:g}")
        write_csv(out / f"{name}.csv", header, [[r.get(h) for h in header] for r in rows])
        summary["tables"][f"q={q:g}"] = rows
        for r in rows:
            within = [r[f"{m}_within_25"] for m in dcols if r.get(f"{m}_within_25") is not None]
            tally["cells"] += len(within)
            tally["cells_within_25"] += sum(within)
            if r.get("order_matches") is not None:
                tally["rows"] += 1
                tally["orders_match"] += bool(r["order_matches"])
                tally["orders_decided"] += bool(r.get("order_decided"))
                tally["diss_orders_resolvable"] += bool(r.get("diss_order_resolvable"))
        if not args.json:
            print(f"\n{name} (q = {q:g}): RMS target position error (m), ours | dissertation;")
            print("  mean position NEES (2 if consistent)")
            print_table(
                ["K", *cols, "| GBES", "GSR", "OSA", "|", *[f"NEES {m}" for m in cols]],
                [
                    [
                        r["K"],
                        *[_fmt(r[m]) for m in cols],
                        "| " + _fmt(r["diss_GBES"]),
                        _fmt(r["diss_GSR"]),
                        _fmt(r["diss_OSA"]),
                        "|",
                        *[
                            "N/A" if r[f"{m}_nees"] is None else f"{r[f'{m}_nees']:.2f}"
                            for m in cols
                        ],
                    ]
                    for r in rows
                ],
            )
    summary["comparison"] = tally
    if not args.json and args.bootstrap:
        print(
            f"\nagainst the dissertation (95% bootstrap intervals over the {args.trials} trials, "
            f"{args.bootstrap} resamples; 'decided': every adjacent pair of our order differs "
            "beyond its paired interval; 'resolvable': every gap of the dissertation's order, "
            "relative to its row, exceeds our paired interval's relative half-width)"
        )
        for q, rows in res["tables"].items():
            print_table(
                [
                    "q",
                    "K",
                    *[f"{m} [95%]" for m in dcols],
                    "ours",
                    "dissertation",
                    "same",
                    "decided",
                    "resolvable",
                ],  # fmt: skip
                [
                    [
                        f"{q:g}",
                        r["K"],
                        *[
                            "N/A"
                            if r.get(m) is None
                            else f"{r[m]:.3f} [{r[f'{m}_lo']:.3f}, {r[f'{m}_hi']:.3f}]"
                            + ("" if r.get(f"{m}_within_25") in (True, None) else " x")
                            for m in dcols
                        ],
                        r["order"],
                        r["diss_order"],
                        r["order_matches"],
                        r.get("order_decided"),
                        r.get("diss_order_resolvable"),
                    ]
                    for r in rows
                ],
            )
    if not args.json:
        t = tally
        print(
            f"\ncells within 25% of the dissertation: {t['cells_within_25']} of {t['cells']}; "
            f"rows in its order: {t['orders_match']} of {t['rows']}"
            + (
                f"; our order decided by the trials: {t['orders_decided']} of {t['rows']}; "
                f"its order resolvable by as many trials: {t['diss_orders_resolvable']} of "
                f"{t['rows']}"
                if args.bootstrap
                else ""
            )
        )
    # per-trial diagnostics: which trials came close to the TRUE target, and diverged
    diag_rows = []
    for k, ds in sorted(res["D"].items(), key=lambda kv: _key_name(kv[0])):
        for d in ds:
            diag_rows.append(
                [
                    k[0],
                    k[1],
                    k[2],
                    k[3],
                    d["trial"],
                    d["rms_over_steps"],
                    d["final_error"],
                    d["max_error"],
                    d["mean_nees"],
                    d["min_true_distance"],
                    d["steps_within_0.3m"],
                    d["median_true_distance"],
                    d["final_true_distance"],
                ]
            )
    write_csv(
        out / "per_trial.csv",
        [
            "q",
            "K",
            "method",
            "inflate",
            "trial",
            "rms_over_steps",
            "final_error",
            "max_error",
            "mean_nees",
            "min_true_distance",
            "steps_within_0.3m",
            "median_true_distance",
            "final_true_distance",
        ],
        diag_rows,
    )
    worst = []
    for k, ds in res["D"].items():
        close = sum(1 for d in ds if d["steps_within_0.3m"] > 0)
        bad = max(ds, key=lambda d: d["rms_over_steps"])
        worst.append(
            (
                _key_name(k),
                close,
                bad["trial"],
                bad["rms_over_steps"],
                min(d["min_true_distance"] for d in ds),
            )
        )
    summary["closest_approach"] = {
        w[0]: {
            "trials_within_0.3m": w[1],
            "worst_trial": w[2],
            "worst_rms": w[3],
            "min_true_distance": w[4],
        }
        for w in worst
    }
    if not args.json:
        print(
            f"\nper-trial diagnostics (trials that measured within {CLOSE} m of the TRUE "
            "target; the worst trial):"
        )
        print_table(
            ["row", "trials < 0.3 m", "worst trial", "its RMS (m)", "closest (m)"],
            [[w[0], w[1], w[2], f"{w[3]:.3f}", f"{w[4]:.2f}"] for w in sorted(worst)],
        )
    if not args.no_figures:
        plt = pyplot()
        qf = min(args.qs)
        for figs, K, inflate, methods, what in FIGURES:
            keys = {m: (qf, K, m, inflate if m != "OSA" else False) for m in methods}
            keys = {m: k for m, k in keys.items() if k in res["E"]}
            steps = np.arange(1, args.steps + 1)
            columns, hdr = [steps], ["step"]
            for m, k in keys.items():
                columns += [
                    res["T"][k].mean(axis=0),
                    res["E"][k].mean(axis=0),
                    res["N"][k].mean(axis=0),
                ]
                hdr += [f"{m}_trace", f"{m}_error", f"{m}_nees"]
            stem = f"fig_{figs[0]:.1f}_{figs[1]:.1f}".replace(".", "_")
            write_csv(out / f"{stem}.csv", hdr, np.column_stack(columns).tolist())
            for fig_no, which, label in (
                (figs[0], "T", "average trace of position covariance (m$^2$)"),
                (figs[1], "E", "average position error norm (m)"),
            ):
                fig, ax = plt.subplots(figsize=(6, 4))
                for m, k in keys.items():
                    ax.plot(steps, res[which][k].mean(axis=0), label=m)
                ax.set_xlabel("time step")
                ax.set_ylabel(label)
                if which == "T":
                    ax.set_yscale("log")
                ax.set_title(f"Figure {fig_no}: {what}, q = {qf:g}, {args.trials} trials")
                ax.legend()
                fig.tight_layout()
                fig.savefig(out / (f"fig_{fig_no:.1f}".replace(".", "_") + ".png"), dpi=120)
                plt.close(fig)
        _plot_fig_4_9(plt, res, args, out)
        check = figure_4_9_check(res, args, centre)
        summary["figure_4_9_check"] = check
        if not args.json:
            c = check["centre"]
            print(
                f"\nFigure 4.9 check: start circle centre ({c[0]:g}, {c[1]:g}), radius 5: "
                f"x {check['circle_x_range']}, y {check['circle_y_range']} "
                f"(fits the axes: {check['circle_fits_axes']}; the old centre [12, 16] has "
                "x >= 7, outside both)"
            )
            for m, v in check["methods"].items():
                print(
                    f"  {m}: figure axes x {v['figure_axes'][:2]}, y {v['figure_axes'][2:]}; "
                    f"trial 0 first 50 steps x [{v['trial0_box'][0]:.1f}, "
                    f"{v['trial0_box'][1]:.1f}], y [{v['trial0_box'][2]:.1f}, "
                    f"{v['trial0_box'][3]:.1f}] (inside: {v['trial0_inside']}); "
                    f"{100 * v['fraction_of_trials_inside']:.0f}% of trials inside"
                )
    write_json(out / "multistep.json", summary)
    if args.json:
        print(dumps_json(summary))
    else:
        print(
            f"\n{wall:.0f} s wall; wrote {out}/table_4_*.csv, per_trial.csv, fig_4_*.png/.csv, "
            "multistep.json"
        )
    return 0
