"""``activesense bench tracking``: time per step of GSR, GDC, RM and GBES against M (Table 3.1).

For each team size M (homogeneous distance-and-bearing sensors, sigma_d^2 = 4 m^2,
sigma_theta^2 = 0.5 rad^2, as Section 3.7.4), the states of a short GSR-driven simulation of
the Section 3.7.1 set-up are recorded; every strategy is then timed on those same states, side
by side in one run (interleaved, so machine load hits all alike), and the median time per step
(wall clock, and the thread's CPU time, which a loaded machine disturbs less) is reported with
the ratio GSR/GDC. GBES only for M <= 3 (it is exponential in M).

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

MS = (2, 3, 10, 20, 50, 100)
TABLE_3_1 = {  # the dissertation's Table 3.1 (MATLAB), seconds: GBES, GDC, GSR, RM
    2: (0.1539, 0.0002489, 0.0011, 0.00007053),
    3: (8.9945, 0.0002947, 0.0014, 0.00007106),
    10: (None, 0.0008, 0.0047, 0.0001263),
    20: (None, 0.0018, 0.0109, 0.0004553),
    50: (None, 0.0033, 0.0227, 0.0004121),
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
        fns = _strategies(sensors, r, rho, rng, gbes_too=M <= 3)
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
        med = {k: float(np.median(v)) for k, v in times.items()}
        medc = {k: float(np.median(v)) for k, v in cpu.items()}
        row = {
            "M": M,
            "GBES_s": med.get("GBES"),
            "GDC_s": med["GDC"],
            "GSR_s": med["GSR"],
            "RM_s": med["RM"],
            "GSR_over_GDC": med["GSR"] / med["GDC"],
            "GSR_cpu_s": medc["GSR"],
            "GDC_cpu_s": medc["GDC"],
            "GSR_over_GDC_cpu": medc["GSR"] / medc["GDC"],
            "GSR_obj_over_GDC_obj": float(np.mean(objs["GSR"]) / np.mean(objs["GDC"])),
            "table_3_1_GSR_over_GDC": TABLE_3_1[M][2] / TABLE_3_1[M][1] if M in TABLE_3_1 else None,
        }
        rows.append(row)
    return {"rows": rows, "states_per_M": args.states, "repeats": args.repeats}


def main(args: argparse.Namespace) -> int:
    res = run(args)
    out = out_dir(args.out)
    keys = [
        "M",
        "GBES_s",
        "GDC_s",
        "GSR_s",
        "RM_s",
        "GSR_over_GDC",
        "GSR_cpu_s",
        "GDC_cpu_s",
        "GSR_over_GDC_cpu",
        "GSR_obj_over_GDC_obj",
        "table_3_1_GSR_over_GDC",
    ]
    write_csv(out / "tracking.csv", keys, [[row[k] for k in keys] for row in res["rows"]])
    write_json(out / "tracking.json", res)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    Ms = [row["M"] for row in res["rows"]]
    for k, st in (("GSR_s", "r-o"), ("GDC_s", "g--s"), ("RM_s", "k-.^")):
        ax.plot(Ms, [row[k] * 1e3 for row in res["rows"]], st, label=k[:-2])
    gb = [(row["M"], row["GBES_s"]) for row in res["rows"] if row["GBES_s"] is not None]
    if gb:
        ax.plot([m for m, _ in gb], [t * 1e3 for _, t in gb], "b-x", label="GBES")
    ax.set_xlabel("M (sensors)")
    ax.set_ylabel("median time per step [ms]")
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title("one-step motion, time per step (cf. Table 3.1, Fig. 3.15)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "tracking.png", dpi=120)
    plt.close(fig)
    if args.json:
        print(dumps_json(res))
    else:

        def ms(v):
            return "-" if v is None else f"{v * 1e3:.3f}"

        print_table(
            [
                "M",
                "GBES ms",
                "GDC ms",
                "GSR ms",
                "RM ms",
                "GSR/GDC",
                "GSR/GDC cpu",
                "obj GSR/GDC",
                "Table 3.1 GSR/GDC",
            ],
            [
                [
                    row["M"],
                    ms(row["GBES_s"]),
                    ms(row["GDC_s"]),
                    ms(row["GSR_s"]),
                    ms(row["RM_s"]),
                    f"{row['GSR_over_GDC']:.2f}",
                    f"{row['GSR_over_GDC_cpu']:.2f}",
                    f"{row['GSR_obj_over_GDC_obj']:.4f}",
                    "-"
                    if row["table_3_1_GSR_over_GDC"] is None
                    else f"{row['table_3_1_GSR_over_GDC']:.2f}",
                ]
                for row in res["rows"]
            ],
        )
    return 0
