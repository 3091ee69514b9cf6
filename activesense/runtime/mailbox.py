"""A process's inbox of decoded messages (:class:`Mailbox`), its outbox, and the timeout of
a wait of the step protocol.

:class:`Mailbox` decodes and validates every sample (through the codec, which counts what it
rejects and why), keeps messages of later steps for later, and waits with a deadline. What it
rejects itself, relative to the process's current step (its floor) and to what it already
holds, each counted by reason in the codec:

- ``stale-step``: a step below the floor (on arrival, or kept and never waited for);
- ``future-step``: a step more than ``window`` steps ahead of the floor, so that the store of
  messages kept for later stays bounded (a process that joins a running session, ``joining``,
  takes any step until its first :meth:`Mailbox.advance`, keeping the newest ``window`` steps).
  The newest step of such a message that was valid otherwise is kept in ``Mailbox.ahead``: a
  process that fell behind by more than the window learns where the session is;
- ``duplicate``: the same payload twice (same type, sender and stamp, same bytes), or a
  second message of a type a sender sends once per step;
- ``key``: a sender that does not match the key the message came on (``hw`` keys carry the
  sim's messages);
- ``unexpected-sender``: a message of the waited type and step from someone not waited for;
- ``kept-full``: more than ``max_kept`` messages kept for later.

None of these changes what the valid messages around them give: the waits return the same
messages as without them (tests/runtime/test_runtime_mailbox.py).

:class:`Mailbox` takes, decodes, files and waits in C (``_wire.MailCore``, one call a wait);
:class:`PyMailbox` is the same in Python, its reference in the tests and the path of a package
without its C module (``ACTIVESENSE_WIRE=0`` too).
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Set
from typing import TYPE_CHECKING, Any

from activesense.runtime import messages as m

try:
    from activesense.runtime import _wire
except ImportError:  # installed without its compiled module: the Python path
    _wire = None  # type: ignore[assignment]

#: steps ahead of the current one a message may be (kept for later); beyond: rejected (and
#: MAX_KEPT bounds the count). The lockstep protocol needs 1 (a fast process's next step); a
#: robot whose link came back after a while jumps to the newest step it hears of, which must
#: be within the window: 128 steps is 12.8 s of outage at 10 Hz (further behind, it learns the
#: session's step from ``Mailbox.ahead``).
FUTURE_WINDOW = 128

#: messages kept for later steps at most (per process)
MAX_KEPT = 10_000

#: the compiled mailbox decodes by ``Codec.decode`` (a Python call a message) instead of the
#: codec's compiled decoder directly: set by :func:`activesense.runtime.timers.install`
DECODE_BY_CODEC = False

#: set by the launcher in a respawned process (its restarts so far): its Mailbox joins
RESTARTS_ENV = "ACTIVESENSE_RESTARTS"


def restarts() -> int:
    """How many times the launcher has respawned this process (0: its first run)."""
    try:
        return max(0, int(os.environ.get(RESTARTS_ENV, "0") or 0))
    except ValueError:
        return 0


class Timeout(RuntimeError):
    """A wait of the step protocol passed its deadline."""


def _key_matches(key, sender: str) -> bool:
    """Does ``sender`` publish on data key ``key`` (``activesense/<s>/<role>/<id>/<stream>``)?
    ``hw`` keys carry the sim's (or a hardware driver's, ``hw/<id>``) messages. Keys of
    another form are not checked."""
    ok = _key_senders(str(key))
    return ok is None or sender in ok


@functools.lru_cache(maxsize=4096)
def _key_senders(key: str) -> tuple[str, ...] | None:
    """The senders that may publish on ``key`` (None: any), once per key."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != "activesense":
        return None
    role, ident = parts[2], parts[3]
    if role == "hw":
        return ("sim/0", f"hw/{ident}")
    return (f"{role}/{ident}",)


class _MailboxState:
    """What both mailboxes share: the state, and the paths that are not hot (``wait_up``'s
    outer loop, a joining process's trim, advance). :class:`PyMailbox` adds the hot path in
    Python, :class:`Mailbox` the same in C (``_wire.MailCore``)."""

    codec: m.Codec
    box: Any
    _kept: dict[tuple, list]
    _n_kept: int
    _seen: dict[int, dict[tuple, bytes]]
    floor: int
    ahead: int | None
    window: int | None
    max_kept: int
    joining: bool

    if TYPE_CHECKING:  # the hot path, in PyMailbox (Python) and _wire.MailCore (C)

        def put(self, key, payload) -> m.Envelope | None: ...
        def _take_in(self, deadline: float) -> bool: ...
        def next(self, cls, step: int, senders: Set[str], deadline: float) -> m.Envelope: ...
        def wait(
            self, cls, step: int, senders: set[str], deadline: float
        ) -> dict[str, m.Envelope]: ...
        def wait_one(self, cls, step: int, sender_name: str, deadline: float) -> m.Envelope: ...

    def __init__(
        self,
        codec: m.Codec,
        window: int | None = FUTURE_WINDOW,
        max_kept: int = MAX_KEPT,
        joining: bool | None = None,
    ):
        import zenoh

        from activesense.runtime.bus import Inbox

        if window is not None and (isinstance(window, bool) or int(window) < 1):
            raise ValueError(f"window {window!r}: expected an integer >= 1 or None")
        self.codec = codec
        self.box = Inbox()
        self._kept = {}
        self._n_kept = 0
        self._seen = {}  # step -> (type, sender, stamp) -> bytes
        self.floor = 0  # messages of steps below are stale
        self.ahead = None  # newest step of a valid message beyond the window
        self.window = None if window is None else int(window)
        self.max_kept = int(max_kept)
        if joining is None:
            joining = restarts() > 0
        self.joining = bool(joining)
        self._sample_type = zenoh.Sample  # what Zenoh's thread puts in the inbox
        self._timeout = Timeout
        # the compiled path decodes by the codec's decoder directly, unless the timers are on
        # (bench profile --timers): then by Codec.decode, which they time by message type
        self._decode = codec.decode if DECODE_BY_CODEC else None

    def attach(self, bus, key: str) -> None:
        bus.inbox(key, self.box)

    def _keep_newest(self, n_steps: int) -> None:
        steps = sorted({k for _, k in self._kept})
        for old in steps[:-n_steps]:
            for key in [key for key in self._kept if key[1] == old]:
                for env in self._kept.pop(key):
                    self._n_kept -= 1
                    self.codec.revoke("stale-step", f"{env.type} of step {old}: newer kept")
            self._seen.pop(old, None)

    def wait_up(
        self, cls, step: int, up, deadline: float, suspects=(), poll=0.05, grace=0.2
    ) -> dict[str, m.Envelope]:
        """One ``cls`` of ``step`` from every sender of ``up()`` (called again every ``poll``
        s: who is up now, so that one that leaves is no longer waited for), and from the
        ``suspects`` (up, but silent by an earlier deadline) what they send by then and at
        most ``grace`` s after the others: they are heard from again as soon as they answer,
        and cost at most ``grace`` a step until then."""
        got: dict[str, m.Envelope] = {}
        extra = set(suspects)
        while True:
            need = set(up()) - extra - set(got)
            if not need:
                if extra - set(got):
                    until = min(deadline, time.monotonic() + grace)
                    got.update(self.wait(cls, step, extra - set(got), until))
                return got
            # the suspects are in the set, so what they sent is taken, not turned away
            slice_ = poll if not extra else min(poll, 0.002)
            senders = need | (extra - set(got))
            got.update(self.wait(cls, step, senders, min(deadline, time.monotonic() + slice_)))
            if time.monotonic() >= deadline:
                return got

    def newest(self, cls) -> m.Envelope | None:
        """The newest kept ``cls`` message (of the newest step), after taking in every sample
        that has arrived; None if there is none."""
        step = self.newest_step(cls)
        return None if step is None else self._kept[(cls.TYPE, step)][-1]

    def newest_step(self, cls) -> int | None:
        """The newest step of which a ``cls`` message is kept, after taking in every sample
        that has arrived; None if there is none."""
        while self._take_in(0.0):
            pass
        steps = [k for (t, k) in self._kept if t == cls.TYPE]
        return max(steps) if steps else None

    def advance(self, step: int) -> None:
        """Steps below ``step`` are over: drop what was kept for them, reject what comes (and
        end ``joining``: the window applies from here on)."""
        self.floor = step
        self.joining = False
        for key in [k for k in self._kept if k[1] < step]:
            for env in self._kept.pop(key):
                self._n_kept -= 1
                self.codec.revoke(
                    "stale-step", f"{env.type} of step {env.step} from {env.sender}, not taken"
                )
        for k in [k for k in self._seen if k < step]:
            del self._seen[k]


class PyMailbox(_MailboxState):
    """The mailbox in Python: the reference of :class:`Mailbox` (the tests hold the two to each
    other), and the path where the package was installed without its compiled module or with
    ``ACTIVESENSE_WIRE=0``."""

    def _claim(self, cls, step: int, want, got: dict[str, m.Envelope]) -> None:
        """Take the kept ``cls`` messages of ``step`` into ``got`` (by sender): the first of
        each sender of ``want`` not in it yet; a stranger or a second one is rejected."""
        envs = self._kept.pop((cls.TYPE, step), None)
        if not envs:
            return
        self._n_kept -= len(envs)
        for env in envs:
            if env.sender not in want:
                self.codec.revoke(
                    "unexpected-sender", f"{cls.TYPE} from {env.sender!r} at step {step}"
                )
            elif env.sender in got:
                self.codec.revoke(
                    "duplicate", f"a second {cls.TYPE} from {env.sender} at step {step}"
                )
            else:
                got[env.sender] = env

    def _take_in(self, deadline: float) -> bool:
        """Take in the next sample (by the deadline); False if none came."""
        item = self.box.get(deadline)
        if item is None:
            return False
        self.put(*item)
        return True

    def put(self, key, payload) -> m.Envelope | None:
        """Decode one sample that came on ``key`` and keep it for its wait; returns it, or
        None when rejected (counted by reason in the codec)."""
        env = self.codec.decode(payload, min_step=self.floor)
        if env is None:
            return None
        if key is not None and not _key_matches(key, env.sender):
            self.codec.revoke("key", f"{env.type} from {env.sender!r} on {key!r}")
            return None
        if self.window is not None and not self.joining and env.step > self.floor + self.window:
            self.ahead = env.step if self.ahead is None else max(self.ahead, env.step)
            self.codec.revoke(
                "future-step", f"{env.type} of step {env.step} > {self.floor} + {self.window}"
            )
            return None
        seen = self._seen.setdefault(env.step, {})
        ident = (env.type, env.sender, env.stamp)
        prev = seen.get(ident)
        if prev is not None and prev == payload:
            self.codec.revoke(
                "duplicate", f"{env.type} from {env.sender} at step {env.step}, again"
            )
            return None
        if self._n_kept >= self.max_kept:
            self.codec.revoke("kept-full", f"{self._n_kept} messages kept")
            return None
        if prev is None:
            seen[ident] = payload
        self._kept.setdefault((env.type, env.step), []).append(env)
        self._n_kept += 1
        if self.joining and self.window is not None:
            self._keep_newest(self.window)
        return env

    def wait(self, cls, step: int, senders: set[str], deadline: float) -> dict[str, m.Envelope]:
        """One message of type ``cls`` at ``step`` from every one of ``senders``; returns what
        arrived by the deadline, keyed by sender (a duplicate or a stranger is rejected)."""
        got: dict[str, m.Envelope] = {}
        want = set(senders)
        while True:
            self._claim(cls, step, want, got)
            if len(got) == len(want):  # (got holds senders of want only)
                return got
            if not self._take_in(deadline) and time.monotonic() >= deadline:
                return got

    def next(self, cls, step: int, senders: Set[str], deadline: float) -> m.Envelope:
        """The next message (arrival order) of type ``cls`` at ``step`` from any of ``senders``.

        Raises :class:`Timeout` at the deadline."""
        while True:
            kept = self._kept.get((cls.TYPE, step))
            while kept:
                env = kept.pop(0)
                self._n_kept -= 1
                if env.sender in senders:
                    return env
                self.codec.revoke(
                    "unexpected-sender", f"{cls.TYPE} from {env.sender!r} at step {step}"
                )
            if not self._take_in(deadline) and time.monotonic() >= deadline:
                raise Timeout(f"no {cls.TYPE} of step {step} from {sorted(senders)} in time")

    def wait_one(self, cls, step: int, sender_name: str, deadline: float) -> m.Envelope:
        """:meth:`wait` for one sender, raising :class:`Timeout` at the deadline (every
        process's most frequent wait: no set built for it)."""
        got: dict[str, m.Envelope] = {}
        want = (sender_name,)
        while True:
            self._claim(cls, step, want, got)
            if got:
                return got[sender_name]
            if not self._take_in(deadline) and time.monotonic() >= deadline:
                raise Timeout(f"no {cls.TYPE} of step {step} from {sender_name} by the deadline")


if _wire is not None and m.compiled_path():

    class Mailbox(_wire.MailCore, _MailboxState):
        """One process's inbox of decoded messages, waited on by (type, step, sender).

        Its hot path (``put``, ``_take_in``, ``wait``, ``wait_one``, ``next``) is one C call each
        (``_wire.MailCore``), :class:`PyMailbox`'s line for line; the rest is Python, shared.

        Parameters
        ----------
        codec : Codec
            Decodes, validates and counts.
        window : int or None
            Steps ahead of the current one accepted (kept for later); None: no bound.
        max_kept : int
            Messages kept for later at most.
        joining : bool or None
            The process joins a running session (a restart): until its first :meth:`advance`
            it takes messages of any step (the codec still bounds them by the session's last
            step), keeping those of the newest ``window`` steps only. None (default): joining
            when the launcher has respawned this process (``ACTIVESENSE_RESTARTS`` > 0).
        """

else:
    Mailbox = PyMailbox  # type: ignore[assignment,misc]


class Outbox:
    """Encode (counting) and publish; an optional recorder hook sees every message sent."""

    def __init__(self, bus, codec: m.Codec):
        self.bus = bus
        self.codec = codec

    def send(self, key: str, msg, step: int) -> None:
        self.bus.publish(key, self.codec.encode(msg, step))
