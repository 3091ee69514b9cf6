"""``activesense bench runtime``: the distributed runtime's per-step latency against the same
steps run in one process.

For M = 3, 10, 20 robots (default scenario, trackers with CL), runs a distributed session
(real processes, embedded router on 127.0.0.1) and its ``--inprocess`` twin with the same seed,
and prints the per-step latency (sim step start to all commands applied) median and p99 side
by side, with their ratio: the runtime's own overhead, measured. Then a real-time session of
20 robot processes at 10 Hz for 600 steps, counting the steps that missed their deadline.

Goals on the 2-core reference machine: M = 10 median under 15 ms, p99 under 40 ms; 20 robots
hold 10 Hz for 600 steps without a missed deadline.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

# launcher first: it sets one BLAS thread per process before numpy loads (numpy is imported
# inside the functions below for that reason).
from launch_scripts import common, launcher


def add_arguments(parser: argparse.ArgumentParser) -> None:
    common.add_output_arguments(parser, "results/bench_runtime")
    parser.add_argument("--sizes", default="3,10,20", help="robot counts (comma-separated)")
    parser.add_argument("--steps", type=int, default=100, help="steps per latency session")
    parser.add_argument("--scenario", default="default", help="scenario of the sessions")
    parser.add_argument("--realtime-robots", type=int, default=20)
    parser.add_argument("--realtime-steps", type=int, default=600)
    parser.add_argument("--realtime-rate", type=float, default=10.0, help="Hz")
    parser.add_argument("--no-realtime", action="store_true", help="skip the real-time session")
    parser.add_argument("--seed", type=int, default=0)


def _session_args(out: Path, scenario: str, robots: int, steps: int, seed: int, rate=None):
    return argparse.Namespace(
        scenario=scenario,
        robots=robots,
        steps=steps,
        seed=seed,
        out=str(out),
        connect=None,
        inprocess=False,
        dataset=None,
        rate=rate,
        lease_ms=None,
        log_level="WARNING",
        quiet=True,
        json=False,
    )


def _distributed(out: Path, scenario, robots, steps, seed, rate=None) -> dict:
    rc = launcher.main(_session_args(out, scenario, robots, steps, seed, rate))
    if rc != 0:
        raise RuntimeError(
            f"distributed session with {robots} robots failed (exit {rc}), see {out}/logs"
        )
    return json.loads((out / "summary.json").read_text())


def _inprocess(scenario, robots, steps, seed):
    import numpy as np

    from activesense.runtime import inprocess
    from activesense.runtime import scenario as scmod

    scn = scmod.load(scenario).with_overrides(steps=steps, robots_count=robots, seed=seed)
    return np.asarray(inprocess.run(scn, None)["latency_ns"]) / 1e6


def main(args: argparse.Namespace) -> int:
    import numpy as np

    out = common.out_dir(args.out)
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    rows, results = [], {"latency": [], "realtime": None}
    for M in sizes:
        s = _distributed(out / f"M{M}", args.scenario, M, args.steps, args.seed)
        ref = _inprocess(args.scenario, M, args.steps, args.seed)
        d_med, d_p99 = s["latency_ms"]["median"], s["latency_ms"]["p99"]
        i_med, i_p99 = float(np.median(ref)), float(np.percentile(ref, 99))
        r = {
            "robots": M,
            "steps": args.steps,
            "distributed_median_ms": d_med,
            "distributed_p99_ms": d_p99,
            "inprocess_median_ms": i_med,
            "inprocess_p99_ms": i_p99,
            "ratio_median": d_med / i_med,
            "overhead_median_ms": d_med - i_med,
            "sweeps_mean": s.get("sweeps", {}).get("mean"),
        }
        results["latency"].append(r)
        rows.append([M, d_med, d_p99, i_med, i_p99, d_med / i_med, d_med - i_med])
        if not args.quiet:
            print(
                f"M={M}: distributed {d_med:.2f}/{d_p99:.2f} ms, in-process "
                f"{i_med:.2f}/{i_p99:.2f} ms",
                file=sys.stderr,
            )
    if not args.no_realtime:
        M, K, hz = args.realtime_robots, args.realtime_steps, args.realtime_rate
        s = _distributed(out / f"realtime_M{M}", args.scenario, M, K, args.seed, rate=hz)
        results["realtime"] = {
            "robots": M,
            "steps": K,
            "rate_hz": hz,
            "late_steps": s.get("late_steps"),
            "median_ms": s["latency_ms"]["median"],
            "p99_ms": s["latency_ms"]["p99"],
            "max_ms": s["latency_ms"]["max"],
        }
    common.write_json(out / "bench_runtime.json", results)
    if args.json:
        print(common.dumps_json(results))
        return 0
    common.print_table(
        [
            "robots",
            "dist median ms",
            "dist p99 ms",
            "inproc median ms",
            "inproc p99 ms",
            "ratio (median)",
            "overhead ms",
        ],
        rows,
    )
    rt = results["realtime"]
    if rt:
        print(
            f"\nreal time: {rt['robots']} robots at {rt['rate_hz']:g} Hz for {rt['steps']} "
            f"steps: {rt['late_steps']} missed deadlines (step latency median "
            f"{rt['median_ms']:.1f} ms, p99 {rt['p99_ms']:.1f} ms, max {rt['max_ms']:.1f} ms)"
        )
    print(f"\nwrote {out / 'bench_runtime.json'}")
    return 0
