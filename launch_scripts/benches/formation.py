"""``activesense bench formation``: RAM against grid search (GBS) in one run.

The priors are those RAM meets in the Section 2.5 set-up (one short RAM trial, every step's
slot-approximated prior) plus random ones. GBS gets the coarsest grid (cells per diameter,
doubling) whose objective is within --tolerance (0.1 %) of RAM's on every prior; then both are
timed on the same priors (median over repeats) and the ratio is printed. ``ram`` is the compiled
kernel (formation/_kernel.py); its numpy reference is timed too, and the largest relative gap
of the kernel's objective over the reference's is reported (<= 0: never worse). The machine is
shared: quote medians and the ratio, not single runs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from activesense.experiments.formation import FormationConfig, run_trial
from activesense.formation import gbs, objective, ram
from activesense.formation.solvers import _ram_numpy
from activesense.launch_scripts.common import (
    add_output_arguments,
    dumps_json,
    out_dir,
    print_table,
    progress,
    write_csv,
    write_json,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_output_arguments(parser, "results/formation/bench")
    parser.add_argument("--priors", type=int, default=20, help="random priors besides the trial's")
    parser.add_argument("--repeats", type=int, default=21, help="timing repeats (median)")
    parser.add_argument("--tolerance", type=float, default=1e-3, help="GBS gap to RAM, relative")
    parser.add_argument("--seed", type=int, default=0)


def _priors(n_random: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Priors from a short RAM trial of Section 2.5 plus random ones."""
    cfg = FormationConfig(steps=20, trials=1, strategies=("RAM",))
    from activesense.formation import FollowerNoise, apply_command, rotate_then_translate

    draws = {
        "x0": np.array([-1.0, 2.0, 0.0]),
        "vw": rng.normal(size=(cfg.steps, 2, 2)) * [cfg.sigma_v, cfg.sigma_w],
        "beta": rng.normal(size=cfg.steps) * cfg.sigma_beta,
    }
    hist = run_trial(cfg, "RAM", draws, rng)
    priors = []
    noise = FollowerNoise(cfg.sigma_v, cfg.sigma_w)
    for k in range(0, cfg.steps, 2):
        x = hist["est"][k]
        P = np.diag(cfg.P_init) if k == 0 else None
        if P is None:
            # rebuild a full covariance consistent with the logged position block
            P = np.diag([*np.diag(hist["cov"][k]), cfg.P_init[2]])
            P[:2, :2] = hist["cov"][k]
        _, Ps = apply_command(x, P, rotate_then_translate(x, (-1.0, 2.0), (1.0, 0.0), 0.05),
                              (1.0, 0.0), noise)  # fmt: skip
        priors.append(Ps)
    for _ in range(n_random):
        L = rng.normal(size=(3, 3)) * [[0.3], [0.3], [0.05]]
        priors.append(L @ L.T + 1e-4 * np.eye(3))
    return priors


def _median_time(fn, items, repeats: int) -> tuple[float, float]:
    """(median wall time, median thread-CPU time) per item, seconds."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        for it in items:
            fn(it)
        wall.append((time.perf_counter() - t0) / len(items))
        cpu.append((time.thread_time() - c0) / len(items))
    return float(np.median(wall)), float(np.median(cpu))


def main(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    p0 = np.array([-1.0, 2.0])
    d0 = float(np.hypot(*p0))
    r, sb = 0.1 * d0, 0.02
    priors = _priors(args.priors, rng)
    f_ram = np.array([objective(P, ram(P, p0, r, sb), sb, d0) for P in priors])  # compiles
    f_ref = np.array([objective(P, _ram_numpy(P, p0, r, sb), sb, d0) for P in priors])
    cells, gap = 8, np.inf
    rows = []
    for _ in progress(range(12), desc="grid", quiet=args.quiet):
        f_gbs = np.array([objective(P, gbs(P, p0, r, sb, cells), sb, d0) for P in priors])
        gap = float(np.max((f_gbs - f_ram) / np.abs(f_ram)))
        rows.append([cells, gap])
        if gap <= args.tolerance:
            break
        cells *= 2
    t_ram, c_ram = _median_time(lambda P: ram(P, p0, r, sb), priors, args.repeats)
    t_gbs, c_gbs = _median_time(lambda P: gbs(P, p0, r, sb, cells), priors, args.repeats)
    t_ref, c_ref = _median_time(lambda P: _ram_numpy(P, p0, r, sb), priors, args.repeats)
    f_grid = np.array([objective(P, gbs(P, p0, r, sb, cells), sb, d0) for P in priors])
    half = cells / 2
    ij = np.mgrid[0:cells, 0:cells] + 0.5 - half
    result = {
        "priors": len(priors),
        "gbs_cells": cells,
        "gbs_points": int(np.sum(np.hypot(ij[0], ij[1]) <= half)),
        "gbs_max_relative_gap": gap,
        "ram_never_worse": bool(np.all(f_ram <= f_grid + 1e-12 * np.abs(f_grid))),
        "ram_vs_reference_max_relative_gap": float(np.max((f_ram - f_ref) / np.abs(f_ref))),
        "ram_median_wall_s": t_ram,
        "gbs_median_wall_s": t_gbs,
        "ram_median_cpu_s": c_ram,
        "gbs_median_cpu_s": c_gbs,
        "ram_numpy_median_wall_s": t_ref,
        "ram_numpy_median_cpu_s": c_ref,
        "speedup_wall": t_gbs / t_ram,
        "speedup_cpu": c_gbs / c_ram,
        "repeats": args.repeats,
    }
    out = out_dir(args.out)
    write_csv(out / "grid_convergence.csv", ["cells", "max_relative_gap"], rows)
    write_json(out / "bench.json", result)
    if args.json:
        print(dumps_json(result))
    else:
        print_table(["cells", "max relative gap"], rows)
        print_table(
            ["solver", "median wall [us]", "median thread CPU [us]"],
            [
                ["RAM (compiled)", t_ram * 1e6, c_ram * 1e6],
                [f"GBS ({cells} cells, {result['gbs_points']} points)", t_gbs * 1e6, c_gbs * 1e6],
                ["RAM (numpy reference)", t_ref * 1e6, c_ref * 1e6],
            ],
        )
        print(f"GBS / RAM = {t_gbs / t_ram:.1f}x wall, {c_gbs / c_ram:.1f}x CPU")
        gap = result["ram_vs_reference_max_relative_gap"]
        print(
            f"RAM vs its numpy reference: max relative objective gap {gap:.2e} (<= 0: never worse)"
        )
    return 0
