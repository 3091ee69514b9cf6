"""``activesense experiment multistep``: Section 4.5, Tables 4.1-4.2 and Figures 4.3-4.8.

Runs GSR (Algorithm 4), OSA (Chapter 3's one-step solver) and GBES (K <= 3) for K = 2..8 at
q = 1 (Table 4.1) and q = 1e-6 (Table 4.2), 50 trials x 150 steps by default, on both cores
(one process per core, deterministic per-trial seeds: the numbers do not depend on --workers),
plus the K = 3, q = 1e-6 runs without the variance inflation of Eq. (4.12) (Figures 4.3-4.4).
Writes CSV, PNG and JSON into --out (results/multistep/).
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
        choices=["GBES", "GSR", "OSA"],
        default=["GBES", "GSR", "OSA"],
        help="strategies to run",
    )
    parser.add_argument(
        "--gsr-starts", type=int, default=8, help="GSR initial guesses (1: Algorithm 4 alone)"
    )
    parser.add_argument(
        "--sensor-center",
        type=float,
        nargs=2,
        default=[12.0, 16.0],
        help="centre of the sensor's start circle (assumed; the dissertation only says ~20 m)",
    )


def _work(task):
    """One trial in a worker process: (key, trial, errors, traces, trajectory or None)."""
    from activesense.experiments import multistep as ex

    (q, K, method, inflate, trial, steps, seed, center, starts) = task
    setup = ex.MultistepSetup(q=q, steps=steps, sensor_center=center, gsr_starts=starts)
    rng = np.random.default_rng(ex.trial_seed(seed, q, K, trial))
    t0 = time.perf_counter()
    res = ex.run_trial(setup, method, K, inflate, rng)
    dt = time.perf_counter() - t0
    traj = (res.sensor, res.truth, res.estimate) if trial == 0 else None
    return (q, K, method, inflate), trial, res.errors, res.traces, traj, dt


def _tasks(args) -> list[tuple]:
    center = tuple(args.sensor_center)
    keys = []
    for q in args.qs:
        for K in args.ks:
            keys.append((q, K, "GSR", True))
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
    cost = {"GBES": 40.0, "GSR": 1.0, "OSA": 0.1}  # rough relative cost, to schedule big first
    keys.sort(
        key=lambda k: -cost[k[2]] * (k[1] if k[2] != "OSA" else 1) ** (3 if k[2] == "GBES" else 1)
    )
    return [
        (q, K, m, inf, j, args.steps, args.seed, center, args.gsr_starts)
        for (q, K, m, inf) in keys
        for j in range(args.trials)
    ]


def run(args: argparse.Namespace) -> dict:
    from activesense.experiments import multistep as ex

    tasks = _tasks(args)
    errors: dict = {}
    traces: dict = {}
    trajs: dict = {}
    cpu: dict = {}
    if args.workers > 1:
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            futs = [pool.submit(_work, t) for t in tasks]
            for fut in progress(
                as_completed(futs), total=len(futs), desc="multistep", quiet=args.quiet
            ):
                key, j, e, tr, traj, dt = fut.result()
                errors.setdefault(key, {})[j] = e
                traces.setdefault(key, {})[j] = tr
                cpu[key] = cpu.get(key, 0.0) + dt
                if traj is not None:
                    trajs[key] = traj
    else:
        for t in progress(tasks, desc="multistep", quiet=args.quiet):
            key, j, e, tr, traj, dt = _work(t)
            errors.setdefault(key, {})[j] = e
            traces.setdefault(key, {})[j] = tr
            cpu[key] = cpu.get(key, 0.0) + dt
            if traj is not None:
                trajs[key] = traj
    E = {k: np.array([v[j] for j in sorted(v)]) for k, v in errors.items()}
    T = {k: np.array([v[j] for j in sorted(v)]) for k, v in traces.items()}
    rms = {k: ex.rms_error(e) for k, e in E.items()}
    tables = {}
    for q in args.qs:
        rows = []
        for K in args.ks:
            diss = ex.DISSERTATION_TABLES.get(q, {}).get(K, (None, None, None))
            rows.append(
                {
                    "K": K,
                    "GBES": rms.get((q, K, "GBES", True)),
                    "GSR": rms.get((q, K, "GSR", True)),
                    "OSA": rms.get((q, K, "OSA", False)),
                    "diss_GBES": diss[0],
                    "diss_GSR": diss[1],
                    "diss_OSA": diss[2],
                }
            )
        tables[q] = rows
    return {"E": E, "T": T, "rms": rms, "tables": tables, "trajs": trajs, "cpu": cpu}


def _fmt(v):
    return "N/A" if v is None else f"{v:.4f}"


def main(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    res = run(args)
    wall = time.perf_counter() - t0
    out = out_dir(args.out)
    summary = {
        "trials": args.trials,
        "steps": args.steps,
        "seed": args.seed,
        "sensor_center": args.sensor_center,
        "gsr_starts": args.gsr_starts,
        "methods": args.methods,
        "wall_s": wall,
        "tables": {},
        "cpu_s": {f"q={k[0]:g} K={k[1]} {k[2]} inflate={k[3]}": v for k, v in res["cpu"].items()},
    }
    header = ["K", "GBES", "GSR", "OSA", "diss_GBES", "diss_GSR", "diss_OSA"]
    for q, rows in res["tables"].items():
        name = {1.0: "table_4_1", 1e-6: "table_4_2"}.get(q, f"table_q{q:g}")
        write_csv(out / f"{name}.csv", header, [[r[h] for h in header] for r in rows])
        summary["tables"][f"q={q:g}"] = rows
        if not args.json:
            print(f"\n{name} (q = {q:g}): RMS target position error (m), ours | dissertation")
            print_table(
                ["K", "GBES", "GSR", "OSA", "| GBES", "GSR", "OSA"],
                [
                    [
                        r["K"],
                        _fmt(r["GBES"]),
                        _fmt(r["GSR"]),
                        _fmt(r["OSA"]),
                        "| " + _fmt(r["diss_GBES"]),
                        _fmt(r["diss_GSR"]),
                        _fmt(r["diss_OSA"]),
                    ]
                    for r in rows
                ],
            )
    if not args.no_figures:
        plt = pyplot()
        qf = min(args.qs)
        for figs, K, inflate, methods, what in FIGURES:
            keys = {m: (qf, K, m, inflate if m != "OSA" else False) for m in methods}
            keys = {m: k for m, k in keys.items() if k in res["E"]}
            steps = np.arange(1, args.steps + 1)
            cols, hdr = [steps], ["step"]
            for m, k in keys.items():
                cols += [res["T"][k].mean(axis=0), res["E"][k].mean(axis=0)]
                hdr += [f"{m}_trace", f"{m}_error"]
            stem = f"fig_{figs[0]:.1f}_{figs[1]:.1f}".replace(".", "_")
            write_csv(out / f"{stem}.csv", hdr, np.column_stack(cols).tolist())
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
        # a Figure 4.9-like view of trial 0 (K = 5, GSR and OSA)
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
        for ax, m in zip(axes, ("GSR", "OSA"), strict=True):
            k = (qf, 5, m, m == "GSR")
            if k not in res["trajs"]:
                continue
            s, t, e = res["trajs"][k]
            n = min(50, len(s) - 1) + 1
            ax.plot(t[:n, 0], t[:n, 1], "b-", label="target true")
            ax.plot(e[:n, 0], e[:n, 1], "k:", label="target est.")
            ax.plot(s[:n, 0], s[:n, 1], "r--", label="sensor")
            ax.set_title(f"{m}, K = 5, q = {qf:g}, first {n - 1} steps")
            ax.axis("equal")
            ax.legend()
        fig.tight_layout()
        fig.savefig(out / "fig_4_9.png", dpi=120)
        plt.close(fig)
    write_json(out / "multistep.json", summary)
    if args.json:
        print(dumps_json(summary))
    else:
        print(f"\n{wall:.0f} s wall; wrote {out}/table_4_*.csv, fig_4_*.png/.csv, multistep.json")
    return 0
