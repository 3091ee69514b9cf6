"""``activesense bench runtime``: the distributed runtime's per-step latency against the same
steps run in one process.

For M = 3, 10, 20 robots (default scenario, trackers with CL), runs a distributed session
(real processes, embedded router on 127.0.0.1) and its ``--inprocess`` twin with the same seed,
and prints the per-step latency (sim step start to all commands applied) median and p99 side
by side, with their ratio: the runtime's own overhead, measured. Beside each it runs the
session's transport floor (:mod:`launch_scripts.benches.floor`): the same processes exchanging
the same messages (the session's payload sizes, its sweeps per step) over the same Zenoh
configuration with no work at all; distributed / floor is what the runtime's own code costs
above what the transport and the processes' wake-ups cost by themselves on this machine. Then
a real-time session of 20 robot processes at 10 Hz for 600 steps, counting the steps that
missed their deadline, and the floor of that session in real time too (``--no-floor``: none).

``--secure`` also runs each latency session secure (``activesense run --secure``: mutual TLS,
user/password, the router's access control; every process a client of the router) and prints
the secure/plain latency ratio (median) per robot count: the price of security, measured.
A plain session's processes are peers (direct links); a secure one's are clients of the router
(two hops). To tell the two costs apart it also runs each session plain with every process a
client of a plain router of its own (``--connect``), and prints secure/plain-client too: what
TLS, authentication and access control cost on the same topology. Sessions run one after the
other, so a change of the machine's load between them shows in these ratios; the link round
trip (two clients ping-ponging through a plain and a secure router, the two interleaved ping by
ping, so that both see the same load) isolates the per-message cost.

Goals on the 2-core reference machine: M = 10 median under 15 ms, p99 under 40 ms; 20 robots
hold 10 Hz for 600 steps without a missed deadline.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

# launcher first: it sets one BLAS thread per process before numpy loads (numpy is imported
# inside the functions below for that reason).
from activesense.launch_scripts import common, launcher


def add_arguments(parser: argparse.ArgumentParser) -> None:
    common.add_output_arguments(parser, "results/bench_runtime")
    parser.add_argument("--sizes", default="3,10,20", help="robot counts (comma-separated)")
    parser.add_argument(
        "--steps",
        type=int,
        default=200,
        help="steps per latency session (default 200: the p99 of 100 steps, less the 5 left "
        "out at the start, is their slowest)",
    )
    parser.add_argument("--scenario", default="default", help="scenario of the sessions")
    parser.add_argument("--realtime-robots", type=int, default=20)
    parser.add_argument("--realtime-steps", type=int, default=600)
    parser.add_argument("--realtime-rate", type=float, default=10.0, help="Hz")
    parser.add_argument("--no-realtime", action="store_true", help="skip the real-time session")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="rounds of (session, twin, floor) per robot count, run alternately; each goal "
        "ratio is then the median of the rounds' (default 3: one round's ratio moves with the "
        "host's speed by more than the goal's margin, docs/cpu.md)",
    )
    parser.add_argument(
        "--no-floor", action="store_true", help="skip the transport floor beside each session"
    )
    parser.add_argument(
        "--secure",
        action="store_true",
        help="also run each latency session secure and print the secure/plain latency ratio",
    )


def _distributed(
    out: Path, scenario, robots, steps, seed, rate=None, secure=False, connect=None
) -> dict:
    options = launcher.SessionOptions(
        robots=robots,
        steps=steps,
        seed=seed,
        rate=rate,
        out=out,
        overwrite=True,  # the bench owns its folders and reuses them run after run
        connect=connect,
        secure=secure,
        quiet=True,
    )
    rc = launcher.run_session(scenario, options).exit
    if rc != 0:
        kind = "secure " if secure else ""
        raise RuntimeError(
            f"{kind}distributed session with {robots} robots failed (exit {rc}), see {out}/logs"
        )
    return json.loads((out / "summary.json").read_text())


def _warm(lat):
    """``lat`` without its first WARMUP_STEPS steps (all of it when it is too short), as the
    transport floor's latencies are (``floor.run``)."""
    from activesense.launch_scripts.benches import floor

    return lat[floor.WARMUP_STEPS :] if len(lat) > 2 * floor.WARMUP_STEPS else lat


def _plain_clients(out: Path, scenario, robots, steps, seed) -> dict:
    """A plain session whose processes are clients of a plain router opened here (the
    topology of a secure session, without TLS, authentication or access control)."""
    import zenoh

    from activesense.runtime import bus as busmod

    cfg, endpoint = busmod.router_config()
    with zenoh.open(cfg):
        return _distributed(out, scenario, robots, steps, seed, connect=endpoint)


#: round trips of the link measurement (after WARMUP_PINGS not counted), payload bytes
LINK_PINGS, WARMUP_PINGS, PING_BYTES = 3000, 200, 1000


def _link_rtt(out: Path, n: int = LINK_PINGS) -> dict:
    """Median and p99 round trip (ms) of a sample robot -> fusion -> robot through a plain and
    a secure router (clients, 127.0.0.1), the two interleaved ping by ping."""
    import contextlib
    import threading
    import types

    import numpy as np
    import zenoh

    from activesense.runtime import bus as busmod
    from activesense.runtime import security

    sid = "linkbench"
    creds = security.prepare(out / "credentials", sid, types.SimpleNamespace(robot_ids=[1]))
    ping, pong = f"activesense/{sid}/robot/1/ping", f"activesense/{sid}/fusion/0/pong"
    with contextlib.ExitStack() as stack:
        pairs: dict[str, tuple[Any, threading.Event, list[float]]] = {}
        for name, folder in (("plain", None), ("secure", creds)):
            cfg, endpoint = busmod.router_config(credentials=folder)
            stack.enter_context(zenoh.open(cfg))
            a, b = (
                stack.enter_context(
                    busmod.Bus(busmod.session_config([endpoint], None, "client", folder, r, i))
                )
                for r, i in (("robot", 1), ("fusion", 0))
            )
            got = threading.Event()

            def echo(k: str, p: bytes, b: Any = b) -> None:
                b.publish(pong, p)

            def arrived(k: str, p: bytes, got: threading.Event = got) -> None:
                got.set()

            b.subscribe(ping, echo)
            a.subscribe(pong, arrived)
            pairs[name] = (a, got, [])
        payload = bytes(PING_BYTES)
        for i in range(n + WARMUP_PINGS):
            for a, got, rtt in pairs.values():
                got.clear()
                t0 = time.perf_counter()
                a.publish(ping, payload)
                if got.wait(2.0) and i >= WARMUP_PINGS:
                    rtt.append(time.perf_counter() - t0)
    res = {}
    for name, (_, _, rtt) in pairs.items():
        ms = np.asarray(rtt) * 1e3
        res[f"{name}_median_ms"] = float(np.median(ms))
        res[f"{name}_p99_ms"] = float(np.percentile(ms, 99))
        res[f"{name}_pings"] = len(ms)
    res["secure_ratio_median"] = res["secure_median_ms"] / res["plain_median_ms"]
    return res


def _inprocess(scenario, robots, steps, seed):
    import numpy as np

    from activesense.runtime import inprocess
    from activesense.runtime import scenario as scmod

    scn = scmod.load(scenario).with_overrides(steps=steps, robots_count=robots, seed=seed)
    res = inprocess.run(scn, None)
    cpu = np.asarray(res["cpu_ns"][CPU_WARMUP:] or res["cpu_ns"]) / 1e6
    return np.asarray(res["latency_ns"]) / 1e6, float(np.mean(cpu))


#: steps at the start of the in-process twin left out of its CPU per step (as the sessions')
CPU_WARMUP = 5

#: the issue's goals: distributed <= GOAL x (floor + in-process), latency and CPU; late steps
GOAL_RATIO, GOAL_LATE_FRACTION = 1.5, 0.01


def _cpu(session_dir: Path, summary: dict | None = None) -> dict | None:
    """The session's (or, with ``summary`` None, its floor's) CPU per step, by kind of
    process (:func:`activesense.runtime.cpu.summarize`), or None if it was not measured."""
    from activesense.runtime import cpu

    if summary is not None:
        path = session_dir / "cpu.json"
        if not path.exists():
            return None
        res = json.loads(path.read_text())
        msgs = summary.get("messages", {}) or {}
        steps = max(1, int(summary.get("steps") or 1))
        received = sum(int(v.get("received", 0)) + int(v.get("rejected", 0)) for v in msgs.values())
        return cpu.summarize(res, received / steps)
    path = session_dir / "floor" / "floor_cpu.json"
    if not path.exists():
        return None
    res = json.loads(path.read_text())
    return cpu.summarize(res, res.get("received", 0) / max(1, int(res.get("total_steps", 0)) or 1))


def cpu_left(r: dict) -> dict | None:
    """What is left of the CPU goal at one robot count: the budget (GOAL_RATIO x (floor +
    in-process twin)), the session's excess over it, and each kind of process's CPU above its
    floor's (ms per step); None when the CPU was not measured."""
    s, f = r.get("cpu_session"), r.get("cpu_floor")
    if not s or not f:
        return None
    budget = GOAL_RATIO * (f["total_ms"] + r["cpu_inprocess_ms"])
    above = {
        k: v["total_ms"] - f["kinds"].get(k, {}).get("total_ms", 0.0) for k, v in s["kinds"].items()
    }
    return {"budget_ms": budget, "excess_ms": s["total_ms"] - budget, "above_floor_ms": above}


def _cpu_left(r: dict) -> str:
    left = cpu_left(r)
    if left is None:
        return ""
    over = left["excess_ms"]
    parts = ", ".join(
        f"{k} {v:+.2f}" for k, v in sorted(left["above_floor_ms"].items(), key=lambda x: -x[1])
    )
    verdict = f"{over:.2f} ms over it" if over > 0 else f"{-over:.2f} ms under it"
    return (
        f"M={r['robots']}: CPU budget {left['budget_ms']:.2f} ms a step, the session "
        f"{r['cpu_session']['total_ms']:.2f}: {verdict}; above the floor by process: {parts}"
    )


def _cpu_rows(M: int, sess: dict | None, flo: dict | None, inproc_ms: float) -> list[list]:
    """Rows of the CPU table: per kind of process, main / other / total ms per step, session
    and floor side by side."""
    rows = []
    kinds = sorted(set((sess or {}).get("kinds", {})) | set((flo or {}).get("kinds", {})))
    for kind in kinds:
        a = (sess or {}).get("kinds", {}).get(kind, {})
        b = (flo or {}).get("kinds", {}).get(kind, {})
        rows.append([
            M, f"{kind} x{a.get('count', b.get('count', 0))}",
            a.get("main_ms"), a.get("other_ms"), a.get("total_ms"), a.get("runqueue_ms"),
            a.get("wakeups"), b.get("main_ms"), b.get("other_ms"), b.get("total_ms"),
            b.get("runqueue_ms"), b.get("wakeups"),
        ])  # fmt: skip
    s, f = sess or {}, flo or {}
    rows.append([
        M, "all", s.get("main_ms"), s.get("other_ms"), s.get("total_ms"), s.get("runqueue_ms"),
        s.get("wakeups"), f.get("main_ms"), f.get("other_ms"), f.get("total_ms"),
        f.get("runqueue_ms"), f.get("wakeups"),
    ])  # fmt: skip
    rows.append([M, "in-process twin (numerics)", inproc_ms, 0.0, inproc_ms] + [None] * 7)
    return rows


#: samples of the wake-up measurement (per pause)
WAKE_SAMPLES = 200

#: the pauses before a timed call (s): slept, and the longest also spent spinning
WAKE_SLEEPS = (0.0001, 0.0005, 0.002, 0.01)
WAKE_SPIN = 0.01


def _wake_cost() -> dict:
    """Median time (us) of one message encode and decode (a robot's report with no
    measurements in it, through its codec)
    in a hot loop, right after sleeps of WAKE_SLEEPS, and right after WAKE_SPIN s of spinning
    on a clock (this thread never leaves the core, which never idles, and touches almost
    nothing meanwhile): what the same code costs a process that has just been woken, as every
    process of a session is at each message. How the cost grows with the pause, and how much
    of it stays when the core never idles, says whether it is this session's own processes
    (they do not run during the spin), the virtual CPU's halt (it does not halt while
    spinning) or the host's other work on the same physical core that evicts the caches."""
    import numpy as np

    from activesense.roles import robot
    from activesense.roles.params import RobotParams
    from activesense.runtime import messages as m
    from activesense.runtime import protocol as pr
    from activesense.runtime import scenario as scmod

    scn = scmod.load("default")
    codec = m.Codec.for_scenario(scn, "wake", "robot/0")
    none = np.zeros((0, 3))
    empty = np.zeros(0)
    sensing = m.HwSensing(v=empty, omega=empty, dt=empty, rel=none, target=empty, landmarks=none)
    msg = pr.report_msg(robot.init(RobotParams.from_scenario(scn), 0), sensing)

    def work():
        codec.decode(codec.encode(msg, 1))

    def spin(pause: float) -> None:
        until = time.perf_counter() + pause
        while time.perf_counter() < until:
            pass

    def timed(pause: float, spinning: bool = False) -> float:
        ts = []
        for _ in range(WAKE_SAMPLES):
            if pause:
                spin(pause) if spinning else time.sleep(pause)
            t0 = time.perf_counter()
            work()
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts)) * 1e6

    # on one core throughout: a wake-up on the other core (cold caches) is not what is asked
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cpus)})
    try:
        hot = timed(0.0)
        slept = [timed(pause) for pause in WAKE_SLEEPS]
        spun = timed(WAKE_SPIN, spinning=True)
    finally:
        os.sched_setaffinity(0, cpus)
    curve = [
        {"pause_ms": pause * 1e3, "mode": "sleep", "us": us, "ratio": us / hot}
        for pause, us in zip(WAKE_SLEEPS, slept, strict=True)
    ]
    curve.append({"pause_ms": WAKE_SPIN * 1e3, "mode": "spin", "us": spun, "ratio": spun / hot})
    woken = slept[WAKE_SLEEPS.index(0.01)]
    return {"hot_us": hot, "after_sleep_us": woken, "ratio": woken / hot, "curve": curve}


def _floor(session_dir: Path, robots: int, steps: int, rate=None):
    """Per-step latency (ms, an array) of the transport floor of the session in
    ``session_dir`` (its payload sizes and sweeps per step)."""
    import numpy as np

    from activesense.launch_scripts.benches import floor

    profile = floor.session_profile(session_dir / "session.mcap")
    return np.asarray(floor.run(robots, steps, profile, session_dir / "floor", rate)) * 1e3


def _round(args: argparse.Namespace, d: Path, M: int) -> tuple[dict, list, list, list | None]:
    """One round at M robots in folder ``d``: the session, its twin and its floor; the result's
    row of the JSON, of the latency table, of the CPU table, of the goals table."""
    import numpy as np

    cpu_part: list[list[Any]] = []
    goal_row: list[Any] | None = None
    s = _distributed(d, args.scenario, M, args.steps, args.seed)
    ref, ref_cpu = _inprocess(args.scenario, M, args.steps, args.seed)
    # the three latencies over the same steps: the floor's leave out its first WARMUP_STEPS
    # (links and caches warming up), and so do the session's and the twin's here (the CPU
    # probes start there too)
    from activesense.launch_scripts.benches.soak import sim_latency_ms

    lat = _warm(sim_latency_ms(d / "session.mcap"))
    d_med, d_p99 = float(np.median(lat)), float(np.percentile(lat, 99))
    ref = _warm(ref)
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
    row = [M, d_med, d_p99, i_med, i_p99, d_med / i_med, d_med - i_med]
    if not args.no_floor:
        f_lat = _floor(d, M, args.steps)
        f_med, f_p99 = float(np.median(f_lat)), float(np.percentile(f_lat, 99))
        r.update(floor_median_ms=f_med, floor_p99_ms=f_p99, floor_ratio_median=d_med / f_med)
        row += [f_med, f_p99, d_med / f_med]
        s_cpu, f_cpu = _cpu(d, s), _cpu(d)
        r.update(cpu_session=s_cpu, cpu_floor=f_cpu, cpu_inprocess_ms=ref_cpu)
        cpu_part = _cpu_rows(M, s_cpu, f_cpu, ref_cpu)
        goals = {
            "latency_median": d_med / (f_med + i_med),
            "latency_p99": d_p99 / (f_p99 + i_p99),
        }
        if s_cpu and f_cpu:
            goals["cpu"] = s_cpu["total_ms"] / (f_cpu["total_ms"] + ref_cpu)
        r["goals"] = goals
        r["cpu_left"] = cpu_left(r)
        goal_row = [
            M, goals["latency_median"], goals["latency_p99"], goals.get("cpu"),
            (s_cpu or {}).get("us_per_delivery"), (f_cpu or {}).get("us_per_delivery"),
            (s_cpu or {}).get("deliveries_per_step"), (f_cpu or {}).get("deliveries_per_step"),
        ]  # fmt: skip
    return r, row, cpu_part, goal_row


def _pooled(last: dict, rounds: list[dict]) -> dict:
    """The result of several rounds at one robot count: the last round's figures, each goal
    ratio the median of the rounds' (a round in a slow minute of the machine counts as one of
    them, not as the result), and every round's goals and totals under ``rounds``."""
    import numpy as np

    out = dict(last)
    keys = [k for k in last["goals"] if all(k in r.get("goals", {}) for r in rounds)]
    out["goals"] = {k: float(np.median([r["goals"][k] for r in rounds])) for k in keys}
    out["rounds"] = [
        {
            "goals": r["goals"],
            "distributed_median_ms": r["distributed_median_ms"],
            "distributed_p99_ms": r["distributed_p99_ms"],
            "floor_median_ms": r.get("floor_median_ms"),
            "floor_p99_ms": r.get("floor_p99_ms"),
            "cpu_session_ms": (r.get("cpu_session") or {}).get("total_ms"),
            "cpu_floor_ms": (r.get("cpu_floor") or {}).get("total_ms"),
            "cpu_inprocess_ms": r.get("cpu_inprocess_ms"),
        }
        for r in rounds
    ]
    return out


def main(args: argparse.Namespace) -> int:
    import numpy as np

    if args.rounds < 1:
        print(f"bench runtime: --rounds {args.rounds}: must be at least 1", file=sys.stderr)
        return 2
    out = common.out_dir(args.out)
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    rows: list[list[Any]] = []
    results: dict[str, Any] = {"latency": [], "realtime": None}
    cpu_rows: list[list[Any]] = []
    goal_rows: list[list[Any]] = []
    for M in sizes:
        per_round = []
        for j in range(args.rounds):  # (session, twin, floor), round after round
            per_round.append(_round(args, out / (f"M{M}" if j == 0 else f"M{M}_round{j}"), M))
        r, row, cpu_part, goal_row = per_round[-1]
        cpu_rows += cpu_part
        if args.rounds > 1 and "goals" in r:
            r = _pooled(r, [pr[0] for pr in per_round])
            goal_rows += [[f"{M} (round {j + 1})", *pr[3][1:]] for j, pr in enumerate(per_round)
                          if pr[3] is not None]  # fmt: skip
            goal_rows.append([f"{M} (median of {args.rounds})", r["goals"]["latency_median"],
                              r["goals"]["latency_p99"], r["goals"].get("cpu")]
                             + [None] * 4)  # fmt: skip
        elif goal_row is not None:
            goal_rows.append(goal_row)
        d_med, d_p99 = r["distributed_median_ms"], r["distributed_p99_ms"]
        i_med, i_p99 = r["inprocess_median_ms"], r["inprocess_p99_ms"]
        if args.secure:
            sec = _distributed(
                out / f"M{M}_secure", args.scenario, M, args.steps, args.seed, None, True
            )
            cli = _plain_clients(out / f"M{M}_client", args.scenario, M, args.steps, args.seed)
            s_med, s_p99 = sec["latency_ms"]["median"], sec["latency_ms"]["p99"]
            c_med = cli["latency_ms"]["median"]
            r.update(
                secure_median_ms=s_med,
                secure_p99_ms=s_p99,
                secure_ratio_median=s_med / d_med,
                secure_ratio_p99=s_p99 / d_p99,
                plain_client_median_ms=c_med,
                plain_client_p99_ms=cli["latency_ms"]["p99"],
                secure_client_ratio_median=s_med / c_med,
            )
            row += [s_med, s_p99, s_med / d_med, c_med, s_med / c_med]
        results["latency"].append(r)
        rows.append(row)
        if not args.quiet:
            print(
                f"M={M}: distributed {d_med:.2f}/{d_p99:.2f} ms, in-process "
                f"{i_med:.2f}/{i_p99:.2f} ms"
                + (
                    f", secure {r['secure_median_ms']:.2f}/{r['secure_p99_ms']:.2f} ms "
                    f"(x{r['secure_ratio_median']:.2f} median; plain clients "
                    f"{r['plain_client_median_ms']:.2f} ms)"
                    if args.secure
                    else ""
                ),
                file=sys.stderr,
            )
    results["wake"] = _wake_cost()
    # which codec path the session's processes took (they inherit this environment)
    from activesense.runtime.messages import compiled_path

    results["codec"] = "compiled" if compiled_path() else "python"
    if args.secure:
        results["link"] = _link_rtt(out / "link")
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
            "late_fraction": (s.get("late_steps") or 0) / max(1, K),
            "late_goal": GOAL_LATE_FRACTION,
        }
        if not args.no_floor:
            f_lat = _floor(out / f"realtime_M{M}", M, K, rate=hz)
            results["realtime"].update(
                floor_late_steps=int(np.sum(f_lat > 1e3 / hz)),
                floor_median_ms=float(np.median(f_lat)),
                floor_p99_ms=float(np.percentile(f_lat, 99)),
                floor_max_ms=float(np.max(f_lat)),
            )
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
        ]
        + ([] if args.no_floor else ["floor median ms", "floor p99 ms", "dist/floor (median)"])
        + (
            [
                "secure median ms",
                "secure p99 ms",
                "secure/plain (median)",
                "plain-client median ms",
                "secure/plain-client (median)",
            ]
            if args.secure
            else []
        ),
        rows,
    )
    if cpu_rows:
        print(("\n(the last round's) " if args.rounds > 1 else "\n") +
              "CPU per step (ms; own CPU time of each process's threads between steps "
              f"{CPU_WARMUP} and the last, from /proc/<pid>/task/*/schedstat; main = the Python "
              "thread, other = Zenoh's and the libraries'; runq = runnable but waiting for a "
              "core; wakeups = times its threads were scheduled; robots added up)")  # fmt: skip
        common.print_table(
            ["robots", "process", "main ms", "other ms", "total ms", "runq ms", "wakeups",
             "floor main", "floor other", "floor total", "floor runq", "floor wakeups"],
            cpu_rows,
        )  # fmt: skip
        print(f"\ngoals (at most {GOAL_RATIO}): distributed / (floor + in-process)")
        common.print_table(
            ["robots", "latency median", "latency p99", "cpu", "us/delivery",
             "floor us/delivery", "deliveries/step", "floor deliveries/step"],
            goal_rows,
        )  # fmt: skip
        for r in results["latency"]:
            line = _cpu_left(r)
            if line:
                print(line)
    link = results.get("link")
    if link:
        print(
            f"\nlink round trip through the router (robot -> fusion -> robot, "
            f"{PING_BYTES} B, {link['plain_pings']} pings interleaved): plain "
            f"{link['plain_median_ms']:.3f} ms (p99 {link['plain_p99_ms']:.3f}), secure "
            f"{link['secure_median_ms']:.3f} ms (p99 {link['secure_p99_ms']:.3f}): "
            f"secure/plain {link['secure_ratio_median']:.2f} (median)"
        )
    w = results["wake"]
    print(
        f"\ncodec: the {results['codec']} path (activesense/runtime/_wire.c; ACTIVESENSE_WIRE=0: "
        "the Python path)"
    )
    print(
        f"one message encoded and decoded (a robot report): {w['hot_us']:.1f} us in a hot "
        f"loop, {w['after_sleep_us']:.1f} us right after a 10 ms sleep (x{w['ratio']:.1f})"
    )
    sleeps = [c for c in w.get("curve", []) if c["mode"] == "sleep"]
    spins = [c for c in w.get("curve", []) if c["mode"] == "spin"]
    if sleeps and spins:
        print(
            "  right after a sleep of "
            + " / ".join(f"{c['pause_ms']:g}" for c in sleeps)
            + " ms: "
            + " / ".join(f"{c['us']:.1f}" for c in sleeps)
            + f" us; after {spins[0]['pause_ms']:g} ms of spinning (the core never idle, "
            f"no process of the session on it): {spins[0]['us']:.1f} us "
            f"(x{spins[0]['ratio']:.1f}; one core throughout)"
        )
    rt = results["realtime"]
    if rt:
        print(
            f"\nreal time: {rt['robots']} robots at {rt['rate_hz']:g} Hz for {rt['steps']} "
            f"steps: {rt['late_steps']} missed deadlines (step latency median "
            f"{rt['median_ms']:.1f} ms, p99 {rt['p99_ms']:.1f} ms, max {rt['max_ms']:.1f} ms)"
        )
        if "floor_late_steps" in rt:
            print(
                f"its transport floor in real time: {rt['floor_late_steps']} missed deadlines "
                f"(median {rt['floor_median_ms']:.1f} ms, p99 {rt['floor_p99_ms']:.1f} ms, max "
                f"{rt['floor_max_ms']:.1f} ms)"
            )
    print(f"\nwrote {out / 'bench_runtime.json'}")
    return 0
