"""``activesense bench multistep``: time of one multi-step plan (Algorithm 4) against K.

Median wall time of one :func:`activesense.tracking.multistep.plan` for K in {2, 5, 10, 20, 40,
80} on a state of the dissertation's set-up (Section 4.5.1), the exponent of time in K fitted
by least squares on log-log axes (goal: at most 2.2; a sweep is O(K^2), Section 4.4.2), and the
same planner with dense (non-banded) factorisations of A_-k timed beside it in the same run.
Also per sweep (the plan's time over the sweeps it ran, all starts), whose exponent is the
complexity claim itself, since the number of sweeps to converge varies with K. The plan is
timed both by wall clock and by process (CPU) time; the per-sweep and dense columns, and their
ratio, use CPU time, which a loaded shared machine disturbs much less.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any, TypeVar, cast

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

KS = (2, 5, 10, 20, 40, 80)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_output_arguments(parser, "results/bench/multistep")
    parser.add_argument("--ks", type=int, nargs="+", default=list(KS), help="horizons K")
    parser.add_argument("--repeats", type=int, default=9, help="timed plans per K (banded)")
    parser.add_argument(
        "--dense-repeats", type=int, default=3, help="timed plans per K (dense baseline)"
    )
    parser.add_argument(
        "--dense-max-k", type=int, default=80, help="largest K for the dense baseline"
    )
    parser.add_argument("--q", type=float, default=1e-6, help="process-noise intensity q")
    parser.add_argument(
        "--starts", type=int, default=1, help="initial guesses of the planner (1: Algorithm 4)"
    )


def scenario(q: float):
    """A state of Section 4.5.1: target at [0, 0] moving at [-8, 6] m/s, sensor 20 m away."""
    from activesense.estimation.target import cv_model

    Phi, Q = cv_model(0.1, q)
    x0 = np.array([0.0, 0.0, -8.0, 6.0])
    P0 = np.diag([0.5, 0.5, 2.0, 2.0])
    sensor = np.array([12.0, 16.0])
    return x0, P0, Phi, Q, sensor


T = TypeVar("T")


def _time(fn: Callable[[], T], repeats: int) -> tuple[float, float, T]:
    """Median wall time, median process (CPU) time, last result.

    Both are reported: on a shared machine the wall time also counts the time the process
    waited for a core, the CPU time does not.
    """
    walls: list[float] = []
    cpus: list[float] = []
    out = None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        cpus.append(time.process_time() - c0)
        walls.append(time.perf_counter() - t0)
    return float(np.median(walls)), float(np.median(cpus)), cast(T, out)


def fit_exponent(ks, ts) -> float:
    """Slope of log t against log K (least squares)."""
    return float(np.polyfit(np.log(np.asarray(ks, float)), np.log(np.asarray(ts, float)), 1)[0])


def run(args: argparse.Namespace) -> dict:
    from activesense.tracking import multistep as ms

    x0, P0, Phi, Q, sensor = scenario(args.q)
    common: dict[str, Any] = dict(r=1.2, rho=0.2, sigma=0.2)
    rows = []
    for K in progress(list(args.ks), desc="bench multistep", quiet=args.quiet):
        ms.plan(x0, P0, Phi, Q, sensor, K, **common)  # warm-up

        def banded(K=K):
            return ms.plan_report(x0, P0, Phi, Q, sensor, K, **common, starts=args.starts)

        def planned(K: int = K) -> np.ndarray:
            return ms.plan(x0, P0, Phi, Q, sensor, K, **common)

        t_plan, c_plan, _ = _time(planned, args.repeats)
        _, c_rep, rep = _time(banded, max(3, args.repeats // 3))
        row = {
            "K": K,
            "plan_ms": 1e3 * t_plan,
            "plan_cpu_ms": 1e3 * c_plan,
            "sweeps_run": rep.sweeps_run,
            "banded_ms_per_sweep": 1e3 * c_rep / rep.sweeps_run,
            "objective": rep.objectives[rep.sweeps],
            "dense_cpu_ms": float("nan"),
            "dense_ms_per_sweep": float("nan"),
            "dense_over_banded": float("nan"),
        }
        if K <= args.dense_max_k:

            def dense(K=K):
                return ms.plan_report(
                    x0, P0, Phi, Q, sensor, K, **common, starts=args.starts, solver="dense"
                )

            _, t_dense, drep = _time(dense, args.dense_repeats)
            row["dense_cpu_ms"] = 1e3 * t_dense
            row["dense_ms_per_sweep"] = 1e3 * t_dense / drep.sweeps_run
            row["dense_over_banded"] = row["dense_ms_per_sweep"] / row["banded_ms_per_sweep"]
        rows.append(row)
    ks = [r["K"] for r in rows]
    result = {
        "q": args.q,
        "starts": args.starts,
        "rows": rows,
        "exponent_plan": fit_exponent(ks, [r["plan_ms"] for r in rows]),
        "exponent_plan_cpu": fit_exponent(ks, [r["plan_cpu_ms"] for r in rows]),
        "exponent_per_sweep": fit_exponent(ks, [r["banded_ms_per_sweep"] for r in rows]),
    }
    dk = [r["K"] for r in rows if np.isfinite(r["dense_cpu_ms"])]
    if len(dk) >= 2:
        dense_t = [r["dense_ms_per_sweep"] for r in rows if np.isfinite(r["dense_cpu_ms"])]
        result["exponent_dense_per_sweep"] = fit_exponent(dk, dense_t)
    k20 = [r for r in rows if r["K"] == 20]
    if k20:
        result["K20_plan_ms"] = k20[0]["plan_ms"]
        result["K20_plan_cpu_ms"] = k20[0]["plan_cpu_ms"]
        result["K20_under_50ms"] = bool(k20[0]["plan_ms"] < 50.0)
    return result


def main(args: argparse.Namespace) -> int:
    result = run(args)
    out = out_dir(args.out)
    header = list(result["rows"][0].keys())
    write_csv(out / "bench_multistep.csv", header, [list(r.values()) for r in result["rows"]])
    write_json(out / "bench_multistep.json", result)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ks = [r["K"] for r in result["rows"]]
    ax.loglog(ks, [r["plan_cpu_ms"] for r in result["rows"]], "o-", label="plan (banded), cpu")
    ax.loglog(ks, [r["banded_ms_per_sweep"] for r in result["rows"]], "s-", label="per sweep")
    ax.loglog(ks, [r["dense_ms_per_sweep"] for r in result["rows"]], "^--", label="dense/sweep")
    ref = np.asarray(ks, float)
    base = result["rows"][-1]["banded_ms_per_sweep"] / ref[-1] ** 2
    ax.loglog(ref, base * ref**2, "k:", label="K^2")
    ax.set_xlabel("K (steps ahead)")
    ax.set_ylabel("time (ms)")
    ax.set_title(f"multi-step plan, cpu exponent {result['exponent_plan_cpu']:.2f}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "bench_multistep.png", dpi=120)
    plt.close(fig)
    if args.json:
        print(dumps_json(result))
    else:
        print_table(
            [
                "K",
                "plan ms",
                "plan cpu ms",
                "sweeps",
                "cpu ms/sweep",
                "dense cpu ms",
                "dense cpu ms/sweep",
                "dense/banded",
            ],
            [
                [
                    r["K"],
                    r["plan_ms"],
                    r["plan_cpu_ms"],
                    r["sweeps_run"],
                    r["banded_ms_per_sweep"],
                    r["dense_cpu_ms"],
                    r["dense_ms_per_sweep"],
                    r["dense_over_banded"],
                ]
                for r in result["rows"]
            ],
        )
        print(
            f"exponent of time in K: plan {result['exponent_plan']:.2f} (cpu "
            f"{result['exponent_plan_cpu']:.2f}), per sweep "
            f"{result['exponent_per_sweep']:.2f} (goal <= 2.2), dense per sweep "
            f"{result.get('exponent_dense_per_sweep', float('nan')):.2f}; "
            f"K = 20: {result.get('K20_plan_ms', float('nan')):.1f} ms wall, "
            f"{result.get('K20_plan_cpu_ms', float('nan')):.1f} ms cpu (goal < 50 ms)"
        )
        print(f"wrote {out}/bench_multistep.csv, .json, .png")
    return 0
