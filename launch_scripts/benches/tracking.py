"""``activesense bench tracking``: time per step of GSR, GDC, RM and GBES against M (Table 3.1).

For each team size M (homogeneous distance-and-bearing sensors, sigma_d^2 = 4 m^2,
sigma_theta^2 = 0.5 rad^2, as Section 3.7.4), the states of a short GSR-driven simulation of
the Section 3.7.1 set-up are recorded; every strategy is then timed on those same states, side
by side in one run (interleaved, so machine load hits all alike), and the median time per step
(wall clock, and the thread's CPU time, which a loaded machine disturbs less) is reported.
GBES only for M <= 3 (it is exponential in M; N/A beyond, as in Table 3.1).

The default covers every M of Table 3.1 (2, 3, 10, 20, 30, ..., 100). The table printed and
written (tracking.csv, tracking.json) puts ours beside the dissertation's (MATLAB) per method,
with the ratios GSR/GDC and RM/GSR of both; tracking.png is the plot of Fig. 3.15 (GSR's time
against M, with a least-squares line: linear in M) beside all four methods, ours and Table
3.1's, on a log scale.

References
----------
Dissertation (shared/seed), Chapter 3, Section 3.7.4, Table 3.1 and Fig. 3.15.

GSR runs its compiled ring (activesense.tracking._kernel, numba); it is compiled or loaded
from numba's cache before any timing (a warm-up call), so the medians hold no JIT time.
"""

from __future__ import annotations

import argparse
import math
import time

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

#: every team size of Table 3.1
MS = (2, 3, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100)
#: the methods, in Table 3.1's column order
METHODS = ("GBES", "GDC", "GSR", "RM")
#: GBES is timed only up to this M, as in Table 3.1 (N/A beyond: exponential in M)
GBES_MAX_M = 3
TABLE_3_1 = {  # the dissertation's Table 3.1 (MATLAB), seconds: GBES, GDC, GSR, RM
    2: (0.1539, 0.0002489, 0.0011, 0.00007053),
    3: (8.9945, 0.0002947, 0.0014, 0.00007106),
    10: (None, 0.0008, 0.0047, 0.0001263),
    20: (None, 0.0018, 0.0109, 0.0004553),
    30: (None, 0.0024, 0.0153, 0.0004853),
    40: (None, 0.0027, 0.0185, 0.0003653),
    50: (None, 0.0033, 0.0227, 0.0004121),
    60: (None, 0.0040, 0.0274, 0.0005056),
    70: (None, 0.0045, 0.0315, 0.0005477),
    80: (None, 0.0052, 0.0362, 0.0006736),
    90: (None, 0.0059, 0.0406, 0.0007331),
    100: (None, 0.0066, 0.0450, 0.0008845),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_output_arguments(parser, "results/bench/tracking")
    parser.add_argument("--ms", type=int, nargs="+", default=list(MS), help="team sizes M")
    parser.add_argument("--states", type=int, default=30, help="recorded steps per M")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per state")
    parser.add_argument("--seed", type=int, default=0)


def record_states(M: int, n: int, seed: int):
    from activesense.experiments.tracking import TrackingConfig, run_trial
    from activesense.tracking import Sensor

    s = Sensor(sigma_d=2.0, sigma_theta=math.sqrt(0.5))
    cfg = TrackingConfig(sensors=(s,) * M, steps=n, trials=1, seed=seed, methods=("GSR",))
    return run_trial(cfg, 0, "GSR", keep_states=True)["states"]


def _strategies(sensors, r, rho, rng, gbes_too):
    from activesense.tracking import gbes, gdc, gsr, random_motion

    fns = {
        "GSR": lambda P, cs: gsr(P, cs, r, rho, sensors),
        "GDC": lambda P, cs: gdc(P, cs, r, rho, sensors),
        "RM": lambda P, cs: random_motion(P, cs, r, rho, sensors, rng),
    }
    if gbes_too:
        fns["GBES"] = lambda P, cs: gbes(P, cs, r, rho, sensors)
    return fns


def _line_fit(xs: list[float], ys: list[float]) -> dict:
    """Least-squares y = a + b x and its R^2 (Fig. 3.15's claim: GSR's time is linear in M)."""
    x, y = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
    if len(x) < 2:
        return {"intercept_s": None, "slope_s_per_sensor": None, "r2": None}
    b, a = np.polyfit(x, y, 1)
    res = y - (a + b * x)
    tot = float(np.sum((y - y.mean()) ** 2))
    return {
        "intercept_s": float(a),
        "slope_s_per_sensor": float(b),
        "r2": float(1.0 - np.sum(res**2) / tot) if tot > 0 else None,
    }


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a / b


def run(args: argparse.Namespace) -> dict:
    from activesense.tracking import Sensor, gsr, objective, optimal_single

    s = Sensor(sigma_d=2.0, sigma_theta=math.sqrt(0.5))
    r, rho = 1.2, 2.0
    # warm-up: compile (or load from cache) the kernel before anything is timed
    gsr(np.eye(2), np.array([[5.0, 0.0], [0.0, 5.0]]), r, rho, [s, s])
    optimal_single(np.eye(2), np.array([5.0, 0.0]), r, rho, s)
    rows = []
    for M in progress(args.ms, desc="bench tracking", quiet=args.quiet):
        states = record_states(M, args.states, args.seed)
        sensors = [s] * M
        rng = np.random.default_rng(args.seed)
        fns = _strategies(sensors, r, rho, rng, gbes_too=M <= GBES_MAX_M)
        times: dict[str, list[float]] = {k: [] for k in fns}
        cpu: dict[str, list[float]] = {k: [] for k in fns}
        objs: dict[str, list[float]] = {k: [] for k in fns}
        names = list(fns)
        for j, (P, cs) in enumerate(states):
            order = names[j % len(names) :] + names[: j % len(names)]  # rotate the order
            for k in order:
                reps = 1 if k == "GBES" else args.repeats
                for _ in range(reps):
                    c0 = time.thread_time()
                    t0 = time.perf_counter()
                    ps = fns[k](P, cs)
                    times[k].append(time.perf_counter() - t0)
                    cpu[k].append(time.thread_time() - c0)
                objs[k].append(objective(P, ps, sensors))
        med = {k: float(np.median(times[k])) if k in times else None for k in METHODS}
        medc = {k: float(np.median(cpu[k])) if k in cpu else None for k in METHODS}
        theirs = dict(zip(METHODS, TABLE_3_1.get(M, (None,) * 4), strict=True))
        row: dict = {"M": M}
        for k in METHODS:
            row[f"{k}_s"] = med[k]
            row[f"{k}_cpu_s"] = medc[k]
            row[f"{k}_table_3_1_s"] = theirs[k]
        row.update(
            {
                "GSR_over_GDC": _ratio(med["GSR"], med["GDC"]),
                "GSR_over_GDC_cpu": _ratio(medc["GSR"], medc["GDC"]),
                "table_3_1_GSR_over_GDC": _ratio(theirs["GSR"], theirs["GDC"]),
                "RM_over_GSR": _ratio(med["RM"], med["GSR"]),
                "RM_over_GSR_cpu": _ratio(medc["RM"], medc["GSR"]),
                "table_3_1_RM_over_GSR": _ratio(theirs["RM"], theirs["GSR"]),
                "GSR_obj_over_GDC_obj": float(np.mean(objs["GSR"]) / np.mean(objs["GDC"])),
                "GSR_obj_over_GBES_obj": (
                    float(np.mean(objs["GSR"]) / np.mean(objs["GBES"])) if "GBES" in objs else None
                ),
            }
        )
        rows.append(row)
    Ms = [float(row["M"]) for row in rows]
    return {
        "rows": rows,
        "states_per_M": args.states,
        "repeats": args.repeats,
        "seed": args.seed,
        "time": "median over states x repeats of one call; *_cpu_s thread CPU, *_s wall clock",
        "GSR_cpu_line_fit": _line_fit(Ms, [row["GSR_cpu_s"] for row in rows]),
        "table_3_1_GSR_line_fit": _line_fit(
            [float(m) for m in Ms if m in TABLE_3_1],
            [TABLE_3_1[int(m)][2] for m in Ms if m in TABLE_3_1],
        ),
    }


#: the columns of tracking.csv
CSV_KEYS = (
    "M",
    *(f"{k}_{kind}" for k in METHODS for kind in ("cpu_s", "s", "table_3_1_s")),
    "GSR_over_GDC_cpu",
    "GSR_over_GDC",
    "table_3_1_GSR_over_GDC",
    "RM_over_GSR_cpu",
    "RM_over_GSR",
    "table_3_1_RM_over_GSR",
    "GSR_obj_over_GDC_obj",
    "GSR_obj_over_GBES_obj",
)


def _plot(res: dict, path) -> None:
    plt = pyplot()
    rows = res["rows"]
    Ms = [row["M"] for row in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11.0, 4.2))
    styles = {"GBES": ("b", "x"), "GDC": ("g", "s"), "GSR": ("r", "o"), "RM": ("k", "^")}
    for k in METHODS:
        col, mk = styles[k]
        ours = [(row["M"], row[f"{k}_cpu_s"]) for row in rows if row[f"{k}_cpu_s"] is not None]
        theirs = [(m, TABLE_3_1[m][METHODS.index(k)]) for m in Ms if m in TABLE_3_1]
        theirs = [(m, t) for m, t in theirs if t is not None]
        if ours:
            ax1.plot(*zip(*[(m, t * 1e3) for m, t in ours], strict=True), "-", color=col,
                     marker=mk, label=f"{k} (ours)")  # fmt: skip
        if theirs:
            ax1.plot(*zip(*[(m, t * 1e3) for m, t in theirs], strict=True), ":", color=col,
                     marker=mk, mfc="none", label=f"{k} (Table 3.1)")  # fmt: skip
    ax1.set_yscale("log")
    ax1.set_xlabel("M (sensors)")
    ax1.set_ylabel("median time per step [ms]")
    ax1.set_title("all four: ours (thread CPU) and Table 3.1 (MATLAB)", fontsize=10)
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=7, ncol=2)
    gsr = [row["GSR_cpu_s"] * 1e3 for row in rows]
    ax2.plot(Ms, gsr, "r-o", label="GSR (ours)")
    fit = res["GSR_cpu_line_fit"]
    if fit["slope_s_per_sensor"] is not None:
        xs = np.array([min(Ms), max(Ms)], dtype=float)
        ax2.plot(xs, (fit["intercept_s"] + fit["slope_s_per_sensor"] * xs) * 1e3, "r:", lw=0.8,
                 label=f"line fit, R^2 = {fit['r2']:.3f}")  # fmt: skip
    ax2.set_xlabel("M (sensors)")
    ax2.set_ylabel("GSR, ours [ms]", color="r")
    ax2.set_ylim(bottom=0)
    theirs = [(m, TABLE_3_1[m][2] * 1e3) for m in Ms if m in TABLE_3_1]
    if theirs:
        tw = ax2.twinx()
        tw.plot(*zip(*theirs, strict=True), "k:s", mfc="none", label="GSR (Table 3.1, MATLAB)")
        tw.set_ylabel("GSR, Table 3.1 [ms]")
        tw.set_ylim(bottom=0)
        tw.legend(loc="lower right", fontsize=7)
    ax2.legend(loc="upper left", fontsize=7)
    ax2.grid(True, alpha=0.3)
    ax2.set_title("Fig. 3.15: GSR's time against M (linear)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    res = run(args)
    out = out_dir(args.out)
    write_csv(out / "tracking.csv", CSV_KEYS, [[row[k] for k in CSV_KEYS] for row in res["rows"]])
    write_json(out / "tracking.json", res)
    _plot(res, out / "tracking.png")
    if args.json:
        print(dumps_json(res))
        return 0

    def ms(v: float | None) -> str:
        return "N/A" if v is None else f"{v * 1e3:.4g}"

    def x(v: float | None) -> str:
        return "-" if v is None else f"{v:.3g}"

    header = ["M"]
    for k in METHODS:
        header += [f"{k} ours", f"{k} T3.1"]
    header += ["GSR/GDC ours", "T3.1", "RM/GSR ours", "T3.1", "obj GSR/GDC"]
    table = []
    for row in res["rows"]:
        line = [row["M"]]
        for k in METHODS:
            line += [ms(row[f"{k}_cpu_s"]), ms(row[f"{k}_table_3_1_s"])]
        line += [
            x(row["GSR_over_GDC_cpu"]),
            x(row["table_3_1_GSR_over_GDC"]),
            x(row["RM_over_GSR_cpu"]),
            x(row["table_3_1_RM_over_GSR"]),
            f"{row['GSR_obj_over_GDC_obj']:.4f}",
        ]
        table.append(line)
    print("time per step, ms (ours: median thread CPU; T3.1: the dissertation's, MATLAB)")
    print_table(header, table)
    fit = res["GSR_cpu_line_fit"]
    if fit["slope_s_per_sensor"] is not None:
        print(
            f"GSR ours: {fit['intercept_s'] * 1e3:.4g} ms + {fit['slope_s_per_sensor'] * 1e6:.4g}"
            f" us per sensor (R^2 = {fit['r2']:.4f}); wall clock in {out}/tracking.csv"
        )
    return 0
