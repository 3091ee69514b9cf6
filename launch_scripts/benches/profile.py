"""``activesense bench profile``: where each process kind of a session spends its CPU.

Runs a distributed session (``activesense run`` as a subprocess, default scenario, M robots,
back to back) and, once it is past its start-up, samples one process of each kind (recorder,
fusion center, sim, one robot) with py-spy (``py-spy record --gil``: only samples that hold the
GIL, i.e. Python code running, not waiting), all four at once for ``--seconds``. For each kind it
writes the folded stacks (``<kind>.folded``, readable by flame-graph tools) and prints the
functions with the largest inclusive share of the samples, and the share of the process's main
thread CPU (from ``/proc``) that the samples stand for. py-spy is not a dependency of the
package: ``pip install py-spy``.

    activesense bench profile [--robots 10] [--seconds 8] [--out results/bench/profile]

``--timers`` measures instead of sampling: it runs a whole session of ``--steps`` steps with
:mod:`activesense.runtime.timers` on in every process (``ACTIVESENSE_TIMERS``) and prints, per
process kind, its main thread's CPU per step and, per timed function (each message type's
decode, encode, publish, the mailbox's take-in, the role's numerics), its CPU per step and per
call, measured where it runs (in the woken process, caches cold). No py-spy needed.

    activesense bench profile --timers [--robots 10] [--steps 300]
"""

from __future__ import annotations

import argparse
import collections
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

from activesense.launch_scripts import common

#: process kinds profiled, by the module each one runs
KINDS = {
    "recorder": "activesense.runtime.recorder",
    "fusion": "activesense.fusion.center",
    "sim": "activesense.agents.sim",
    "robot": "activesense.agents.robot",
}
#: functions of the process skeleton left out of the shares (they contain everything)
_FRAMES = {"<module>", "_run_module_as_main", "_run_code", "run_main", "main"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    common.add_output_arguments(parser, "results/bench/profile")
    parser.add_argument("--robots", type=int, default=10, help="robots of the session")
    parser.add_argument("--seconds", type=int, default=8, help="sampling time, s")
    parser.add_argument("--rate", type=int, default=250, help="py-spy samples per second")
    parser.add_argument("--top", type=int, default=18, help="functions shown per kind")
    parser.add_argument(
        "--timers",
        action="store_true",
        help="time functions inside every process of a whole session instead of sampling",
    )
    parser.add_argument("--steps", type=int, default=300, help="steps of the --timers session")


def run_timers(args: argparse.Namespace) -> int:
    """``--timers``: a session of ``--steps`` with every process timing its functions."""
    import os

    from activesense.runtime import timers

    if args.robots < 1 or args.steps < 1:
        print("bench profile: --robots and --steps must be positive", file=sys.stderr)
        return 2
    out = common.out_dir(args.out)
    folder = out / "timers"
    shutil.rmtree(folder, ignore_errors=True)
    env = dict(os.environ, **{timers.ENV: str(folder)})
    cmd = [sys.executable, "-P", "-m", "activesense.launch_scripts.cli", "run", "default",
           "--robots", str(args.robots), "--steps", str(args.steps), "--out",
           str(out / "session"), "--quiet"]  # fmt: skip
    done = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    if done.returncode != 0:
        print(f"bench profile: the session failed: {done.stderr.decode()[-500:]}", file=sys.stderr)
        return 1
    res = timers.summarize(folder)
    if not args.quiet and not args.json:
        for kind, r in res.items():
            main_us = r["main_us_per_step"]
            print(f"\n{kind} x{r['processes']}: main thread {main_us:.0f} us of CPU per step "
                  "and process (from its liveliness token to its end)")  # fmt: skip
            common.print_table(
                ["function", "us per step", "calls per step", "us per call"],
                [[x["function"], x["us_per_step"], x["calls_per_step"], x["us_per_call"]]
                 for x in r["rows"][: args.top]],
            )  # fmt: skip
    common.write_json(out / "timers.json", {"robots": args.robots, "steps": args.steps,
                                            "kinds": res})  # fmt: skip
    if args.json:
        print(common.dumps_json(res))
    else:
        print(f"\nwrote {out / 'timers.json'}")
    return 0


def _pids(session: str) -> dict[str, int]:
    """One pid per kind among the processes of ``session`` (robot: the lowest id)."""
    found: dict[str, list[tuple[int, int]]] = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            argv = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in argv]
        if session not in args:
            continue
        for kind, module in KINDS.items():
            if module in args:
                ident = int(args[args.index("--id") + 1]) if "--id" in args else 0
                found.setdefault(kind, []).append((ident, int(proc.name)))
    return {k: min(v)[1] for k, v in found.items()}


def _wait_running(mcap: Path, run: subprocess.Popen, deadline: float) -> None:
    """Until the session's steps run: its MCAP has grown for 3 s in a row (past the imports,
    the kernel caches and the first steps of every process)."""
    since, size = None, -1
    while time.monotonic() < deadline and run.poll() is None:
        time.sleep(0.5)
        now = mcap.stat().st_size if mcap.exists() else -1
        if now > size > 0:
            since = since or time.monotonic()
            if time.monotonic() - since >= 3.0:
                return
        else:
            since = None
        size = now


def _main_cpu_ns(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/task/{pid}/schedstat").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 0


def summarize_folded(path: Path, top: int) -> tuple[int, list[tuple[str, float]]]:
    """(samples, [(function, inclusive share)]) of a py-spy raw (folded) file."""
    incl: collections.Counter = collections.Counter()
    total = 0
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        stack, _, n = line.rpartition(" ")
        k = int(n)
        total += k
        names = {fr.split(" (", 1)[0] for fr in stack.split(";")}
        for name in names - _FRAMES:
            incl[name] += k
    return total, [(f, c / total) for f, c in incl.most_common(top)] if total else []


def main(args: argparse.Namespace) -> int:
    if getattr(args, "timers", False):
        return run_timers(args)
    if args.robots < 1 or not args.seconds > 0 or args.rate < 1:
        print("bench profile: --robots, --seconds and --rate must be positive", file=sys.stderr)
        return 2
    spy = shutil.which("py-spy")
    if spy is None:
        print("bench profile: needs py-spy (pip install py-spy)", file=sys.stderr)
        return 2
    out = common.out_dir(args.out)
    session = f"profile{int(time.time())}"
    steps = 100_000  # long enough; stopped once sampled
    run = subprocess.Popen(
        [sys.executable, "-P", "-m", "activesense.launch_scripts.cli", "run", "default", "--robots",
         str(args.robots), "--steps", str(steps), "--session", session, "--out",
         str(out / "session"), "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 180
        pids: dict[str, int] = {}
        while len(pids) < len(KINDS) and time.monotonic() < deadline and run.poll() is None:
            time.sleep(0.5)
            pids = _pids(session)
        if len(pids) < len(KINDS):
            print(f"bench profile: processes not found ({sorted(pids)})", file=sys.stderr)
            return 1
        _wait_running(out / "session" / "session.mcap", run, deadline)
        cpu0 = {k: _main_cpu_ns(p) for k, p in pids.items()}
        spies = {
            k: subprocess.Popen(
                [
                    spy,
                    "record",
                    "--pid",
                    str(p),
                    "--duration",
                    str(int(math.ceil(args.seconds))),
                    "--rate",
                    str(args.rate),
                    "--gil",
                    "--nonblocking",
                    "--format",
                    "raw",
                    "--output",
                    str(out / f"{k}.folded"),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )  # fmt: skip
            for k, p in pids.items()
        }
        for k, p in spies.items():
            _, err = p.communicate(timeout=args.seconds + 60)
            if p.returncode != 0:
                print(f"bench profile: py-spy on {k}: {err.decode(errors='replace')[-300:]}",
                      file=sys.stderr)  # fmt: skip
        cpu1 = {k: _main_cpu_ns(p) for k, p in pids.items()}
    finally:
        run.send_signal(2)
        try:
            run.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            run.kill()
    res = {}
    for kind in KINDS:
        path = out / f"{kind}.folded"
        if not path.exists():
            continue
        total, rows = summarize_folded(path, args.top)
        main_ms_s = (cpu1[kind] - cpu0[kind]) / 1e6 / args.seconds
        res[kind] = {"samples": total, "main_cpu_ms_per_s": main_ms_s, "top": rows}
        if not args.quiet and not args.json:
            print(f"\n{kind} (pid {pids[kind]}): {total} GIL samples in {args.seconds:g} s, "
                  f"main thread {main_ms_s:.0f} ms CPU per s")  # fmt: skip
            common.print_table(["function", "inclusive share"], [[f, s] for f, s in rows])
    common.write_json(out / "profile.json", {"robots": args.robots, "kinds": res})
    if args.json:
        print(common.dumps_json(res))
    else:
        print(f"\nwrote {out / 'profile.json'} and the folded stacks (*.folded)")
    return 0
