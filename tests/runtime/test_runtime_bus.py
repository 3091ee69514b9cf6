"""Bus set-up on loopback: router on a free 127.0.0.1 port, clients relay through it,
liveliness with instance ids, waits with deadlines."""

import time

import numpy as np
import pytest
import zenoh

from activesense.runtime import bus, keys
from activesense.runtime import messages as m
from activesense.runtime import protocol as pr


@pytest.fixture
def router():
    cfg, endpoint = bus.router_config()
    assert endpoint.startswith("tcp/127.0.0.1:")
    assert "127.0.0.1" in cfg.get_json("listen/endpoints")
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    with zenoh.open(cfg):
        yield endpoint


def test_clients_relay_through_the_router_and_see_liveliness(router):
    with bus.Bus(bus.client_config([router])) as a, bus.Bus(bus.client_config([router])) as b:
        alive = bus.AliveSet().attach(a, "s1")
        mail = pr.Mailbox(m.Codec("s1", "fusion/0"))
        mail.attach(a, keys.data("s1", "robot", 7, "command"))
        b.token(keys.alive("s1", "robot", 7))
        assert alive.wait_for([("robot", "7")], timeout=10) == set()
        # a's subscription reaches b through the router on its own time (its token may come
        # first): b publishes once the router has told it of a matching subscriber
        probe = b.session.declare_publisher(keys.data("s1", "robot", 7, "command"))
        until = time.monotonic() + 10
        while not probe.matching_status.matching and time.monotonic() < until:
            time.sleep(0.005)
        codec = m.Codec("s1", "robot/7")
        for k in range(3):
            b.publish(
                keys.data("s1", "robot", 7, "command"),
                codec.encode(m.Command(position=np.array([k, 1.0])), k),
            )
        for k in range(3):
            env = mail.wait_one(m.Command, k, "robot/7", time.monotonic() + 10)
            assert env.msg.position[0] == k
    # b's session closed: its token went with it
    with bus.Bus(bus.client_config([router])) as c:
        alive = bus.AliveSet().attach(c, "s1")
        assert alive.wait_for([("robot", "7")], timeout=0.5) == {("robot", "7")}


def test_a_wait_ends_at_its_deadline(router):
    with bus.Bus(bus.client_config([router])) as a:
        mail = pr.Mailbox(m.Codec("s2", "sim/0"))
        mail.attach(a, keys.streams("s2", "robot", "command"))
        t0 = time.monotonic()
        with pytest.raises(pr.Timeout):
            mail.wait_one(m.Command, 0, "robot/0", time.monotonic() + 0.3)
        assert time.monotonic() - t0 < 5


def test_stale_and_future_steps(router):
    with bus.Bus(bus.client_config([router])) as a, bus.Bus(bus.client_config([router])) as b:
        codec_r = m.Codec("s3", "sim/0")
        mail = pr.Mailbox(codec_r)
        key = keys.data("s3", "robot", 0, "command")
        mail.attach(a, key)
        alive = bus.AliveSet().attach(b, "s3")
        a.token(keys.alive("s3", "sim", 0))
        assert alive.wait_for([("sim", "0")], timeout=10) == set()
        codec = m.Codec("s3", "robot/0")
        for k in (2, 0, 1):  # a later step first: kept for later, not lost
            b.publish(key, codec.encode(m.Command(position=np.zeros(2)), k))
        b.publish(key, b"garbage")
        got = [mail.wait_one(m.Command, k, "robot/0", time.monotonic() + 10).step for k in (0, 1)]
        mail.advance(3)  # step 2 was never waited for: dropped as stale
        assert got == [0, 1]
        assert codec_r.rejected >= 1


def test_client_config_needs_an_endpoint():
    with pytest.raises(ValueError):
        bus.client_config([])


def test_no_credentials_means_a_plain_client(router):
    """ProcessConfig.credentials is "" without --secure: a plain client, relaying as before."""
    cfg = bus.session_config([router], credentials="", role="robot", ident="1")
    assert cfg.get_json("transport/link/tls/connect_certificate") == "null"
    with bus.Bus(cfg) as a, bus.Bus(bus.client_config([router])) as b:
        alive = bus.AliveSet().attach(b, "s4")
        a.token(keys.alive("s4", "robot", 1))
        assert alive.wait_for([("robot", "1")], timeout=10) == set()


def test_an_inbox_is_bounded_and_counts_what_it_drops():
    box = bus.Inbox(limit=3)
    for i in range(5):
        box.put(i)
    assert box.dropped == 2
    got = [box.get(time.monotonic() + 0.1) for _ in range(4)]
    assert got == [0, 1, 2, None]


def test_an_inbox_fed_by_zenoh_keeps_the_newest_when_it_is_taken_from():
    """Zenoh's thread puts samples with the queue's own C put (no check there): past the bound,
    the oldest are dropped when the process next takes one, and counted."""
    box = bus.Inbox(limit=3)
    for i in range(7):
        box._q.put(("k", bytes([i])))  # what the Zenoh callback (the queue's put) does
    got = [box.get(time.monotonic() + 0.05) for _ in range(4)]
    assert box.dropped == 4
    assert got == [("k", bytes([4])), ("k", bytes([5])), ("k", bytes([6])), None]


def test_an_inbox_hands_over_real_samples_as_key_and_payload(router):
    with bus.Bus(bus.client_config([router])) as a, bus.Bus(bus.client_config([router])) as b:
        box = b.inbox("s5/x/**")
        deadline, got = time.monotonic() + 10.0, None
        while got is None and time.monotonic() < deadline:  # until the subscription is routed
            a.publish("s5/x/y", b"\x01\x02")
            got = box.get(time.monotonic() + 0.1)
        assert got == ("s5/x/y", b"\x01\x02")


def test_declared_publishers_are_the_ones_publish_uses(router):
    """Bus.declare makes a key's publisher before its first put (once, however often it is
    declared); publish then sends through it, and what it sends arrives."""
    key = keys.data("s4", "robot", 3, "command")
    with bus.Bus(bus.client_config([router])) as a, bus.Bus(bus.client_config([router])) as b:
        mail = pr.Mailbox(m.Codec("s4", "sim/0"))
        mail.attach(a, key)
        b.declare([key, key])
        b.declare(k for k in [key])  # any iterable, twice over: still the one publisher
        assert list(b._pubs) == [key]
        pub = b._pubs[key]
        until = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < until:
            time.sleep(0.005)
        b.publish(key, m.Codec("s4", "robot/3").encode(m.Command(position=np.ones(2)), 0))
        assert b._pubs[key] is pub  # the declared one, not a second
        env = mail.wait_one(m.Command, 0, "robot/3", time.monotonic() + 10)
        assert env.msg.position.tolist() == [1.0, 1.0]


def test_alive_set_up_and_of_up_follow_every_change():
    """``up()`` and ``of_up(fn)`` are kept between changes of liveliness and made again after
    each one: a token that comes, a second instance, one that goes, a process that leaves."""
    alive = bus.AliveSet()
    calls = []

    def robots(up):
        calls.append(1)
        return frozenset(int(i) for r, i in up if r == "robot")

    assert alive.up() == frozenset() and alive.of_up(robots) == frozenset()
    events = [
        (keys.alive("s", "robot", 0, "a"), True, {0}),
        (keys.alive("s", "sim", 0, "b"), True, {0}),
        (keys.alive("s", "robot", 1, "c"), True, {0, 1}),
        (keys.alive("s", "robot", 1, "d"), True, {0, 1}),  # a second instance of robot 1
        (keys.alive("s", "robot", 1, "c"), False, {0, 1}),  # one of them goes
        (keys.alive("s", "robot", 1, "d"), False, {0}),  # robot 1 left
        (keys.alive("s", "robot", 0, "a"), False, set()),
    ]
    for key, up, want in events:
        alive._box.put((key, up))
        n = len(calls)
        alive.poll()
        assert alive.of_up(robots) == want, (key, up)
        assert alive.of_up(robots) == want and len(calls) == n + 1  # made once, then kept
        assert alive.up() == {m for m, insts in alive.members.items() if insts}
        assert alive.up() is alive.up()
    assert ("sim", "0") in alive.up()
