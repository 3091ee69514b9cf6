"""Per-function CPU of a session's processes, measured inside them (``bench profile --timers``).

With ``ACTIVESENSE_TIMERS=DIR`` in its environment, a session process (:func:`activesense.
runtime.process.run_main`) times a fixed set of functions with the CPU clock of its own thread
(``time.thread_time``): the decoding of every message (by type), encoding, publishing, the
mailbox's take-in and wait (the compiled mailbox's waits as wholes), and the numerics of its
role (the fusion step, the sim's sensing and motion, a robot's propagation, reset and ring
turn). It counts from its liveliness token (:meth:`~activesense.runtime.process.Context.
announce`: after its warm-up) to the end of its ``main``, and writes
``DIR/<role>-<id>.json`` (the totals in seconds, the calls, its main thread's CPU over the
same span and the session's steps).

Unlike a sampling profiler it sees every call, and it measures what a call costs where it
runs: in a session, right after the process was woken with its caches cold, which is several
times what the same call costs in a hot loop (``bench runtime`` prints the factor). Each timed
call costs about 1 us more (two clock reads); nested timers count inside each other (``put``
includes the decode).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: the environment variable that turns the timers on (a folder)
ENV = "ACTIVESENSE_TIMERS"


class Timers:
    """The totals of one process (``seconds`` and ``calls`` by label)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.t0: float | None = None  # the main thread's CPU clock when counting began

    def add(self, label: str, dt: float) -> None:
        self.seconds[label] = self.seconds.get(label, 0.0) + dt
        self.calls[label] = self.calls.get(label, 0) + 1

    def start(self) -> None:
        self.seconds.clear()
        self.calls.clear()
        self.t0 = time.thread_time()

    def wrap(self, owner: Any, name: str, label: str | None = None) -> None:
        """Time ``owner.name`` (a function of a module or a class) from now on."""
        f = getattr(owner, name)
        label = label or name
        clock, add = time.thread_time, self.add

        def timed(*a: Any, **k: Any) -> Any:
            t = clock()
            try:
                return f(*a, **k)
            finally:
                add(label, clock() - t)

        timed.__wrapped__ = f  # type: ignore[attr-defined]
        setattr(owner, name, timed)

    def report(self, role: str, ident: str, steps: int) -> dict[str, Any]:
        main = None if self.t0 is None else time.thread_time() - self.t0
        return {
            "role": role,
            "id": ident,
            "steps": int(steps),
            "main_s": main,
            "seconds": self.seconds,
            "calls": self.calls,
        }


def _decode_by_type(t: Timers) -> None:
    from activesense.runtime import messages as m

    decode = m.Codec.decode
    clock = time.thread_time

    def timed(self: m.Codec, *a: Any, **k: Any) -> m.Envelope | None:
        c = clock()
        env = decode(self, *a, **k)
        t.add(f"decode {env.type if env is not None else '(rejected)'}", clock() - c)
        return env

    m.Codec.decode = timed  # type: ignore[method-assign]


def install(role: str) -> Timers | None:
    """Time this process's functions when ``ACTIVESENSE_TIMERS`` is set (None otherwise)."""
    if not os.environ.get(ENV):
        return None
    from activesense.runtime import bus, mailbox, process
    from activesense.runtime import messages as m

    t = Timers()
    _decode_by_type(t)
    t.wrap(m.Codec, "encode", "encode")
    t.wrap(bus.Bus, "publish", "publish (Zenoh put)")
    # a process's messages: encoded and put from Context.send itself on the compiled path
    t.wrap(process.Context, "send", "send (encode + Zenoh put)")
    t.wrap(bus.Inbox, "get", "inbox get (incl. the wait's wake-up)")
    t.wrap(mailbox.Mailbox, "put", "mailbox put (incl. its decode)")
    if mailbox.Mailbox is not mailbox.PyMailbox:  # the compiled waits take in, decode, file
        # and wait inside one C call each: timed as wholes (the inbox's get in them is not seen
        # apart); they decode by Codec.decode, so that each message's decode is still timed
        mailbox.DECODE_BY_CODEC = True
        t.wrap(mailbox.Mailbox, "wait", "mailbox wait (C: take-in, decode, wake-up)")
        t.wrap(mailbox.Mailbox, "wait_one", "mailbox wait_one (C: take-in, decode, wake-up)")
        t.wrap(mailbox.Mailbox, "next", "mailbox next (C: take-in, decode, wake-up)")
        t.wrap(mailbox.Mailbox, "_take_in", "mailbox take-in (C: decode, wake-up)")
    numerics: dict[str, list[tuple[str, str]]] = {
        "fusion": [("activesense.roles.fusion", "step"), ("activesense.roles.ring", "setup")],
        "sim": [("activesense.roles.sim", "sense"), ("activesense.roles.sim", "apply")],
        "robot": [
            ("activesense.roles.robot", "propagate"),
            ("activesense.roles.robot", "reset"),
            ("activesense.roles.ring", "Ring.step"),
        ],
        "recorder": [
            ("activesense.runtime.mcaplog", "SessionLog.record"),
            ("activesense.runtime.mcaplog", "SessionLog.finish"),
        ],
    }
    import importlib

    for mod_name, attr in numerics.get(role, []):
        owner: Any = importlib.import_module(mod_name)
        *path, name = attr.split(".")
        for p in path:
            owner = getattr(owner, p)
        t.wrap(owner, name, f"{mod_name.rsplit('.', 1)[-1]}.{attr}")
    if role == "fusion":
        from activesense.runtime import checkpoint

        t.wrap(checkpoint.Checkpoint, "write", "checkpoint write")
    announce: Callable[..., None] = process.Context.announce

    def counting(self: process.Context) -> None:
        announce(self)
        t.start()

    process.Context.announce = counting  # type: ignore[method-assign]
    return t


def dump(t: Timers | None, role: str, ident: str, steps: int) -> Path | None:
    """Write the totals to ``$ACTIVESENSE_TIMERS/<role>-<ident>.json``."""
    folder = os.environ.get(ENV)
    if t is None or not folder:
        return None
    path = Path(folder) / f"{role}-{ident}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(t.report(role, ident, steps)))
    return path


def summarize(folder: str | Path) -> dict[str, dict[str, Any]]:
    """Per process kind: its processes, main-thread CPU per step and process, and per label the
    CPU per step and process (us), the calls per step and process and the CPU per call (us)."""
    kinds: dict[str, list[dict[str, Any]]] = {}
    for p in sorted(Path(folder).glob("*.json")):
        rep = json.loads(p.read_text())
        kinds.setdefault(rep["role"], []).append(rep)
    out: dict[str, dict[str, Any]] = {}
    for role, reps in kinds.items():
        n = sum(max(r["steps"], 1) for r in reps)  # process-steps
        labels: dict[str, list[float]] = {}
        for r in reps:
            for lab, s in r["seconds"].items():
                acc = labels.setdefault(lab, [0.0, 0.0])
                acc[0] += s
                acc[1] += r["calls"][lab]
        rows = [
            {
                "function": lab,
                "us_per_step": s * 1e6 / n,
                "calls_per_step": c / n,
                "us_per_call": s * 1e6 / c if c else 0.0,
            }
            for lab, (s, c) in sorted(labels.items(), key=lambda kv: -kv[1][0])
        ]
        mains = [r["main_s"] for r in reps if r["main_s"] is not None]
        out[role] = {
            "processes": len(reps),
            "main_us_per_step": sum(mains) * 1e6 / n if mains else None,
            "rows": rows,
        }
    return out
