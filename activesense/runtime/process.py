"""What every session process shares: its configuration, flags, logging, bus and signals."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from activesense.runtime import bus as busmod
from activesense.runtime import keys, timers
from activesense.runtime import messages as m
from activesense.runtime import scenario as scmod


@dataclass(frozen=True)
class ProcessConfig:
    """Configuration of one session process.

    Attributes
    ----------
    scenario : str
        Path of the resolved scenario (JSON written by the launcher, or TOML).
    session : str
        Session id (the second chunk of every key).
    ident : str
        This process's id within its role (robot index; "0" for sim, fusion, recorder).
    connect : tuple of str
        Router endpoints.
    lease_ms : int or None
        Transport lease.
    mode : str
        Zenoh mode: ``client`` of the router, or ``peer`` (direct links; local sessions).
    out : str
        Output folder (recorder: session.mcap; others: unused).
    dataset : str
        MR.CLAM folder (the mrclam player only).
    recording : str
        A recorded session.mcap (the replay player only).
    pace : str
        ``recorded`` (the recorded step times) or ``fast`` (the replay player only).
    credentials : str
        Folder of this session's credentials (``--secure``; paths only, never a secret).
    """

    scenario: str
    session: str
    ident: str = "0"
    connect: tuple = ()
    lease_ms: int | None = None
    mode: str = "client"
    out: str = "."
    dataset: str = ""
    recording: str = ""
    pace: str = "fast"
    credentials: str = ""


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--scenario", required=True, help="resolved scenario (JSON or TOML)")
    p.add_argument("--session", required=True, help="session id")
    p.add_argument("--id", dest="ident", default="0", help="id within the role")
    p.add_argument("--out", default=".", help="output folder")
    p.add_argument("--dataset", default="", help="MR.CLAM dataset folder (mrclam player)")
    p.add_argument("--recording", default="", help="session.mcap to play (replay player)")
    p.add_argument("--pace", choices=("recorded", "fast"), default="fast", help="replay pace")
    p.add_argument("--credentials", default="", help="session credentials folder (--secure)")
    p.add_argument("--log-level", default="WARNING")
    busmod.add_config_arguments(p)
    return p


def config_from_args(args: argparse.Namespace) -> ProcessConfig:
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
        format="%(asctime)s %(name)s[%(process)d] %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    return ProcessConfig(
        scenario=args.scenario,
        session=args.session,
        ident=str(args.ident),
        connect=tuple(args.connect or ()),
        lease_ms=args.lease_ms,
        mode=args.mode,
        out=args.out,
        dataset=args.dataset,
        recording=args.recording,
        pace=args.pace,
        credentials=args.credentials,
    )


class Context:
    """The live pieces of a process: scenario, codec, bus, and its liveliness token."""

    def __init__(self, role: str, cfg: ProcessConfig):
        self.role = role
        self.cfg = cfg
        self.scn = scmod.load(cfg.scenario)
        self.name = f"{role}/{cfg.ident}"
        self.log = logging.getLogger(f"activesense.{role}.{cfg.ident}")
        self.codec = m.Codec.for_scenario(self.scn, cfg.session, self.name, self.log)
        self.bus = busmod.Bus(
            busmod.session_config(
                cfg.connect, cfg.lease_ms, cfg.mode, cfg.credentials or None, role, cfg.ident
            )
        )
        self.timeouts = 0
        self._encoder = m.compiled_encoder()  # None: no compiled path (send() then never fast)
        self._puts: dict[str, Callable[[bytes], None]] = {}  # key -> its publisher's put

    def __enter__(self) -> Context:
        self.bus.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.bus.close()

    def announce(self) -> None:
        """Declare this process's liveliness token (after its subscriptions and warm-up).

        Everything loaded so far (numpy, scipy, numba, zenoh: hundreds of thousands of
        objects) is moved out of the garbage collector's generations first (``gc.freeze``):
        a full collection over them costs tens of milliseconds, in the middle of a step."""
        import gc

        gc.collect()
        gc.freeze()
        self.bus.token(keys.alive(self.cfg.session, self.role, self.cfg.ident))

    def deadline(self, step: int) -> float:
        """Deadline of a wait at ``step``: step_timeout from now (startup_timeout at step 0,
        which also waits out the slowest process's start)."""
        return time.monotonic() + (self.scn.startup_timeout if step == 0 else self.scn.step_timeout)

    def send(self, key: str, msg, step: int) -> None:
        """Encode ``msg`` as of ``step`` (counted by the codec) and publish it on ``key``.

        On the compiled path this is the message's only Python frame: the codec's compiled
        encoder and the key's publisher are called from here, not through
        :meth:`~activesense.runtime.messages.Codec.encode` and
        :meth:`~activesense.runtime.bus.Bus.publish` (two frames more a message, which a
        process pays cold at every wake-up: docs/cpu.md). The bytes are the same."""
        put = self._puts.get(key)
        if put is not None:
            codec = self.codec
            out = self._encoder.encode(msg, codec.session, step, time.time_ns(), codec.sender)
            if out is not None:
                codec.sent += 1
                put(out)
                return
        self.bus.publish(key, self.codec.encode(msg, step))
        if self._encoder is not None:  # the key's publisher, declared by now: direct next time
            self._puts[key] = self.bus.publisher(key).put


#: set by the launcher in its children's environment: its pid
LAUNCHER_PID_ENV = "ACTIVESENSE_LAUNCHER_PID"


def die_with_launcher() -> None:
    """Get SIGTERM when the launcher that spawned this process dies, even by SIGKILL (Linux
    PR_SET_PDEATHSIG), so that no process outlives its session. No-op elsewhere."""
    want = os.environ.get(LAUNCHER_PID_ENV)
    if not want or not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # pragma: no cover
        return
    if os.getppid() != int(want):  # the launcher died before prctl took effect
        raise KeyboardInterrupt("launcher gone")


def run_main(main, description: str) -> None:
    """``python -m`` entry of a process: parse, run, exit 130 on SIGINT/SIGTERM."""
    args = parser(description).parse_args()
    cfg = config_from_args(args)
    busmod.install_signal_handlers()
    prof_dir = os.environ.get("ACTIVESENSE_PROFILE")  # a folder: cProfile each process into it
    try:
        die_with_launcher()
        if prof_dir:
            import cProfile

            name = f"{Path(sys.argv[0]).stem}-{cfg.ident}-{os.getpid()}.prof"
            cProfile.runctx(
                "main(cfg)", globals(), {"main": main, "cfg": cfg}, str(Path(prof_dir) / name)
            )
        else:
            _timed(main, cfg)
    except KeyboardInterrupt:
        sys.exit(130)


#: the role of a process by the stem of its module (``bench profile --timers``)
_ROLE_OF_MODULE = {"center": "fusion", "mrclam": "sim", "replay": "sim"}


def _timed(main, cfg: ProcessConfig) -> None:
    """``main(cfg)``; with ``ACTIVESENSE_TIMERS`` set, its functions timed
    (:mod:`activesense.runtime.timers`)."""
    stem = Path(sys.argv[0]).stem
    role = _ROLE_OF_MODULE.get(stem, stem)
    t = timers.install(role)  # None when they are off
    if t is None:
        main(cfg)
        return
    try:
        main(cfg)
    finally:
        timers.dump(t, role, cfg.ident, scmod.load(cfg.scenario).steps)
