"""A process's inbox of decoded messages (:class:`Mailbox`), its outbox, and the timeout of
a wait of the step protocol.

:class:`Mailbox` decodes and validates every sample (through the codec, which counts what it
rejects and why), keeps messages of later steps for later, rejects stale ones, duplicates and
strangers, and waits with a deadline.
"""

from __future__ import annotations

import time

from activesense.runtime import messages as m


class Timeout(RuntimeError):
    """A wait of the step protocol passed its deadline."""


class Mailbox:
    """One process's inbox of decoded messages, waited on by (type, step, sender).

    Parameters
    ----------
    codec : Codec
        Decodes, validates and counts.
    """

    def __init__(self, codec: m.Codec):
        from activesense.runtime.bus import Inbox

        self.codec = codec
        self.box = Inbox()
        self._kept: dict[tuple, list] = {}
        self.floor = 0  # messages of steps below are stale

    def attach(self, bus, key: str) -> None:
        bus.subscribe(key, lambda k, p: self.box.put((k, p)))

    def _take_in(self, deadline: float) -> bool:
        item = self.box.get(deadline)
        if item is None:
            return False
        _, payload = item
        env = self.codec.decode(payload, min_step=self.floor)
        if env is not None:
            self._kept.setdefault((env.type, env.step), []).append(env)
        return True

    def wait(self, cls, step: int, senders: set[str], deadline: float) -> dict[str, m.Envelope]:
        """One message of type ``cls`` at ``step`` from every one of ``senders``; returns what
        arrived by the deadline, keyed by sender (a duplicate or a stranger is rejected)."""
        got: dict[str, m.Envelope] = {}
        want = set(senders)
        while True:
            for env in self._kept.pop((cls.TYPE, step), []):
                if env.sender not in want:
                    self.codec.reject(f"{cls.TYPE} from unexpected sender {env.sender!r}")
                elif env.sender in got:
                    self.codec.reject(f"duplicate {cls.TYPE} from {env.sender} at step {step}")
                else:
                    got[env.sender] = env
            if want <= set(got):
                return got
            if not self._take_in(deadline) and time.monotonic() >= deadline:
                return got

    def next(self, cls, step: int, senders: set[str], deadline: float) -> m.Envelope:
        """The next message (arrival order) of type ``cls`` at ``step`` from any of ``senders``.

        Raises :class:`Timeout` at the deadline."""
        while True:
            kept = self._kept.get((cls.TYPE, step), [])
            while kept:
                env = kept.pop(0)
                if env.sender in senders:
                    return env
                self.codec.reject(f"{cls.TYPE} from unexpected sender {env.sender!r}")
            if not self._take_in(deadline) and time.monotonic() >= deadline:
                raise Timeout(f"no {cls.TYPE} of step {step} from {sorted(senders)} in time")

    def wait_one(self, cls, step: int, sender_name: str, deadline: float) -> m.Envelope:
        got = self.wait(cls, step, {sender_name}, deadline)
        if sender_name not in got:
            raise Timeout(f"no {cls.TYPE} of step {step} from {sender_name} by the deadline")
        return got[sender_name]

    def advance(self, step: int) -> None:
        """Steps below ``step`` are over: drop what was kept for them, reject what comes."""
        self.floor = step
        for key in [k for k in self._kept if k[1] < step]:
            for env in self._kept.pop(key):
                self.codec.reject(f"stale {env.type} of step {env.step} from {env.sender}")


class Outbox:
    """Encode (counting) and publish; an optional recorder hook sees every message sent."""

    def __init__(self, bus, codec: m.Codec):
        self.bus = bus
        self.codec = codec

    def send(self, key: str, msg, step: int) -> None:
        self.bus.publish(key, self.codec.encode(msg, step))
