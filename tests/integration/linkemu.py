"""A link emulator of the tests: hosts in network namespaces, a TCP relay that delays the bytes
of a link (delay, jitter, loss), and ``tbf`` rate limits on a veth.

This kernel has no ``sch_netem`` (no delay, no loss qdisc), so a degraded link is emulated on
the path itself:

- **delay, jitter**: a relay (:class:`Relay`, or this file run as a program) between a host's
  namespace and the router. Every chunk of bytes it reads is written on after ``delay`` plus a
  uniform jitter in ``[-jitter, +jitter]``, each direction on its own (a 50 ms delay is a
  100 ms round trip). TCP keeps the byte order, so a chunk never overtakes the one before it:
  its release time is at least the previous chunk's (jitter delays, it never reorders).
- **loss**: TCP does not lose bytes; what a lost segment costs a reliable link is the time to
  retransmit it, with every byte behind it held back (head-of-line blocking). The relay cuts
  a chunk into segments of :data:`MSS` bytes; each is lost with probability ``loss``; a chunk
  with a lost segment is held back by one retransmission timeout (``rto``, Linux's minimum
  200 ms), doubled for every retransmission lost again (with the same probability). That is
  the pessimistic recovery (a timeout, not a fast retransmit after 3 duplicate acks: Zenoh's
  messages are small, a lost one is mostly the last of its burst).
- **rate**: ``tbf`` on both ends of a veth (:func:`rate_limit`): a token bucket of ``rate``
  with a queue of ``latency`` (packets that would wait longer are dropped: real TCP losses).

Namespaces: :class:`Host` (a namespace with one veth link to the test's own namespace) and
:class:`Lan` (namespaces on one bridge, in a namespace of its own). Addresses are of
10.231.0.0/16, inside those namespaces and veths only. Each is removed by ``close`` (use them
with ``with`` or in a fixture's ``finally``).

Run as a program (``python tests/integration/linkemu.py --listen H:P --to H:P ...``) the relay
prints ``listening HOST:PORT`` once it accepts, and its counters as JSON on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field, fields

#: bytes of one TCP segment (Ethernet MTU 1500 less IP and TCP headers with timestamps)
MSS = 1448
#: Linux's minimum retransmission timeout, s
RTO_MIN = 0.2


def available() -> bool:
    """Can this process make namespaces (root, iproute2, tc)?"""
    import os

    return os.geteuid() == 0 and shutil.which("ip") is not None and shutil.which("tc") is not None


def ip(*args: str, ns: str | None = None) -> None:
    cmd = ["ip", *args] if ns is None else ["ip", "netns", "exec", ns, "ip", *args]
    subprocess.run(cmd, check=True, capture_output=True)


def free_port_in(ns: str, host: str) -> int:
    """A TCP port free on ``host`` in namespace ``ns`` right now."""
    code = f"import socket; s = socket.socket(); s.bind(({host!r}, 0)); print(s.getsockname()[1])"
    out = subprocess.run(
        ["ip", "netns", "exec", ns, sys.executable, "-P", "-c", code],
        check=True,
        capture_output=True,
        text=True,
    )
    return int(out.stdout.strip())


def rate_limit(dev: str, rate: str, ns: str | None = None, burst="4kb", latency="400ms") -> None:
    """A ``tbf`` root qdisc on ``dev`` (in namespace ``ns``): egress at ``rate`` (e.g.
    ``64kbit``), a bucket of ``burst``, packets queued at most ``latency`` (dropped beyond)."""
    cmd = ["tc", "qdisc", "replace", "dev", dev, "root", "tbf", "rate", rate, "burst", burst,
           "latency", latency]  # fmt: skip
    if ns is not None:
        cmd = ["ip", "netns", "exec", ns, *cmd]
    subprocess.run(cmd, check=True, capture_output=True)


def qdisc_stats(dev: str, ns: str | None = None) -> dict:
    """Bytes sent and packets dropped by the root qdisc of ``dev`` (``tc -s -j``)."""
    cmd = ["tc", "-s", "-j", "qdisc", "show", "dev", dev]
    if ns is not None:
        cmd = ["ip", "netns", "exec", ns, *cmd]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    q = json.loads(out)[0]
    return {"bytes": q.get("bytes", 0), "packets": q.get("packets", 0), "drops": q.get("drops", 0)}


def _tag() -> str:
    return uuid.uuid4().hex[:6]


def _net() -> int:
    """A /24 of 10.231.0.0/16 for one fixture (random: tests may run side by side)."""
    return random.SystemRandom().randrange(1, 255)


class Host:
    """A namespace ``name`` with a veth link to this process's namespace: this side
    ``host_if`` at ``host_ip``, the namespace's side at ``ip``; loopback up."""

    def __init__(self):
        tag = _tag()
        self.name, self.host_if, self.ns_if = f"as{tag}", f"ash{tag}", f"asn{tag}"
        n = _net()
        self.host_ip, self.ip = f"10.231.{n}.1", f"10.231.{n}.2"
        ip("netns", "add", self.name)
        try:
            ip("link", "add", self.host_if, "type", "veth", "peer", "name", self.ns_if)
            ip("link", "set", self.ns_if, "netns", self.name)
            ip("addr", "add", f"{self.host_ip}/30", "dev", self.host_if)
            ip("link", "set", self.host_if, "up")
            ip("addr", "add", f"{self.ip}/30", "dev", self.ns_if, ns=self.name)
            ip("link", "set", self.ns_if, "up", ns=self.name)
            ip("link", "set", "lo", "up", ns=self.name)
        except BaseException:
            self.close()
            raise

    def rate_limit(self, rate: str, **kw) -> None:
        """``tbf`` at ``rate`` on both ends of the link (each direction)."""
        rate_limit(self.host_if, rate, **kw)
        rate_limit(self.ns_if, rate, ns=self.name, **kw)

    def exec(self, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.name, *argv]

    def close(self) -> None:
        subprocess.run(["ip", "link", "del", self.host_if], capture_output=True)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)

    def __enter__(self) -> Host:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Lan:
    """``n`` namespaces (hosts) on one Ethernet segment: a bridge in a namespace of its own,
    host ``i`` at ``ips[i]`` (10.231.N.(i+1)/24) on its ``eth0``, loopback up."""

    def __init__(self, n: int):
        tag = _tag()
        self.switch = f"asl{tag}"
        self.names = [f"as{tag}h{i}" for i in range(n)]
        net = _net()
        self.ips = [f"10.231.{net}.{i + 1}" for i in range(n)]
        self._made: list[str] = []
        try:
            ip("netns", "add", self.switch)
            self._made.append(self.switch)
            ip("link", "add", "br0", "type", "bridge", ns=self.switch)
            ip("link", "set", "br0", "up", ns=self.switch)
            for i, (name, addr) in enumerate(zip(self.names, self.ips, strict=True)):
                ip("netns", "add", name)
                self._made.append(name)
                port = f"asp{tag}{i}"
                ip("link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", name)
                ip("link", "set", port, "netns", self.switch)
                ip("link", "set", port, "master", "br0", ns=self.switch)
                ip("link", "set", port, "up", ns=self.switch)
                ip("addr", "add", f"{addr}/24", "dev", "eth0", ns=name)
                ip("link", "set", "eth0", "up", ns=name)
                ip("link", "set", "lo", "up", ns=name)
        except BaseException:
            self.close()
            raise

    def exec(self, i: int, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.names[i], *argv]

    def close(self) -> None:
        # deleting a namespace deletes its veth ends, and with them their peers
        for name in reversed(self._made):
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
        self._made.clear()

    def __enter__(self) -> Lan:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# The relay
# --------------------------------------------------------------------------------------------


@dataclass
class Impairment:
    """What the relay does to each direction of a link: ``delay`` and ``jitter`` (s),
    ``loss`` (probability per segment of :data:`MSS` bytes), ``rto`` (s, the cost of one
    loss), ``seed`` of the draws."""

    delay: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0
    rto: float = RTO_MIN
    seed: int = 0

    def __post_init__(self):
        for name in ("delay", "jitter", "rto"):
            v = getattr(self, name)
            if not 0.0 <= v < 60.0:
                raise ValueError(f"Impairment.{name} {v!r}: expected 0 <= s < 60")
        if self.jitter > self.delay:
            raise ValueError(f"Impairment.jitter {self.jitter!r} > delay {self.delay!r}")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"Impairment.loss {self.loss!r}: expected 0 <= p < 1")


@dataclass
class Counters:
    """What went through the relay, both directions summed: connections, bytes, chunks,
    chunks held back by a loss, and the time they were held back (s)."""

    connections: int = 0
    bytes: int = 0
    chunks: int = 0
    lost: int = 0
    held_s: float = 0.0
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def as_dict(self) -> dict:
        with self.lock:
            d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "lock"}
        d["held_s"] = round(d["held_s"], 3)
        return d


class _Pipe:
    """One direction of one connection: a reader that stamps each chunk with its release
    time, a writer that sends it then (in order)."""

    def __init__(self, src: socket.socket, dst: socket.socket, imp: Impairment, rng, counters):
        self.src, self.dst, self.imp, self.rng, self.counters = src, dst, imp, rng, counters
        self.queue: deque = deque()
        self.cond = threading.Condition()
        self.last = 0.0
        self.done = threading.Event()
        self.threads = [
            threading.Thread(target=self._read, daemon=True),
            threading.Thread(target=self._write, daemon=True),
        ]
        for t in self.threads:
            t.start()

    def _hold(self, n: int) -> tuple[float, bool]:
        """The extra time a chunk of ``n`` bytes is held back by losses."""
        p = self.imp.loss
        if p <= 0.0:
            return 0.0, False
        segments = max(1, -(-n // MSS))
        if self.rng.random() >= 1.0 - (1.0 - p) ** segments:
            return 0.0, False
        hold, rto = 0.0, self.imp.rto
        while True:  # the retransmission itself may be lost: backed off, twice as long
            hold += rto
            rto *= 2.0
            if self.rng.random() >= p:
                return hold, True

    def _release_time(self, n: int) -> float:
        imp = self.imp
        hold, lost = self._hold(n)
        t = time.monotonic() + imp.delay + hold
        if imp.jitter:
            t += self.rng.uniform(-imp.jitter, imp.jitter)
        t = max(t, self.last)  # TCP: never before the bytes ahead of it
        self.last = t
        with self.counters.lock:
            self.counters.bytes += n
            self.counters.chunks += 1
            if lost:
                self.counters.lost += 1
                self.counters.held_s += hold
        return t

    def _read(self) -> None:
        try:
            while True:
                data = self.src.recv(65536)
                if not data:
                    break
                t = self._release_time(len(data))
                with self.cond:
                    self.queue.append((t, data))
                    self.cond.notify()
        except OSError:
            pass
        with self.cond:
            self.queue.append((0.0, None))
            self.cond.notify()

    def _write(self) -> None:
        broken = False
        while True:
            with self.cond:
                while not self.queue:
                    self.cond.wait()
                t, data = self.queue.popleft()
            if data is None:
                break
            if broken:
                continue
            wait = t - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            try:
                self.dst.sendall(data)
            except OSError:  # the far end is gone: stop reading what it would not get
                broken = True
                _shutdown(self.src, socket.SHUT_RD)
        # every byte read is delivered before the end of this direction is passed on (the
        # other direction goes on: a Close still in flight is not overtaken by a reset)
        _shutdown(self.dst, socket.SHUT_WR)
        self.done.set()


def _shutdown(s: socket.socket, how: int) -> None:
    try:
        s.shutdown(how)
    except OSError:
        pass


class Relay:
    """A TCP relay from ``listen`` (host, port; port 0: a free one) to ``target`` (host, port)
    with the impairment ``imp`` on each direction of every connection."""

    def __init__(self, listen: tuple[str, int], target: tuple[str, int], imp: Impairment):
        self.target, self.imp = target, imp
        self.counters = Counters()
        self.rng = random.Random(imp.seed)
        self.sock = socket.create_server(listen, reuse_port=False)
        self.address = self.sock.getsockname()[:2]
        self._conns: list[socket.socket] = []
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                a, _ = self.sock.accept()
            except OSError:
                return
            try:
                b = socket.create_connection(self.target, timeout=5.0)
            except OSError:
                a.close()
                continue
            b.settimeout(None)
            for s in (a, b):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._conns += [a, b]
            with self.counters.lock:
                self.counters.connections += 1
            # each direction draws from its own generator (threads), seeded from the relay's
            pipes = [
                _Pipe(a, b, self.imp, random.Random(self.rng.random()), self.counters),
                _Pipe(b, a, self.imp, random.Random(self.rng.random()), self.counters),
            ]
            threading.Thread(target=self._close_when_done, args=(a, b, pipes), daemon=True).start()

    @staticmethod
    def _close_when_done(a: socket.socket, b: socket.socket, pipes: list[_Pipe]) -> None:
        for p in pipes:
            p.done.wait()
        a.close()
        b.close()

    def close(self) -> None:
        self._closed.set()
        self.sock.close()
        for s in self._conns:
            try:
                s.close()
            except OSError:
                pass


def _addr(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="TCP relay with delay, jitter and loss (tests)")
    p.add_argument("--listen", required=True, type=_addr, help="HOST:PORT (PORT 0: a free one)")
    p.add_argument("--to", required=True, type=_addr, help="HOST:PORT to relay to")
    p.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay, each direction")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="uniform jitter, +-")
    p.add_argument("--loss", type=float, default=0.0, help="loss probability per segment")
    p.add_argument("--rto-ms", type=float, default=RTO_MIN * 1e3, help="cost of one loss")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    imp = Impairment(a.delay_ms / 1e3, a.jitter_ms / 1e3, a.loss, a.rto_ms / 1e3, a.seed)
    relay = Relay(a.listen, a.to, imp)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    print(f"listening {relay.address[0]}:{relay.address[1]}", flush=True)
    while not stop.wait(0.2):
        pass
    relay.close()
    print(json.dumps(relay.counters.as_dict()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
