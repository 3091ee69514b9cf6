"""``activesense bench soak``: a long session, to see that nothing grows.

Runs one distributed session (default scenario, ``--robots 3``, ``--steps 20000``, lockstep, no
rate: back to back) through the launcher, and samples every ``--interval`` seconds, from this
process (which hosts the embedded router):

- the resident memory of every process of the session (``VmRSS`` and ``RssAnon`` of
  ``/proc/<pid>/status``): the launcher (router), the recorder, the fusion center, each robot
  and the sim;
- the size of ``session.mcap`` (and of the recorder's visualization spool beside it);
- the CPU time of every process so far (its threads', :mod:`activesense.runtime.cpu`), so that
  a cost per step that grows with the step shows (CPU per step early and late);
- the session's step, from the sim's truth messages seen on the router.

At the end it reads the sim's per-step latency (its statistics message in the MCAP: sim step
start to every command applied) and each process's rejected messages and timeouts
(``summary.json``; the processes count them and send them once, at the end, so they are not a
time series). It writes ``soak.csv`` (one row per sample), ``soak.json`` (the figures below and
the configuration) and ``soak.png`` (RSS per process and its change since the warm-up, MCAP
bytes per step, latency rolling median and p99, CPU per step per process against the step;
rejected messages and timeouts per process; RSS growth by kind of memory mapping), and prints
tables: per process, the RSS at the end of the warm-up (``--warmup``, a fraction of the steps)
and at the last step, its growth, and the least-squares slope of RSS against the step over the
samples after the warm-up (and over their second half); the growth by kind of mapping
(``/proc/<pid>/smaps``: heap, small and large anonymous maps, files); CPU per step early and
late. The verdict is ``flat`` when every process's slope is below ``--threshold-mb`` MB per
10,000 steps, else it names the processes that grow.

Not part of the test suite's run (a test runs it for a few hundred steps only): 3-7 min on the
2-core reference machine, and an MCAP of about 0.65 GB in ``--out``/session (replaced by the
next soak into the same ``--out``).

    activesense bench soak [--steps 20000] [--robots 3] [--out results/bench/soak]
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import textwrap
import threading
import time
from array import array
from pathlib import Path
from typing import Any

# launcher first: it sets one BLAS thread per process before numpy loads
from activesense.errors import ActiveSenseError
from activesense.launch_scripts import common, launcher

#: fewest steps of a soak (a shorter one leaves too few samples after its warm-up)
MIN_STEPS = 100
#: the verdict's bound on a process's RSS slope after the warm-up, MB per 10,000 steps
FLAT_MB_PER_10K = 1.0
#: steps of the latency's rolling median and p99 in the figure
LATENCY_WINDOW = 200
#: samples of the MCAP bytes-per-step rolling mean in the figure
RATE_WINDOW = 5
#: the session's folder under --out
SESSION_DIR = "session"
PREFIX = "activesense bench soak"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    common.add_output_arguments(parser, "results/bench/soak")
    parser.add_argument("--scenario", default="default", help="scenario of the session")
    parser.add_argument("--robots", type=int, default=3, help="robots (default 3)")
    parser.add_argument("--steps", type=int, default=20000, help="steps (default 20000)")
    parser.add_argument("--seed", type=int, default=None, help="seed (default: the scenario's)")
    parser.add_argument(
        "--interval", type=float, default=1.0, help="seconds between samples (default 1)"
    )
    parser.add_argument(
        "--warmup",
        type=float,
        default=0.1,
        help="fraction of the steps left out of the slopes as warm-up (default 0.1)",
    )
    parser.add_argument(
        "--threshold-mb",
        type=float,
        default=FLAT_MB_PER_10K,
        help=f"flat: RSS slope below this, MB per 10,000 steps (default {FLAT_MB_PER_10K:g})",
    )
    parser.add_argument(
        "--log-level",
        default="WARNING",
        choices=("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"),
        help="the processes' log level (default WARNING)",
    )


# --------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------


def rss_kb(pid: int) -> tuple[int, int] | None:
    """``(VmRSS, RssAnon)`` of process ``pid`` in kB, from ``/proc/<pid>/status``; None if it
    is gone (or a zombie, which has no memory left)."""
    try:
        text = Path(f"/proc/{int(pid)}/status").read_text()
    except OSError:
        return None
    got = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "RssAnon"):
            got[key] = int(value.split()[0])
    if "VmRSS" not in got:
        return None
    return got["VmRSS"], got.get("RssAnon", got["VmRSS"])


#: anonymous mappings at least this large (kB) are counted apart: glibc's per-thread malloc
#: arenas (64 MB reserved each), Rust's and numba's pools; smaller ones are mostly Python's
#: object arenas (1 MiB) and large single allocations
LARGE_MAP_KB = 2048
#: the memory map of every process is read at the warm-up and then every this many samples
SMAPS_EVERY = 10


def smaps_kb(pid: int) -> dict | None:
    """Resident memory of process ``pid`` by kind of mapping, kB, from ``/proc/<pid>/smaps``:
    ``heap`` (the brk heap: the main thread's malloc arena), ``anon_small`` and ``anon_large``
    (anonymous mappings under / at least :data:`LARGE_MAP_KB`), ``stack``, ``file``
    (libraries, mapped files), and ``anon_maps`` (their count); None if it is gone."""
    try:
        text = Path(f"/proc/{int(pid)}/smaps").read_text()
    except OSError:
        return None
    out = dict.fromkeys(("heap", "anon_small", "anon_large", "stack", "file", "anon_maps"), 0)
    kind, size = "file", 0
    for line in text.splitlines():
        head = line.split(None, 5)
        if not head:
            continue
        if "-" in head[0] and len(head) >= 5 and not head[0].endswith(":"):
            name = head[5].strip() if len(head) > 5 else ""
            if name == "[heap]":
                kind = "heap"
            elif name.startswith("[stack"):
                kind = "stack"
            elif not name or name.startswith("[anon"):
                kind = "anon"
            else:
                kind = "file"
        elif head[0] == "Size:":
            size = int(head[1])
        elif head[0] == "Rss:":
            rss = int(head[1])
            if kind == "anon":
                out["anon_large" if size >= LARGE_MAP_KB else "anon_small"] += rss
                out["anon_maps"] += 1
            else:
                out[kind] += rss
    return out


def _file_size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


class Sampler:
    """Samples of the session's processes' RSS and of its MCAP's size, every ``interval`` s,
    on a thread of its own; the step from the sim's truth messages on ``router``.

    Made by the launcher (``SessionOptions.sampler``,
    :func:`launch_scripts.launcher.run_distributed`)
    once the children are spawned, through :meth:`factory`.

    Parameters
    ----------
    router : zenoh.Session or None
        The embedded router (None: no step is known, every sample has step -1).
    sid : str
        The session id.
    watcher : launch_scripts.launcher.Watch
        The session's children (their names and pids, a respawned one's new pid included).
    mcap : Path
        The session's ``session.mcap``.
    total : int
        The session's steps (for the progress line).
    interval : float
        Seconds between samples.
    quiet : bool
        No progress line on stderr.
    warmup_step : int
        The step from which the memory maps are read (:func:`smaps_kb`).
    """

    def __init__(
        self, router, sid, watcher, mcap: Path, total: int, interval: float, quiet, warmup_step=0
    ):
        from activesense.runtime import messages as m
        from activesense.runtime import protocol as pr

        self.sid = sid
        self.watcher = watcher
        self.mcap = Path(mcap)
        self.spool = self.mcap.with_name(self.mcap.name + ".viz-spool")
        self.total, self.interval, self.quiet = int(total), float(interval), bool(quiet)
        self.step = -1
        #: the processes, in the launcher's order (a respawned one keeps its name)
        self.names = ["launcher"] + [c.name for c in watcher.children]
        #: the samples, flat: per sample t, step, MCAP bytes, spool bytes, then per process
        #: pid, VmRSS kB, RssAnon kB, CPU ns (NaN: not running). Doubles, not dicts: this
        #: process is measured too, and its own record must not be what grows in it
        self._buf = array("d")
        self.count = 0
        #: memory maps (:func:`smaps_kb`) by process: at the warm-up and the latest before the
        #: end, ``{name: (step, pid, kinds)}``
        self.warmup_step = int(warmup_step)
        self.smaps_warmup: dict[str, tuple] = {}
        self.smaps_last: dict[str, tuple] = {}
        self.t0 = time.monotonic()
        self._first_step: tuple[float, int] | None = None
        self._stop = threading.Event()
        self.sub = None
        if router is not None:

            def on_truth(sample) -> None:
                try:
                    k = m.unpack_header(sample.payload.to_bytes()).step
                except Exception:  # noqa: BLE001 - the session's own checks count it
                    return
                if k > self.step:
                    self.step = k

            self.sub = router.declare_subscriber(pr.k_truth(sid), on_truth)
        self.sample()
        self.thread = threading.Thread(target=self._run, name="soak-sampler", daemon=True)
        self.thread.start()

    @classmethod
    def factory(cls, out: Path, total, interval, quiet, warmup_step, into: list):
        """The ``SessionOptions.sampler`` callable of the launcher; the sampler made is appended to
        ``into``."""

        def make(router, sid, watcher):
            mcap = out / "session.mcap"
            s = cls(router, sid, watcher, mcap, total, interval, quiet, warmup_step)
            into.append(s)
            return s

        return make

    def pids(self) -> dict[str, int]:
        """``name -> pid`` of the launcher (this process) and of every child."""
        out = {"launcher": os.getpid()}
        for c in list(self.watcher.children):
            out[c.name] = c.proc.pid
        return out

    def sample(self) -> dict:
        """Take one sample now (a process that has ended is left out of it)."""
        step = self.step
        now = time.monotonic()
        if step >= 0 and self._first_step is None:
            self._first_step = (now, step)
        from activesense.runtime.cpu import thread_times

        rss: dict[str, tuple[int, int, int]] = {}
        cpu: dict[str, tuple[int, int]] = {}
        for name, pid in self.pids().items():
            got = rss_kb(pid)
            if got is not None:
                rss[name] = (pid, got[0], got[1])
                t = thread_times(pid)
                if t is not None:
                    cpu[name] = (pid, t[0] + t[1])
        s: dict[str, Any] = {
            "t_s": now - self.t0,
            "step": step,
            "mcap_bytes": _file_size(self.mcap),
            "spool_bytes": _file_size(self.spool),
            "rss": rss,
            "cpu": cpu,
        }
        nan = math.nan
        self._buf.extend((s["t_s"], step, s["mcap_bytes"], s["spool_bytes"]))
        for name in self.names:
            p, r, a = rss.get(name, (nan, nan, nan))
            self._buf.extend((p, r, a, cpu.get(name, (nan, nan))[1]))
        self.count += 1
        if self.warmup_step <= step < self.total:
            first = not self.smaps_warmup
            into = self.smaps_warmup if first else self.smaps_last
            # the latest every SMAPS_EVERY samples, and at the first one after the warm-up's:
            # a session over in fewer samples (a short one, whose processes, forked warm, start
            # at once) still has both
            if first or not self.smaps_last or self.count % SMAPS_EVERY == 0:
                for name, (p_id, _, _) in rss.items():
                    kinds = smaps_kb(p_id)
                    if kinds is not None:
                        into[name] = (step, p_id, kinds)
        return s

    @property
    def samples(self) -> list[dict]:
        """The samples, each ``{"t_s", "step", "mcap_bytes", "spool_bytes", "rss": {name:
        (pid, VmRSS kB, RssAnon kB)}, "cpu": {name: (pid, CPU ns)}}`` (the processes that
        were running)."""
        width = 4 + 4 * len(self.names)
        out = []
        for i in range(self.count):
            row = self._buf[i * width : (i + 1) * width]
            rss, cpu = {}, {}
            for j, name in enumerate(self.names):
                pid, r, a, c = row[4 + 4 * j : 8 + 4 * j]
                if not math.isnan(pid):
                    rss[name] = (int(pid), int(r), int(a))
                    if not math.isnan(c):
                        cpu[name] = (int(pid), int(c))
            out.append({"t_s": row[0], "step": int(row[1]), "mcap_bytes": int(row[2]),
                        "spool_bytes": int(row[3]), "rss": rss, "cpu": cpu})  # fmt: skip
        return out

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            s = self.sample()
            if not self.quiet:
                self._draw(s)

    def _draw(self, s: dict, final: bool = False) -> None:
        width, k = 30, max(0, min(s["step"], self.total))
        frac = k / self.total if self.total else 0.0
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        eta = ""
        if self._first_step is not None and k > self._first_step[1]:
            t1, k1 = self._first_step
            rate = (k - k1) / max(1e-9, time.monotonic() - t1)
            eta = f" eta {(self.total - k) / rate:6.0f}s"  # from the first step: no start-up
        rss = sum(v[1] for v in s["rss"].values()) / 1024
        sys.stderr.write(
            f"\rsoak [{bar}] {k}/{self.total} {s['t_s']:6.0f}s{eta}  RSS {rss:6.0f} MB  "
            f"mcap {s['mcap_bytes'] / 2**20:6.1f} MB" + ("\n" if final else "")
        )
        sys.stderr.flush()

    def close(self) -> None:
        """Stop sampling (one last sample first)."""
        self._stop.set()
        self.thread.join(timeout=5.0)
        s = self.sample()
        if not self.quiet:
            self._draw(s, final=True)
        if self.sub is not None:
            try:
                self.sub.undeclare()
            except Exception:  # noqa: BLE001 - the router may be closing
                pass


# --------------------------------------------------------------------------------------------
# Analysis
# --------------------------------------------------------------------------------------------


def process_names(samples: list[dict]) -> list[str]:
    """Every process seen in the samples, in the launcher's order (launcher first)."""
    names: list[str] = []
    for s in samples:
        for n in s["rss"]:
            if n not in names:
                names.append(n)
    return names


def _slope(x, y) -> float | None:
    """Least-squares slope of y against x (None with fewer than 3 points or one x)."""
    import numpy as np

    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size < 3 or np.ptp(x) == 0:
        return None
    return float(np.polyfit(x, y, 1)[0])


def memory(samples, steps: int, warmup_step: int, threshold_mb: float) -> dict:
    """Per process: RSS (MB) at the first sample at or after ``warmup_step`` and at the last
    sample before the session's end, growth, least-squares slope over the samples in between
    (MB per 1000 and per 10,000 steps), peak (the recorder's drawing after the end included),
    and ``flat`` (slope below ``threshold_mb`` per 10,000 steps; None if not measured); the
    slope over the second half of those samples beside it (a step of the RSS early on against
    a steady growth). A respawned process is measured on its last pid only."""
    res = {}
    for name in process_names(samples):
        rows = [(s["step"], *s["rss"][name]) for s in samples if name in s["rss"]]
        last_pid = rows[-1][1]
        pids = sorted({r[1] for r in rows})
        steady = [r for r in rows if r[1] == last_pid and warmup_step <= r[0] < steps]
        peak = max(r[2] for r in rows) / 1024
        d: dict = {
            "pids": pids,
            "samples": len(rows),
            "samples_after_warmup": len(steady),
            "peak_mb": peak,
            "peak_anon_mb": max(r[3] for r in rows) / 1024,
        }
        if steady:
            (k0, _, r0, a0), (k1, _, r1, a1) = steady[0], steady[-1]
            slope = _slope([r[0] for r in steady], [r[2] / 1024 for r in steady])
            slope_anon = _slope([r[0] for r in steady], [r[3] / 1024 for r in steady])
            late = steady[len(steady) // 2 :]
            slope_late = _slope([r[0] for r in late], [r[2] / 1024 for r in late])
            d.update(
                warmup_step=k0,
                end_step=k1,
                warmup_mb=r0 / 1024,
                end_mb=r1 / 1024,
                warmup_anon_mb=a0 / 1024,
                end_anon_mb=a1 / 1024,
                growth_mb=(r1 - r0) / 1024,
                growth_mb_per_1000=(r1 - r0) / 1024 / (k1 - k0) * 1000 if k1 > k0 else None,
                slope_mb_per_1000=None if slope is None else slope * 1000,
                slope_mb_per_10000=None if slope is None else slope * 10000,
                slope_anon_mb_per_10000=None if slope_anon is None else slope_anon * 10000,
                slope_late_mb_per_10000=None if slope_late is None else slope_late * 10000,
            )
            d["flat"] = None if slope is None else bool(slope * 10000 < threshold_mb)
        else:
            d["flat"] = None
        res[name] = d
    return res


def verdict(mem: dict, threshold_mb: float) -> dict:
    """``flat`` if every process's slope is below the bound, ``grows`` (naming them) if one
    is above, ``not measured`` (naming them) if a process has too few samples."""
    grows = [n for n, d in mem.items() if d["flat"] is False]
    unknown = [n for n, d in mem.items() if d["flat"] is None]
    if grows:
        word = "grows"
    elif unknown or not mem:
        word = "not measured"
    else:
        word = "flat"
    return {
        "verdict": word,
        "threshold_mb_per_10000_steps": threshold_mb,
        "growing": grows,
        "not_measured": unknown,
    }


def _cpu_between(samples, name: str, a: int, b: int) -> float | None:
    """CPU ms per step of process ``name`` between its first sample at or after step ``a``
    and its last before step ``b`` (same pid; None if there are not two such samples)."""
    rows = [(s["step"], *s["cpu"][name]) for s in samples
            if name in s.get("cpu", {}) and a <= s["step"] < b]  # fmt: skip
    if len(rows) < 2 or rows[0][1] != rows[-1][1] or rows[-1][0] <= rows[0][0]:
        return None
    return (rows[-1][2] - rows[0][2]) / 1e6 / (rows[-1][0] - rows[0][0])


def cpu_figures(samples, steps: int, warmup_step: int) -> dict:
    """Per process: CPU ms per step (all its threads) from the warm-up to the end, over the
    tenth of the steps after the warm-up and over the last tenth, and the ratio of these two
    (a per-step cost growing with the step shows as a ratio above 1)."""
    tenth = max(1, steps // 10)
    res = {}
    for name in process_names(samples):
        early = _cpu_between(samples, name, warmup_step, warmup_step + tenth)
        late = _cpu_between(samples, name, steps - tenth, steps)
        res[name] = {
            "ms_per_step": _cpu_between(samples, name, warmup_step, steps),
            "early_ms_per_step": early,
            "late_ms_per_step": late,
            "early_steps": [warmup_step, warmup_step + tenth],
            "late_steps": [steps - tenth, steps],
            "late_over_early": late / early if early and late is not None else None,
        }
    return res


def by_kind(first: dict, last: dict) -> dict:
    """Per process (the same pid at both): its memory map at the warm-up and at the last read
    before the end (:func:`smaps_kb`, MB) and the growth of each kind between them."""
    res = {}
    for name, (k0, pid0, a) in first.items():
        got = last.get(name)
        if got is None or got[1] != pid0:
            continue
        k1, _, b = got
        res[name] = {
            "from_step": k0,
            "to_step": k1,
            "warmup_mb": {k: v / 1024 for k, v in a.items() if k != "anon_maps"},
            "end_mb": {k: v / 1024 for k, v in b.items() if k != "anon_maps"},
            "growth_mb": {k: (b[k] - a[k]) / 1024 for k in a if k != "anon_maps"},
            "anon_maps": [a["anon_maps"], b["anon_maps"]],
        }
    return res


def mcap_figures(samples, steps: int, warmup_step: int, final_bytes: int) -> dict:
    """The MCAP's bytes per step: of the finished file, and while the session runs (slope of
    its size against the step after the warm-up: the wire messages, the visualization being
    drawn at the end) with the spool of the messages it is drawn from."""
    steady = [s for s in samples if warmup_step <= s["step"] < steps]
    ks = [s["step"] for s in steady]
    wire = _slope(ks, [s["mcap_bytes"] for s in steady])
    spool = _slope(ks, [s["spool_bytes"] for s in steady])
    return {
        "final_bytes": final_bytes,
        "final_bytes_per_step": final_bytes / steps if steps else None,
        "running_bytes_per_step": wire,
        "spool_bytes_per_step": spool,
    }


def _quantiles(lat_ms) -> dict:
    import numpy as np

    if not len(lat_ms):
        return {"median_ms": None, "p99_ms": None, "steps": 0}
    return {
        "median_ms": float(np.median(lat_ms)),
        "p99_ms": float(np.percentile(lat_ms, 99)),
        "steps": len(lat_ms),
    }


def latency_figures(lat_ms) -> dict:
    """Median and p99 of the step latency (ms): all steps, the first and the last tenth."""
    n = len(lat_ms)
    tenth = max(1, n // 10)
    return {
        "all": _quantiles(lat_ms),
        "first_tenth": _quantiles(lat_ms[:tenth]),
        "last_tenth": _quantiles(lat_ms[n - tenth :] if n else lat_ms),
    }


def rolling(lat_ms, window: int = LATENCY_WINDOW):
    """``(step, median, p99)`` arrays of the latency over ``window`` steps (fewer in a session
    shorter than 20 windows: a twentieth of it), every quarter window."""
    import numpy as np

    lat = np.asarray(lat_ms, dtype=float)
    window = max(1, min(window, lat.size // 20))
    if not lat.size:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    view = np.lib.stride_tricks.sliding_window_view(lat, window)[:: max(1, window // 4)]
    centre = np.arange(view.shape[0]) * max(1, window // 4) + window / 2
    return centre, np.median(view, axis=1), np.percentile(view, 99, axis=1)


def rejected(summary: dict) -> dict:
    """Per process: rejected messages (and by reason) and timeouts; the total."""
    per = {
        name: {
            "rejected": int(c.get("rejected", 0)),
            "by_reason": c.get("rejected_by_reason", {}),
            "timeouts": int(c.get("timeouts", 0)),
            "received": int(c.get("received", 0)),
        }
        for name, c in (summary.get("messages") or {}).items()
    }
    return {
        "processes": per,
        "total": sum(v["rejected"] for v in per.values()),
        "timeouts": sum(v["timeouts"] for v in per.values()),
    }


def sim_latency_ms(mcap: Path, sid: str | None = None):
    """The sim's per-step latency (ms, an array) from its statistics message in ``mcap``
    (``sid``: of that session; None: of the one session the file holds)."""
    import numpy as np
    from mcap.reader import make_reader

    from activesense.runtime import messages as m
    from activesense.runtime import protocol as pr

    with open(mcap, "rb") as f:
        topics = None if sid is None else [pr.k_stats(sid, "sim", 0)]
        for _, channel, msg in make_reader(f).iter_messages(topics=topics):
            if channel.topic.endswith("/sim/0/stats"):
                return np.asarray(m.unpack(msg.data).msg.latency_ns, dtype=float) / 1e6
    return np.zeros(0)


# --------------------------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------------------------


def csv_rows(samples, names, lat_ms) -> tuple[list[str], list[list]]:
    """soak.csv: one row per sample: time, step, MCAP and spool bytes, each process's RSS and
    anonymous RSS (MB) and CPU time so far (s, all its threads; each empty when it was not
    running), and the latency median and max of the steps since the previous sample (ms)."""
    import numpy as np

    cols = [n.replace("/", "_") for n in names]
    head = ["t_s", "step", "mcap_bytes", "spool_bytes"]
    head += [f"rss_mb_{c}" for c in cols] + [f"anon_mb_{c}" for c in cols]
    head += [f"cpu_s_{c}" for c in cols]
    head += ["latency_median_ms", "latency_max_ms"]
    rows, prev = [], 0
    lat = np.asarray(lat_ms, dtype=float)
    for s in samples:
        k = min(max(s["step"], 0), lat.size)
        seg = lat[prev:k]
        prev = max(prev, k)
        row = [round(s["t_s"], 3), s["step"], s["mcap_bytes"], s["spool_bytes"]]
        row += [round(s["rss"][n][1] / 1024, 3) if n in s["rss"] else "" for n in names]
        row += [round(s["rss"][n][2] / 1024, 3) if n in s["rss"] else "" for n in names]
        cpu = s.get("cpu", {})
        row += [round(cpu[n][1] / 1e9, 4) if n in cpu else "" for n in names]
        if seg.size:
            row += [round(float(np.median(seg)), 4), round(float(seg.max()), 4)]
        else:
            row += ["", ""]
        rows.append(row)
    return head, rows


def plot(path: Path, samples, names, lat_ms, res: dict) -> Path:
    """soak.png: RSS per process (and its change since the warm-up), MCAP bytes per step,
    latency, rejected messages and timeouts, the growth by kind of memory mapping."""
    import numpy as np

    plt = common.pyplot()
    steps, w = res["steps"], res["warmup_step"]
    fig, ax = plt.subplots(4, 2, figsize=(13, 16))
    a, b = ax[0, 0], ax[0, 1]
    for c, name in enumerate(names):
        pts = [(s["step"], s["rss"][name][1] / 1024) for s in samples
               if name in s["rss"] and 0 <= s["step"] < steps]  # fmt: skip
        if not pts:
            continue
        k, r = (np.asarray(v) for v in zip(*pts, strict=True))
        a.plot(k, r, label=name, lw=1.2, color=f"C{c}")
        d = res["memory"][name]
        if "warmup_mb" in d:
            slope = d.get("slope_mb_per_10000")
            lab = name if slope is None else f"{name}: {slope:+.2f} MB / 10k steps"
            after = k >= d["warmup_step"]
            b.plot(k[after], r[after] - d["warmup_mb"], label=lab, lw=1.2, color=f"C{c}")
    a.set(xlabel="step", ylabel="RSS (MB)", title="resident memory per process (VmRSS)")
    b.axhline(
        res["verdict"]["threshold_mb_per_10000_steps"] * (steps - w) / 10000,
        color="k",
        ls=":",
        lw=1.0,
        label="the flat bound, over the steps after warm-up",
    )
    b.set(xlabel="step", ylabel="MB", title=f"RSS change since step {w} (end of warm-up)")
    for x in (a, b):
        x.axvline(w, color="grey", ls="--", lw=0.8)
        x.grid(alpha=0.3)
        _legend(x, loc="upper left", ncol=2 if x is a else 1)

    a = ax[1, 0]
    sizes = [(s["step"], s["mcap_bytes"], s["spool_bytes"]) for s in samples
             if 0 <= s["step"] < steps]  # fmt: skip
    if len(sizes) > 1:
        k, by, sp = (np.asarray(v, dtype=float) for v in zip(*sizes, strict=True))
        dk = np.diff(k)
        ok = dk > 0
        kk = (k[1:] + k[:-1])[ok] / 2
        for series, lab in ((by, "session.mcap (wire)"), (by + sp, "mcap + visualization spool")):
            rate = np.diff(series)[ok] / dk[ok]
            if rate.size >= RATE_WINDOW:
                rate = np.convolve(rate, np.ones(RATE_WINDOW) / RATE_WINDOW, mode="same")
            a.plot(kk, rate / 1024, label=lab, lw=1.0)
    fb = res["mcap"]["final_bytes_per_step"]
    if fb:
        a.axhline(fb / 1024, color="k", ls=":", lw=1.0,
                  label=f"finished file (visualization drawn) {fb / 1024:.1f} kB")  # fmt: skip
    a.axvline(w, color="grey", ls="--", lw=0.8)
    a.set(xlabel="step", ylabel="kB per step", title="MCAP bytes per step while running")
    a.set_ylim(bottom=0)
    _legend(a)
    a.grid(alpha=0.3)

    a = ax[1, 1]
    c, med, p99 = rolling(lat_ms)
    if c.size:
        win = max(1, min(LATENCY_WINDOW, len(lat_ms) // 20))
        a.plot(c, p99, label=f"p99 over {win} steps", lw=0.8, alpha=0.8, color="C1")
        a.plot(c, med, label=f"median over {win} steps", lw=1.2, color="C0")
    a.axvline(w, color="grey", ls="--", lw=0.8)
    a.set(xlabel="step", ylabel="ms", title="step latency (sim step start to commands in)")
    a.set_ylim(bottom=0)
    _legend(a)
    a.grid(alpha=0.3)

    a = ax[2, 0]
    for c, name in enumerate(names):
        pts = [(s["step"], *s["cpu"][name]) for s in samples
               if name in s.get("cpu", {}) and 0 <= s["step"] < steps]  # fmt: skip
        pts = [p for p in pts if p[1] == pts[-1][1]] if pts else pts  # the last pid's
        if len(pts) < 2:
            continue
        k, _, t = (np.asarray(v, dtype=float) for v in zip(*pts, strict=True))
        dk = np.diff(k)
        ok = dk > 0
        rate = np.diff(t)[ok] / dk[ok] / 1e6
        if rate.size >= RATE_WINDOW:
            rate = np.convolve(rate, np.ones(RATE_WINDOW) / RATE_WINDOW, mode="valid")
            kk = np.convolve((k[1:] + k[:-1])[ok] / 2, np.ones(RATE_WINDOW) / RATE_WINDOW, "valid")
        else:
            kk = (k[1:] + k[:-1])[ok] / 2
        a.plot(kk, rate, label=name, lw=1.0, color=f"C{c}")
    a.axvline(w, color="grey", ls="--", lw=0.8)
    a.set(xlabel="step", ylabel="ms per step", title="CPU per step per process (all threads)")
    a.set_ylim(bottom=0)
    _legend(a, ncol=2)
    a.grid(alpha=0.3)

    a = ax[3, 0]
    rej = res["rejected"]["processes"]
    if rej:
        labels = list(rej)
        x = np.arange(len(labels))
        a.bar(x - 0.2, [rej[n]["rejected"] for n in labels], 0.4, label="rejected")
        a.bar(x + 0.2, [rej[n]["timeouts"] for n in labels], 0.4, label="timeouts")
        a.set_xticks(x, labels, rotation=30, fontsize=8)
        _legend(a)
    top = max([1] + [max(v["rejected"], v["timeouts"]) for v in rej.values()])
    a.set_ylim(0, top * 1.15)
    a.set(ylabel="count (whole session)", title=f"rejected: {res['rejected']['total']}, "
          f"timeouts: {res['rejected']['timeouts']} (whole session)")  # fmt: skip
    a.grid(alpha=0.3, axis="y")

    a = ax[2, 1]
    kinds = res.get("memory_by_kind") or {}
    if kinds:
        labels = list(kinds)
        x = np.arange(len(labels))
        cols = ("heap", "anon_small", "anon_large", "file", "stack")
        width = 0.8 / len(cols)
        for j, col in enumerate(cols):
            a.bar(x - 0.4 + (j + 0.5) * width, [kinds[n]["growth_mb"][col] for n in labels],
                  width, label=col)  # fmt: skip
        a.set_xticks(x, labels, rotation=30, fontsize=8)
        a.axhline(0, color="k", lw=0.6)
        _legend(a, ncol=3)
    a.set(ylabel="MB", title="RSS growth by kind of mapping, warm-up to end")
    a.grid(alpha=0.3, axis="y")

    a = ax[3, 1]
    a.axis("off")
    text = "\n".join(textwrap.fill(t, 78, subsequent_indent="  ") for t in summary_lines(res))
    a.text(0.0, 1.0, text, va="top", ha="left", family="monospace", fontsize=7.5,
           transform=a.transAxes)  # fmt: skip

    v = res["verdict"]
    fig.suptitle(
        f"soak: scenario {res['scenario']}, M = {res['robots']}, {steps} steps in "
        f"{res['wall_s']:.0f} s\nmemory {v['verdict']}"
        + (f" ({', '.join(v['growing'])})" if v["growing"] else "")
        + f": bound {v['threshold_mb_per_10000_steps']:g} MB per 10,000 steps after step {w}"
    )
    fig.tight_layout(rect=(0, 0, 1, 0.975))
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _legend(ax, **kw) -> None:
    """A legend, if anything is labelled."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, **kw)


def _fmt(v, spec=".2f") -> str:
    return "-" if v is None else format(v, spec)


def summary_lines(res: dict) -> list[str]:
    """The soak's figures as lines of text (below the tables, and in the figure)."""
    w = res["warmup_step"]
    lines = [f"RSS (MB) at step {w} -> end, least-squares slope after it (MB / 10k steps):"]
    for name, d in res["memory"].items():
        lines.append(
            f"  {name:9s} {_fmt(d.get('warmup_mb'), '6.1f')} -> {_fmt(d.get('end_mb'), '6.1f')}"
            f"  slope {_fmt(d.get('slope_mb_per_10000'), '+.2f')}"
            f"  {'' if d['flat'] is None else ('flat' if d['flat'] else 'GROWS')}"
        )
    mc = res["mcap"]
    lines.append(
        f"MCAP {mc['final_bytes'] / 2**20:.1f} MB: {_fmt(mc['final_bytes_per_step'], '.0f')} B "
        "per step (finished, visualization drawn);"
    )
    lines.append(
        f"  while running {_fmt(mc['running_bytes_per_step'], '.0f')} B/step wire + "
        f"{_fmt(mc['spool_bytes_per_step'], '.0f')} B/step visualization spool"
    )
    lat = res["latency"]
    for part in ("all", "first_tenth", "last_tenth"):
        q = lat[part]
        lines.append(
            f"latency {part.replace('_', ' '):11s} ({q['steps']} steps): median "
            f"{_fmt(q['median_ms'])} ms, p99 {_fmt(q['p99_ms'])} ms"
        )
    rj = res["rejected"]
    lines.append(f"rejected messages: {rj['total']}; timeouts: {rj['timeouts']}")
    cpu = res.get("cpu") or {}
    grows = [f"{n} x{d['late_over_early']:.2f}" for n, d in cpu.items()
             if d["late_over_early"] is not None]  # fmt: skip
    if grows:
        lines.append("CPU per step, last tenth / first tenth after warm-up:")
        lines.append("  " + ", ".join(grows))
    v = res["verdict"]
    bound = f"{v['threshold_mb_per_10000_steps']:g} MB per 10,000 steps"
    if v["growing"]:
        text = f"memory: GROWS: {', '.join(v['growing'])} (slope above {bound} after step {w})"
    elif v["verdict"] == "flat":
        text = f"memory: flat (every process's slope after step {w} below {bound})"
    else:
        text = "memory: not measured"
    if v["not_measured"]:
        text += f"; too few samples after step {w}: {', '.join(v['not_measured'])}"
    lines.append(text)
    return lines


def print_report(res: dict, file=None) -> None:
    """The tables of the soak's figures, and its verdict."""
    file = file or sys.stdout
    rows = []
    for name, d in res["memory"].items():
        rows.append([
            name, ",".join(map(str, d["pids"])), _fmt(d.get("warmup_mb"), ".1f"),
            _fmt(d.get("end_mb"), ".1f"), _fmt(d.get("growth_mb"), "+.2f"),
            _fmt(d.get("growth_mb_per_1000"), "+.3f"), _fmt(d.get("slope_mb_per_1000"), "+.3f"),
            _fmt(d.get("slope_mb_per_10000"), "+.2f"),
            _fmt(d.get("slope_late_mb_per_10000"), "+.2f"), _fmt(d["peak_mb"], ".1f"),
            {True: "flat", False: "GROWS", None: "-"}[d["flat"]],
        ])  # fmt: skip
    w = res["warmup_step"]
    print(f"RSS per process (MB) after the warm-up (step {w}) and at the end; least-squares "
          "slope over the samples in between", file=file)  # fmt: skip
    common.print_table(
        ["process", "pid", f"RSS @{w}", "RSS end", "growth", "growth/1k steps",
         "slope/1k steps", "slope/10k steps", "2nd half /10k", "peak", "flat"],
        rows, file=file,
    )  # fmt: skip
    kinds = res.get("memory_by_kind") or {}
    if kinds:
        cols = ("heap", "anon_small", "anon_large", "stack", "file")
        print("\ngrowth by kind of mapping (MB, /proc/PID/smaps; heap: the brk heap, anon "
              f"small / large: anonymous maps under / from {LARGE_MAP_KB // 1024} MB)",
              file=file)  # fmt: skip
        common.print_table(
            ["process", "steps"] + list(cols) + ["anon maps"],
            [[n, f"{d['from_step']}-{d['to_step']}"]
             + [_fmt(d["growth_mb"][c], "+.2f") for c in cols]
             + ["{} -> {}".format(*d["anon_maps"])] for n, d in kinds.items()],
            file=file,
        )  # fmt: skip
    cpu = res.get("cpu") or {}
    if cpu:
        d0 = next(iter(cpu.values()))
        print(f"\nCPU per step (ms, all threads) over steps {d0['early_steps'][0]}-"
              f"{d0['early_steps'][1]} and {d0['late_steps'][0]}-{d0['late_steps'][1]}",
              file=file)  # fmt: skip
        common.print_table(
            ["process", "ms/step after warm-up", "early ms/step", "late ms/step",
             "late/early"],
            [[n, _fmt(d["ms_per_step"], ".3f"), _fmt(d["early_ms_per_step"], ".3f"),
              _fmt(d["late_ms_per_step"], ".3f"), _fmt(d["late_over_early"], ".2f")]
             for n, d in cpu.items()],
            file=file,
        )  # fmt: skip
    print("", file=file)
    for line in summary_lines(res)[len(res["memory"]) + 1 :]:
        print(line, file=file)


# --------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------


def _check(args) -> str | None:
    """The first bad flag, as a message (None: all good)."""
    if args.steps < MIN_STEPS:
        return f"--steps {args.steps}: at least {MIN_STEPS}"
    if args.robots < 1:
        return f"--robots {args.robots}: at least 1"
    if not (math.isfinite(args.interval) and 0.01 <= args.interval <= 60):
        return f"--interval {args.interval!r}: expected 0.01 to 60 s"
    if not (math.isfinite(args.warmup) and 0 <= args.warmup < 0.9):
        return f"--warmup {args.warmup!r}: expected a fraction of the steps, 0 to 0.9"
    if not (math.isfinite(args.threshold_mb) and args.threshold_mb > 0):
        return f"--threshold-mb {args.threshold_mb!r}: expected a positive number"
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return f"--out {args.out}: exists and is not a folder"
    return None


def _session_options(args, session: Path, sampler=None) -> launcher.SessionOptions:
    return launcher.SessionOptions(
        robots=args.robots,
        steps=args.steps,
        seed=args.seed,
        out=session,
        overwrite=True,  # the soak's own folder (the previous soak's session is removed first)
        log_level=args.log_level,
        quiet=True,
        sampler=sampler,
    )


def main(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    bad = _check(args)
    if bad:
        print(f"{PREFIX}: {bad}", file=sys.stderr)
        return 2
    probe: list[Sampler] = []
    try:
        scn = launcher.resolve(args.scenario, _session_options(args, Path(args.out) / SESSION_DIR))
    except ActiveSenseError as exc:
        print(f"{PREFIX}: {exc}", file=sys.stderr)
        return 2
    if scn.rate_hz:
        print(f"{PREFIX}: scenario {args.scenario!r} sets rate_hz {scn.rate_hz:g}: a soak runs "
              "back to back (rate_hz = 0)", file=sys.stderr)  # fmt: skip
        return 2
    try:
        out = common.out_dir(args.out)
    except OSError as exc:
        print(f"{PREFIX}: --out {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    session = out / SESSION_DIR
    if session.exists():  # the previous soak's session in this folder
        shutil.rmtree(session)
    warmup_step = int(round(args.warmup * args.steps))
    sampler = Sampler.factory(session, args.steps, args.interval, args.quiet, warmup_step, probe)
    t0 = time.monotonic()
    try:
        rc = launcher.run_session(scn, _session_options(args, session, sampler)).exit
    except ActiveSenseError as exc:
        print(f"{PREFIX}: {exc}", file=sys.stderr)
        return 2
    wall = time.monotonic() - t0
    if not probe:
        print(f"{PREFIX}: the session did not start (exit {rc}), see {session}/logs",
              file=sys.stderr)  # fmt: skip
        return rc or 1
    sampler = probe[0]
    samples = sampler.samples
    mcap = session / "session.mcap"
    summary = {}
    if (session / "summary.json").exists():
        summary = json.loads((session / "summary.json").read_text())
    try:
        lat_ms = sim_latency_ms(mcap, sampler.sid)
    except Exception as exc:  # noqa: BLE001 - a session that failed may leave no statistics
        print(f"{PREFIX}: no step latency in {mcap} ({exc})", file=sys.stderr)
        lat_ms = np.zeros(0)
    names = process_names(samples)
    mem = memory(samples, args.steps, warmup_step, args.threshold_mb)
    res = {
        "scenario": scn.name,
        "robots": scn.robots.count,
        "steps": args.steps,
        "steps_recorded": summary.get("steps"),
        "seed": scn.seed,
        "exit": rc,
        "wall_s": wall,
        "interval_s": args.interval,
        "samples": len(samples),
        "warmup_fraction": args.warmup,
        "warmup_step": warmup_step,
        "memory": mem,
        "memory_by_kind": by_kind(sampler.smaps_warmup, sampler.smaps_last),
        "cpu": cpu_figures(samples, args.steps, warmup_step),
        "verdict": verdict(mem, args.threshold_mb),
        "mcap": mcap_figures(samples, args.steps, warmup_step, _file_size(mcap)),
        "latency": latency_figures(lat_ms),
        "rejected": rejected(summary),
        "session": str(session),
    }
    head, rows = csv_rows(samples, names, lat_ms)
    common.write_csv(out / "soak.csv", head, rows)
    common.write_json(out / "soak.json", res)
    plot(out / "soak.png", samples, names, lat_ms, res)
    if args.json:
        print(common.dumps_json(res))
    else:
        print_report(res)
        print(f"\nwrote {out / 'soak.json'}, {out / 'soak.csv'} and {out / 'soak.png'}")
    if rc == 130:
        print(f"{PREFIX}: interrupted; the figures above are of the steps run", file=sys.stderr)
        return rc
    if rc != 0:
        print(f"{PREFIX}: the session failed (exit {rc}), see {session}/logs", file=sys.stderr)
        return 1
    return 0
