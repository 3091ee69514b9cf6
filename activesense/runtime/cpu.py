"""CPU time of a session's processes, per thread, read from ``/proc`` (Linux).

``/proc/<pid>/task/<tid>/schedstat`` gives each thread's time on a CPU in nanoseconds (its
first field), its time runnable but waiting for a CPU (the second) and how often it was
scheduled (the third: its wake-ups, near enough). A process's main thread is the one whose tid
is its pid (the Python interpreter's own thread); every other thread is Zenoh's (rx, tx, net,
acc) or a library's. :class:`CpuProbe` takes two snapshots of a set of processes at two steps of
a session (the sim's truth of a step, as seen on a Zenoh session in the same process), so that
start-up and shut-down are left out, and gives each process's CPU per step, split main / other,
with its run-queue wait and wake-ups.

Where ``/proc`` has no ``schedstat`` the clock ticks of ``/proc/<pid>/task/<tid>/stat`` (utime
+ stime, 10 ms resolution) are used instead.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

_TICK_NS = 1e9 / (os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100)


def _thread_stat(task: Path) -> tuple[int, int, int] | None:
    """(ns on a CPU, ns waiting for one while runnable, times scheduled) of one thread."""
    try:
        run, wait, slices = (task / "schedstat").read_text().split()[:3]
        return int(run), int(wait), int(slices)
    except (OSError, ValueError):
        pass
    try:  # no schedstat: clock ticks, no run-queue figures
        fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        return int((int(fields[11]) + int(fields[12])) * _TICK_NS), 0, 0  # utime, stime
    except (OSError, ValueError, IndexError):
        return None


def thread_times(pid: int) -> tuple[int, int, int, int] | None:
    """(main thread ns, other threads ns, ns runnable but waiting for a CPU, times scheduled;
    all threads) of process ``pid`` so far; None if it is gone.

    Threads that already ended are not counted (their time is lost to the snapshot)."""
    per = threads(pid)
    return None if per is None else _totals(int(pid), per)


def _totals(pid: int, per: dict[int, tuple[int, int, int]]) -> tuple[int, int, int, int]:
    """(main, other, wait, slices) summed over one reading of :func:`threads`."""
    main = other = wait = slices = 0
    for tid, (run, w, n) in per.items():
        if tid == pid:
            main += run
        else:
            other += run
        wait += w
        slices += n
    return main, other, wait, slices


def threads(pid: int) -> dict[int, tuple[int, int, int]] | None:
    """``tid -> (ns on a CPU, ns runnable but waiting, times scheduled)`` of every thread of
    process ``pid`` now; None if it is gone."""
    base = Path(f"/proc/{int(pid)}/task")
    try:
        tids = os.listdir(base)
    except OSError:
        return None
    out = {}
    for tid in tids:
        st = _thread_stat(base / tid)
        if st is not None:
            out[int(tid)] = st
    return out


def snapshot(pids: dict[str, int]) -> dict[str, tuple]:
    """``name -> (pid, main ns, other ns, wait ns, slices, {tid: (run, wait, slices)})`` of
    every process still there."""
    out: dict[str, tuple] = {}
    for name, pid in pids.items():
        per = threads(pid)
        if per is not None:
            out[name] = (int(pid), *_totals(int(pid), per), per)
    return out


def _deltas(pid: int, t0: dict, t1: dict) -> tuple[int, int, int, int]:
    """(main, other, wait, slices) between two per-thread readings, thread by thread: a thread
    that started in between counts from zero, one that ended in between is left out (its time
    is lost to the second reading; summed totals would go negative then)."""
    diff = {}
    for tid, (r1, w1, s1) in t1.items():
        r0, w0, s0 = t0.get(tid, (0, 0, 0))
        diff[tid] = (r1 - r0, w1 - w0, s1 - s0)
    return _totals(pid, diff)


def per_step(first: dict, last: dict, steps: int) -> dict[str, dict]:
    """Per step, between two snapshots ``steps`` steps apart, of each process: CPU (ms) of its
    main thread, of its other threads and in all; the time its threads were runnable but
    waited for a CPU (ms: the machine's contention) and how often they were scheduled
    (wake-ups). A process whose pid changed between them (respawned) or that is missing from
    either is left out."""
    res = {}
    for name, (pid, m0, o0, w0, s0, *per0) in first.items():
        got = last.get(name)
        if got is None or got[0] != pid or steps < 1:
            continue
        _, m1, o1, w1, s1, *per1 = got
        if per0 and per1:  # thread by thread (threads that ended in between left out)
            dm, do, dw, ds = _deltas(pid, per0[0], per1[0])
        else:
            dm, do, dw, ds = m1 - m0, o1 - o0, w1 - w0, s1 - s0
        main, other = dm / 1e6 / steps, do / 1e6 / steps
        res[name] = {
            "main_ms": main,
            "other_ms": other,
            "total_ms": main + other,
            "runqueue_ms": dw / 1e6 / steps,
            "wakeups": ds / steps,
        }
    return res


class CpuProbe:
    """Snapshots of processes' CPU when the sim's truth of two steps is seen.

    Parameters
    ----------
    session : zenoh.Session
        A session that sees the truth messages (the embedded router).
    key : str
        The key of the truth messages.
    step_of : callable
        ``payload bytes -> step`` (raises on a bad payload, which is ignored).
    pids : callable
        ``() -> {name: pid}``: the processes to measure, looked up at each snapshot (the
        launcher's children, this process included if it is to be measured).
    first, last : int
        Steps at whose truth the snapshots are taken (the truth of ``last`` is sent once every
        command of step ``last - 1`` is in: the sim's closing truth for ``last`` = steps).
    """

    def __init__(self, session, key: str, step_of, pids, first: int, last: int):
        self.first, self.last = int(first), int(last)
        self._pids = pids
        self._step_of = step_of
        self.snaps: dict[int, tuple[float, dict]] = {}
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            k = int(self._step_of(sample.payload.to_bytes()))
        except Exception:  # noqa: BLE001 - not a truth message: the session's checks count it
            return
        if k not in (self.first, self.last):
            return
        with self._lock:
            if k in self.snaps:
                return
            self.snaps[k] = (time.monotonic(), snapshot(self._pids()))

    def close(self) -> None:
        try:
            self.sub.undeclare()
        except Exception:  # noqa: BLE001 - the router may be closing
            pass

    def result(self) -> dict | None:
        """``{"steps", "wall_s", "processes": {name: {main_ms, other_ms, total_ms}}}`` per
        step between the two snapshots, or None if either is missing."""
        a, b = self.snaps.get(self.first), self.snaps.get(self.last)
        if a is None or b is None:
            return None
        steps = self.last - self.first
        return {
            "first_step": self.first,
            "last_step": self.last,
            "steps": steps,
            "wall_s": b[0] - a[0],
            "processes": per_step(a[1], b[1], steps),
        }


def kind_of(name: str) -> str:
    """The kind of a process by its name: ``robot/3`` -> ``robot``, ``sim`` -> ``sim``."""
    return name.split("/", 1)[0]


def summarize(res: dict, deliveries_per_step: float | None = None) -> dict:
    """Per kind of process (robots added up, with their mean): main, other and total CPU per
    step, the whole session's, and its CPU per delivered message (``deliveries_per_step``:
    samples taken in by every process in a step)."""
    kinds: dict[str, dict] = {}
    for name, v in res["processes"].items():
        k = kinds.setdefault(
            kind_of(name),
            {"count": 0, "main_ms": 0.0, "other_ms": 0.0, "runqueue_ms": 0.0, "wakeups": 0.0},
        )
        k["count"] += 1
        for f in ("main_ms", "other_ms", "runqueue_ms", "wakeups"):
            k[f] += v.get(f, 0.0)
    for k in kinds.values():
        k["total_ms"] = k["main_ms"] + k["other_ms"]
        k["each_ms"] = k["total_ms"] / k["count"]
    total = sum(k["total_ms"] for k in kinds.values())
    out = {
        "kinds": kinds,
        "total_ms": total,
        "main_ms": sum(k["main_ms"] for k in kinds.values()),
        "other_ms": sum(k["other_ms"] for k in kinds.values()),
        "runqueue_ms": sum(k["runqueue_ms"] for k in kinds.values()),
        "wakeups": sum(k["wakeups"] for k in kinds.values()),
        "steps": res["steps"],
        "wall_ms_per_step": res["wall_s"] * 1e3 / max(1, res["steps"]),
    }
    if deliveries_per_step:
        out["deliveries_per_step"] = deliveries_per_step
        out["us_per_delivery"] = total * 1e3 / deliveries_per_step
    return out
