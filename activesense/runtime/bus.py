"""Zenoh session set-up of every process, defined once.

The launcher opens a session in router mode on a free port of 127.0.0.1 (listen endpoint set
explicitly: Zenoh listens on every interface otherwise). With that embedded router the session's
processes are Zenoh *peers*: each listens on a free port of 127.0.0.1 of its own, connects to the
router, learns the other peers' locators from the router by gossip and connects to them
directly, so a sample goes publisher -> subscriber in one TCP hop (through the router it is two,
and the router's threads compete for the cores: 0.22 ms instead of 0.35-0.48 ms a hop measured
on a ring of 10 processes here). Multicast scouting is always off; gossip is on only in that
peer mode and only tells of 127.0.0.1 locators. ``--connect tcp/HOST:PORT`` joins an existing
router instead (zenohd or another launcher, on another machine): every process is then a
client of it and every sample goes through it.

Received samples are handed from Zenoh's thread to the process's own thread through an
:class:`Inbox` (a queue); every wait on it has a deadline. Sessions are opened with ``with``
(:class:`Bus` is a context manager) so that the Python callbacks are undeclared at exit (a
process with a declared callback hangs at exit otherwise, docs/architecture.md, "Zenoh").

A secure session (``credentials``: the folder of :func:`activesense.runtime.security.prepare`)
has the router listen on ``tls/127.0.0.1:<port>`` only, with mutual TLS, user/password
authentication and the session's access-control policy; every process is then a client of it
(never a peer: peers would link directly, past the router's access control) with its own
certificate and password, read from the folder, never passed on a command line.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import socket
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from types import FrameType
from typing import Any, TypeVar, cast

import zenoh

from activesense.runtime import keys

_T = TypeVar("_T")

#: how long a session that has published waits before it closes, s (:meth:`Bus.close`)
CLOSE_LINGER_S = 0.1

#: default deadline of a client's connection to the router, ms
CONNECT_TIMEOUT_MS = 10_000


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """The connection flags every process shares (cf. zenoh-python examples/common)."""
    parser.add_argument(
        "--connect",
        "-e",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="router endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    parser.add_argument(
        "--mode",
        choices=("client", "peer"),
        default="client",
        help="client of the router (default) or peer (direct links, local sessions)",
    )
    parser.add_argument(
        "--lease-ms",
        type=int,
        default=None,
        help="transport lease in ms (how soon a hung peer's liveliness disappears)",
    )


def _common(cfg: zenoh.Config, lease_ms: int | None, gossip: bool = False) -> None:
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "true" if gossip else "false")
    if gossip:
        cfg.insert_json5("scouting/gossip/multihop", "false")
    if lease_ms is not None:
        cfg.insert_json5("transport/link/tx/lease", json.dumps(int(lease_ms)))


def _insert(cfg: zenoh.Config, settings: dict[str, Any]) -> None:
    for path, value in settings.items():
        cfg.insert_json5(path, json.dumps(value))


def router_config(
    port: int | None = None,
    host: str = "127.0.0.1",
    lease_ms: int | None = None,
    gossip: bool = False,
    credentials: str | Path | None = None,
) -> tuple[zenoh.Config, str]:
    """(config, endpoint) of a router listening on ``host:port`` only (free port by default);
    ``gossip`` tells connected peers of each other (the peer mode of a local session);
    ``credentials`` (a folder of :mod:`activesense.runtime.security`): listen on TLS only,
    require a client certificate of the session's CA and a user/password of the session, and
    enforce the session's access-control policy (no gossip then)."""
    if credentials is not None and gossip:
        raise ValueError("router_config: gossip lets peers link past the access control")
    port = free_port(host) if port is None else int(port)
    endpoint = f"{'tls' if credentials is not None else 'tcp'}/{host}:{port}"
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("connect/endpoints", "[]")
    _common(cfg, lease_ms, gossip)
    if credentials is not None:
        from activesense.runtime import security

        _insert(cfg, security.router_settings(credentials))
    return cfg, endpoint


def linked_router_config(
    listen: Iterable[str] = (), connect: Iterable[str] = (), lease_ms: int | None = None
) -> tuple[zenoh.Config, str]:
    """(config, endpoint) of the router of one host of several (router per host): it listens
    on a free port of 127.0.0.1 (``endpoint``: this host's processes are its clients) and on
    ``listen`` (the other hosts' routers connect there), and connects to the routers at
    ``connect``. Zenoh's router defaults then hold: a connect is retried (1 s, doubling up to
    4 s) until that router answers and again whenever it goes, without blocking the open;
    routers route between them by link state, so a full mesh of links outlives the loss of
    any one router. No scouting, no gossip: every link is one of these endpoints."""
    cfg, endpoint = router_config(lease_ms=lease_ms)
    cfg.insert_json5("listen/endpoints", json.dumps([endpoint, *listen]))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return cfg, endpoint


def client_config(
    connect: Iterable[str],
    lease_ms: int | None = None,
    credentials: str | Path | None = None,
    role: str | None = None,
    ident: int | str | None = None,
) -> zenoh.Config:
    """A client of the router(s) at ``connect``; never listens, never scouts. ``credentials``:
    TLS endpoints only, with the certificate and password of process ``role``/``ident``."""
    endpoints = list(connect)
    if not endpoints:
        raise ValueError("client_config: no endpoint to connect to")
    if credentials is not None:
        plain = [e for e in endpoints if not str(e).startswith("tls/")]
        if plain:
            raise ValueError(f"client_config: {plain} not TLS: a secure client connects to tls/")
        if role is None:
            raise ValueError("client_config: credentials need the process's role and id")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps(endpoints))
    cfg.insert_json5("connect/timeout_ms", json.dumps(CONNECT_TIMEOUT_MS))
    cfg.insert_json5("connect/exit_on_failure", "true")
    cfg.insert_json5("listen/endpoints", "[]")
    _common(cfg, lease_ms)
    if credentials is not None:
        from activesense.runtime import security

        role = cast(str, role)  # not None: checked above with the credentials
        _insert(cfg, security.client_settings(credentials, role, "0" if ident is None else ident))
    return cfg


def peer_config(connect: Iterable[str], lease_ms: int | None = None) -> zenoh.Config:
    """A peer of a local session: listens on a free port of 127.0.0.1, connects to the router at
    ``connect`` and, through the router's gossip, directly to the session's other peers."""
    endpoints = list(connect)
    if not endpoints:
        raise ValueError("peer_config: no endpoint to connect to")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("connect/endpoints", json.dumps(endpoints))
    cfg.insert_json5("connect/timeout_ms", json.dumps(CONNECT_TIMEOUT_MS))
    cfg.insert_json5("connect/exit_on_failure", "true")
    cfg.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    _common(cfg, lease_ms, gossip=True)
    cfg.insert_json5("scouting/gossip/autoconnect", '{"peer": ["router", "peer"]}')
    return cfg


def session_config(
    connect: Iterable[str],
    lease_ms: int | None = None,
    mode: str = "client",
    credentials: str | Path | None = None,
    role: str | None = None,
    ident: int | str | None = None,
) -> zenoh.Config:
    """The config of a session process by its mode (``client`` or ``peer``); with
    ``credentials`` (a folder, or None / "" for none) a secure client as process
    ``role``/``ident`` (see :func:`client_config`)."""
    credentials = credentials or None
    if mode == "peer":
        if credentials is not None:
            raise ValueError("mode 'peer' with credentials: a secure process is a client")
        return peer_config(connect, lease_ms)
    if mode != "client":
        raise ValueError(f"mode {mode!r}: expected 'client' or 'peer'")
    return client_config(connect, lease_ms, credentials, role, ident)


def config_from_args(args: argparse.Namespace, role: str | None = None) -> zenoh.Config:
    if not args.connect:
        raise ValueError("--connect ENDPOINT is required (the launcher passes its router's)")
    return session_config(
        args.connect,
        args.lease_ms,
        getattr(args, "mode", "client"),
        getattr(args, "credentials", None),
        role,
        getattr(args, "ident", "0"),
    )


#: samples an inbox holds before it drops what comes (a process far behind, or a flood)
INBOX_LIMIT = 20_000


class Inbox:
    """Samples of one subscription, handed to the process's thread; waits have deadlines.

    A :class:`queue.SimpleQueue` whose ``put`` (a C function) is the Zenoh callback itself,
    called on Zenoh's receiving thread (``indirect=False``): a sample costs that thread the GIL
    for one C call and no Python frame, and no Python thread of Zenoh's own is woken in between
    (a Python frame there cost about 13 us a delivery, a callback thread more: ``docs/cpu.md``).
    The sample is turned into ``(key, payload)`` when this process takes it (:meth:`get`).
    Bounded when the process takes from it: with more than ``limit`` samples waiting, the
    oldest beyond the bound are dropped, counted in ``dropped`` and logged (the first, then
    every tenfold); between two takes it grows with what comes (Zenoh's thread runs no check).
    :meth:`put` (items put by this process, e.g. the liveliness changes) drops the new item
    when ``limit`` are waiting."""

    def __init__(self, limit: int = INBOX_LIMIT):
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.limit = int(limit)
        self.dropped = 0

    def put(self, item: Any) -> None:
        if self._q.qsize() < self.limit:
            self._q.put(item)
            return
        self._drop()

    def sample_sink(self) -> zenoh.handlers.Callback[zenoh.Sample]:
        """The Zenoh handler that puts each sample here, on Zenoh's receiving thread (the
        queue's C ``put``, no Python frame: see the class)."""
        return zenoh.handlers.Callback(self._q.put, indirect=False)

    def _drop(self) -> None:
        self.dropped += 1
        if self.dropped in (1, 10, 100, 1000, 10_000) or self.dropped % 100_000 == 0:
            import logging

            logging.getLogger("activesense.runtime.bus").error(
                "inbox full (%d samples): %d dropped so far", self.limit, self.dropped
            )

    def get(self, deadline: float) -> Any:
        """Next item (a sample as ``(key, payload)``), or None when ``deadline``
        (time.monotonic()) passes first."""
        q = self._q
        n = q.qsize()
        if n > self.limit:  # a flood, or a process far behind: keep the newest ``limit``
            for _ in range(n - self.limit):
                q.get_nowait()
                self._drop()
        if n:  # (no queue.Empty raised and caught on every wait)
            item = q.get_nowait()
        else:
            timeout = deadline - time.monotonic()
            if timeout <= 0:
                return None
            try:
                item = q.get(timeout=timeout)
            except queue.Empty:
                return None
        if type(item) is zenoh.Sample:
            return (str(item.key_expr), item.payload.to_bytes())
        return item


class Bus:
    """One process's Zenoh session: publishers by key, subscriptions into inboxes, tokens.

    Use as a context manager; the session closes (and every callback goes) on exit.
    """

    def __init__(self, config: zenoh.Config):
        self._config = config
        self.session: zenoh.Session | None = None
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._subs: list[zenoh.Subscriber[Any]] = []
        self._tokens: list[zenoh.LivelinessToken] = []

    def __enter__(self) -> Bus:
        self.session = zenoh.open(self._config)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open(self) -> zenoh.Session:
        """The session (None outside the ``with`` block: the caller's use of it then fails with
        an AttributeError, as it always has; the cast only tells the checker)."""
        return cast("zenoh.Session", self.session)

    def close(self) -> None:
        """Undeclare the tokens and close the session; a session that has published waits
        CLOSE_LINGER_S first, so that its last samples (a process's end-of-session statistics)
        leave its transmit queue before the link goes (closing at once lost one, now and then,
        on a TLS link to the router)."""
        if self.session is not None and not self.session.is_closed():
            if self._pubs:
                time.sleep(CLOSE_LINGER_S)
            for t in self._tokens:
                try:
                    t.undeclare()
                except Exception:  # already gone with the session
                    pass
            self.session.close()
        self._pubs.clear()
        self._subs.clear()
        self._tokens.clear()

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._publisher(key)
        pub.put(payload)

    def publisher(self, key: str) -> zenoh.Publisher:
        """The publisher of ``key`` (declared now if it was not)."""
        pub = self._pubs.get(key)
        return self._publisher(key) if pub is None else pub

    def _publisher(self, key: str) -> zenoh.Publisher:
        pub = self._pubs[key] = self._open().declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        return pub

    def declare(self, keys: Iterable[str]) -> None:
        """Declare the publishers of ``keys`` now, before the session's first step, rather than
        at their first put (a process's first puts then cost what its later ones do)."""
        for key in keys:
            if key not in self._pubs:
                self._publisher(key)

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> None:
        """Call ``callback(key, payload)`` on Zenoh's thread for every sample on ``key``."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        self._subs.append(self._open().declare_subscriber(key, on_sample))

    def inbox(self, key: str, box: Inbox | None = None) -> Inbox:
        """An :class:`Inbox` (``box``, or a new one) of ``(key, payload)`` for every sample on
        ``key``."""
        box = Inbox() if box is None else box
        self._subs.append(self._open().declare_subscriber(key, box.sample_sink()))
        return box

    def batches(self, key: str, capacity: int = INBOX_LIMIT) -> Batches:
        """A :class:`Batches` of every sample on ``key``: kept by Zenoh in a FIFO channel of
        ``capacity`` samples, taken by this process's thread when it chooses (no Python runs
        on Zenoh's threads, no thread is woken per sample)."""
        sub = self._open().declare_subscriber(key, zenoh.handlers.FifoChannel(int(capacity)))
        self._subs.append(sub)
        return Batches(sub)

    def token(self, key: str) -> None:
        """Declare a liveliness token for the life of the session."""
        self._tokens.append(self._open().liveliness().declare_token(key))

    def watch_alive(self, session_id: str, callback: Callable[[str, bool], None]) -> None:
        """``callback(key, alive)`` for every liveliness token of the session, present ones too."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        liveliness = self._open().liveliness()
        self._subs.append(
            liveliness.declare_subscriber(keys.alive_all(session_id), on_sample, history=True)
        )


#: a :class:`Batches` reader (the recorder) takes what came every this many seconds: it is off
#: the step's critical path, so one wake-up per batch, not per message; an idle recorder checks
#: its open chunk's age as often
BATCH_TICK_S = 0.01


class Batches:
    """Samples of one subscription, taken in batches by the process's own thread.

    For a process off the step's critical path (the recorder): it sleeps ``tick`` s, then
    takes everything that came meanwhile in one go, instead of being woken for each sample.
    When the channel is full (a process ``capacity`` samples behind), Zenoh's receiving thread
    waits for room rather than dropping: nothing is lost, the senders slow down."""

    def __init__(self, sub: zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]]):
        self._sub = sub

    def take(self, limit: int = 10_000) -> list[tuple[str, bytes]]:
        """Up to ``limit`` waiting samples as ``(key, payload)``, oldest first (none: [])."""
        out: list[tuple[str, bytes]] = []
        recv = self._sub.try_recv
        while len(out) < limit:
            s = recv()
            if s is None:
                break
            out.append((str(s.key_expr), s.payload.to_bytes()))
        return out


class AliveSet:
    """Who is up, from liveliness tokens: ``(role, id)`` -> set of instance ids."""

    def __init__(self) -> None:
        self._box = Inbox()
        self.members: dict[tuple[str, str], set[str]] = {}
        #: liveliness changes taken in so far (:meth:`up` and :meth:`of_up` are kept until
        #: the next one)
        self.version = 0
        self._up: tuple[int, frozenset[tuple[str, str]]] = (0, frozenset())
        self._of_up: dict[Callable[[frozenset[tuple[str, str]]], Any], tuple[int, Any]] = {}

    def attach(self, bus: Bus, session_id: str) -> AliveSet:
        bus.watch_alive(session_id, lambda k, up: self._box.put((k, up)))
        return self

    def _drain(self, deadline: float) -> bool:
        item = self._box.get(deadline)
        if item is None:
            return False
        key, up = item
        try:
            _, role, ident, inst = keys.parse_alive(key)
        except ValueError:
            return True
        insts = self.members.setdefault((role, ident), set())
        (insts.add if up else insts.discard)(inst)
        self.version += 1
        return True

    def up(self) -> frozenset[tuple[str, str]]:
        """The ``(role, id)`` of every process up, as of the changes taken in so far. Made
        again only after a change (the waits ask several times a step, and a change is rare)."""
        version, up = self._up
        if version != self.version:
            up = frozenset(m for m, insts in self.members.items() if insts)
            self._up = (self.version, up)
        return up

    def of_up(self, fn: Callable[[frozenset[tuple[str, str]]], _T]) -> _T:
        """``fn(self.up())``, kept until the next change of liveliness (``fn`` is the key:
        pass the same function each time; what it returns should not be changed by callers)."""
        got = self._of_up.get(fn)
        if got is None or got[0] != self.version:
            got = self._of_up[fn] = (self.version, fn(self.up()))
        return cast("_T", got[1])

    def wait_for(
        self, expected: Iterable[tuple[str, str | int]], timeout: float
    ) -> set[tuple[str, str]]:
        """Wait until every ``(role, id)`` of ``expected`` is up; returns those still missing."""
        want = {(r, str(i)) for r, i in expected}
        deadline = time.monotonic() + timeout
        while not want <= self.up():
            if not self._drain(deadline) and time.monotonic() >= deadline:
                break
        return want - self.up()

    def poll(self) -> None:
        """Take in every liveliness change received so far."""
        while self._drain(0.0):
            pass


def install_signal_handlers() -> None:
    """SIGTERM raises KeyboardInterrupt like SIGINT does, so ``with`` blocks close the session."""

    def handler(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
