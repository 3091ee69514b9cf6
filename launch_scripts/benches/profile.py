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

``--perf`` samples the whole machine instead, with Linux ``perf record -a`` (the CPU clock:
this VM has no hardware counters) for ``--seconds`` at ``--rate`` Hz, while the same session
runs, and splits every process kind's CPU (all its processes: every robot, the launcher with
its router) by where the samples fall: the kernel, the Python interpreter, Zenoh's library,
numpy, LAPACK, msgspec, numba's compiled code, libc and the rest; for the Python thread and
for the others. ``perf`` is not a dependency either: ``apt install linux-perf``.

    activesense bench profile --perf [--robots 10] [--seconds 8] [--rate 250]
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
    parser.add_argument(
        "--perf",
        action="store_true",
        help="sample the whole machine with Linux perf, by process kind and library",
    )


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
           str(out / "session"), "--overwrite", "--quiet"]  # fmt: skip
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


def _all_pids(session: str) -> dict[str, list[tuple[int, int]]]:
    """Every process of ``session`` by kind, as (id, pid)."""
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
    return found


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


#: where a perf sample falls, by its shared object (first match; else "other")
LIBRARIES = (
    ("kernel", ("[kernel.kallsyms]", "[vdso]", "[vsyscall]")),
    ("python", ("libpython", "/bin/python")),
    ("zenoh", ("zenoh",)),
    ("numpy", ("/numpy/", "numpy.libs")),
    ("lapack", ("openblas", "lapack", "/scipy/", "scipy.libs")),
    ("msgspec", ("msgspec",)),
    ("numba", ("numba", "[unknown]", "/perf-", "//anon")),
    ("libc", ("libc.so", "libc-", "ld-linux", "libm.so", "libpthread", "libstdc++", "libgcc")),
    ("compression", ("lz4", "zstd", "libz.")),
)


def library_of(dso: str) -> str:
    """The :data:`LIBRARIES` class of a perf sample's shared object (a path or a [name])."""
    for name, marks in LIBRARIES:
        if any(mark in dso for mark in marks):
            return name
    return "other"


def summarize_perf(lines, kinds_of: dict[int, str], seconds: float, rate: int) -> dict:
    """Per process kind (``kinds_of``: pid -> kind; other pids count as ``other``, pid 0 as
    ``idle``), from ``perf script -F pid,tid,ip,dso -G`` lines: its CPU (ms per s of the
    sampling, from the sample count) and, for its Python thread (``main``: tid = pid) and its
    other threads, the share of that thread's samples in each library (:func:`library_of`)."""
    counts: dict[str, dict[str, collections.Counter]] = {}
    total = 0
    for line in lines:
        parts = line.split()
        if len(parts) < 3 or "/" not in parts[0]:
            continue
        pid_s, _, tid_s = parts[0].partition("/")
        try:
            pid, tid = int(pid_s), int(tid_s)
        except ValueError:
            continue
        dso = line.rsplit("(", 1)[-1].rstrip(")\n ") if "(" in line else "[unknown]"
        kind = "idle" if pid == 0 else kinds_of.get(pid, "other")
        thread = "main" if tid == pid else "other"
        counts.setdefault(kind, {"main": collections.Counter(), "other": collections.Counter()})
        counts[kind][thread][library_of(dso)] += 1
        total += 1
    ms_per_sample = 1e3 / rate / seconds  # ms of CPU per s of sampling that one sample stands for
    out: dict = {"samples": total, "kinds": {}}
    for kind, threads in counts.items():
        entry: dict = {}
        for thread, c in threads.items():
            n = sum(c.values())
            entry[thread] = {
                "cpu_ms_per_s": n * ms_per_sample,
                "share": {lib: k / n for lib, k in c.most_common()},
            }
        n = sum(sum(c.values()) for c in threads.values())
        out["kinds"][kind] = {"samples": n, "cpu_ms_per_s": n * ms_per_sample, **entry}
    return out


def _start(args: argparse.Namespace, out: Path, session: str) -> subprocess.Popen:
    steps = 100_000  # long enough; stopped once sampled
    return subprocess.Popen(
        [sys.executable, "-P", "-m", "activesense.launch_scripts.cli", "run", "default", "--robots",
         str(args.robots), "--steps", str(steps), "--session", session, "--out",
         str(out / "session"), "--overwrite", "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip


def _stderr_tail(run: subprocess.Popen) -> str:
    """The end of an ended session's stderr (what it said before it stopped)."""
    return "" if run.stderr is None else run.stderr.read().decode(errors="replace")[-400:]


def _stop(run: subprocess.Popen) -> None:
    run.send_signal(2)
    try:
        run.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        run.kill()


def _tool(args: argparse.Namespace, name: str, hint: str) -> str | None:
    """The sampler ``name``'s path, once the flags are checked (None: said why; exit 2)."""
    if args.robots < 1 or not args.seconds > 0 or args.rate < 1:
        print("bench profile: --robots, --seconds and --rate must be positive", file=sys.stderr)
        return None
    path = shutil.which(name)
    if path is None:
        print(f"bench profile: needs {hint}", file=sys.stderr)
    return path


def _processes(run: subprocess.Popen, session: str, robots: int, deadline: float):
    """Every process of the session by kind, once all are up (None: said why)."""
    found: dict[str, list[tuple[int, int]]] = {}
    while time.monotonic() < deadline and run.poll() is None:
        found = _all_pids(session)
        if len(found) == len(KINDS) and len(found["robot"]) == robots:
            return found
        time.sleep(0.5)
    why = "" if run.poll() is None else f"; the session ended: {_stderr_tail(run)}"
    print(f"bench profile: processes not found ({sorted(found)}){why}", file=sys.stderr)
    return None


def _running(args: argparse.Namespace, out: Path):
    """(the session's launcher, its processes by kind or None when they were not all found)
    once its steps run; the caller stops it (:func:`_stop`)."""
    session = f"profile{int(time.time())}"
    run = _start(args, out, session)
    try:
        deadline = time.monotonic() + 180
        found = _processes(run, session, args.robots, deadline)
        if found is not None:
            _wait_running(out / "session" / "session.mcap", run, deadline)
    except BaseException:
        _stop(run)
        raise
    return run, found


def run_perf(args: argparse.Namespace) -> int:
    """``--perf``: the whole machine sampled with ``perf record -a`` while a session runs."""
    perf = _tool(args, "perf", "Linux perf for --perf (apt install linux-perf)")
    if perf is None:
        return 2
    out = common.out_dir(args.out)
    data = out / "perf.data"
    run, found = _running(args, out)
    try:
        if found is None:
            return 1
        rec = subprocess.run(
            [perf, "record", "-F", str(args.rate), "-a", "-q", "-o", str(data), "--", "sleep",
             str(args.seconds)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )  # fmt: skip
    finally:
        _stop(run)
    if rec.returncode != 0 or not data.exists():
        print(f"bench profile: perf record failed: {rec.stderr.decode(errors='replace')[-400:]}",
              file=sys.stderr)  # fmt: skip
        return 1
    script = subprocess.run(
        [perf, "script", "-i", str(data), "-F", "pid,tid,ip,dso", "-G"],
        capture_output=True, text=True,
    )  # fmt: skip
    if script.returncode != 0:
        print(f"bench profile: perf script failed: {script.stderr[-400:]}", file=sys.stderr)
        return 1
    kinds_of = {pid: kind for kind, procs in found.items() for _, pid in procs}
    kinds_of[run.pid] = "launcher"  # the launcher, with the session's embedded router
    res = summarize_perf(script.stdout.splitlines(), kinds_of, args.seconds, args.rate)
    res.update(robots=args.robots, seconds=args.seconds, rate=args.rate)
    if not args.quiet and not args.json:
        libs = [name for name, _ in LIBRARIES] + ["other"]
        print(
            f"perf record -a at {args.rate} Hz for {args.seconds:g} s ({res['samples']} "
            "samples, both cores): CPU by process kind (ms per s) and where it fell, % of "
            "the thread's samples (main: the Python thread; other: Zenoh's and the rest)"
        )
        rows = []
        order = [*KINDS, "launcher", "other", "idle"]
        for kind in sorted(res["kinds"], key=lambda k: order.index(k) if k in order else 99):
            r = res["kinds"][kind]
            for thread in ("main", "other"):
                if not r[thread]["cpu_ms_per_s"]:  # (both threads are always there)
                    continue
                share = r[thread]["share"]
                rows.append([kind, thread, r[thread]["cpu_ms_per_s"],
                             *[100 * share.get(lib, 0.0) for lib in libs]])  # fmt: skip
        common.print_table(["kind", "thread", "ms/s", *libs], rows)
    common.write_json(out / "perf.json", res)
    if args.json:
        print(common.dumps_json(res))
    else:
        print(f"\nwrote {out / 'perf.json'} (samples: {data})")
    return 0


def main(args: argparse.Namespace) -> int:
    if getattr(args, "timers", False) and getattr(args, "perf", False):
        print("bench profile: --timers and --perf are two different runs; give one",
              file=sys.stderr)  # fmt: skip
        return 2
    if getattr(args, "timers", False):
        return run_timers(args)
    if getattr(args, "perf", False):
        return run_perf(args)
    spy = _tool(args, "py-spy", "py-spy (pip install py-spy)")
    if spy is None:
        return 2
    out = common.out_dir(args.out)
    run, found = _running(args, out)
    try:
        if found is None:
            return 1
        pids = {k: min(v)[1] for k, v in found.items()}  # one of each kind (robot: lowest id)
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
        _stop(run)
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
