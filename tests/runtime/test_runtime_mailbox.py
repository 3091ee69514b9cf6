"""Mailbox: bad messages interleaved into a recorded valid stream change nothing of what the
waits return; stale, future (beyond the window), duplicate, key-mismatched messages and an
overfull store are rejected by reason; a joining process keeps the newest steps only."""

from __future__ import annotations

import functools
import logging
import time
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from test_runtime_fuzz import MUTATORS

from activesense.runtime import inprocess
from activesense.runtime import mailbox as mb
from activesense.runtime import messages as m
from activesense.runtime import scenario as sc
from activesense.runtime.mailbox import FUTURE_WINDOW, Timeout

#: both mailboxes: every test runs on each (the compiled one where the package has it)
IMPLS = [mb.PyMailbox] + ([mb.Mailbox] if mb.Mailbox is not mb.PyMailbox else [])


@pytest.fixture(params=IMPLS, ids=lambda c: c.__name__)
def impl(request):
    return request.param


SESSION = "inprocess"
STEPS = 5

quiet = logging.getLogger("test.mailbox")
quiet.propagate = False
quiet.addHandler(logging.NullHandler())


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Every wire message of a short default session, (key, payload) in log order."""
    out = tmp_path_factory.mktemp("stream")
    scn = sc.load("default").with_overrides(steps=STEPS, seed=2)
    inprocess.run(scn, out, session=SESSION)
    items = []
    with open(out / "session.mcap", "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            if channel.message_encoding == "msgpack":
                items.append((channel.topic, msg.data))
    return scn, items


def _codec(scn) -> m.Codec:
    return m.Codec.for_scenario(scn, SESSION, "recorder/0", quiet)


def _by_step(items):
    out: dict[int, list] = {}
    for key, payload in items:
        out.setdefault(m.unpack(payload).step, []).append((key, payload))
    return out


def _script(items):
    """The waits a receiver of the whole stream makes, per step: ``wait`` for every type sent
    once per sender, ``next`` as many times as messages were sent of a type some sender sends
    more than once (proposals; the sim's odometry and measurements, one per robot)."""
    ops: dict[int, list] = {}
    for _, payload in items:
        env = m.unpack(payload)
        ops.setdefault(env.step, []).append((env.type, env.sender))
    script = {}
    for k, pairs in ops.items():
        counts = Counter(pairs)
        steps_ops = []
        for typ in dict.fromkeys(t for t, _ in pairs):
            senders = {s for t, s in pairs if t == typ}
            if any(counts[(typ, s)] > 1 for s in senders):
                steps_ops.append(("next", typ, senders, sum(counts[(typ, s)] for s in senders)))
            else:
                steps_ops.append(("wait", typ, senders, 1))
        script[k] = steps_ops
    return script


def _fingerprint(env: m.Envelope) -> tuple:
    body = m.to_body(env.msg)
    return (env.type, env.session, env.step, env.stamp, env.sender, repr(sorted(body.items())))


def _run(mail: mb.PyMailbox | mb.Mailbox, steps: dict[int, list], script: dict[int, list]) -> list:
    """Feed each step's samples, then make that step's waits; what every wait returned."""
    results: list = []
    for k in sorted(steps):
        for item in steps[k]:
            mail.box.put(item)
        for op, typ, senders, count in script.get(k, []):
            cls = m.MESSAGE_TYPES[typ]
            if op == "wait":
                got = mail.wait(cls, k, senders, time.monotonic())
                results.append((k, typ, sorted((s, _fingerprint(e)) for s, e in got.items())))
            else:
                for _ in range(count):
                    env = mail.next(cls, k, senders, time.monotonic())
                    results.append((k, typ, _fingerprint(env)))
        while mail._take_in(0.0):  # what came after the step's last wanted message
            pass
        mail.advance(k + 1)
    return results


def _junk(draw, steps: dict[int, list], k: int, scn) -> list:
    """Bad samples for step k: malformed payloads (every fuzz kind, on valid messages of this
    and earlier steps), exact duplicates, stale and future copies, key mismatches."""
    pool = [it for j in sorted(steps) if j <= k for it in steps[j]]
    junk = []
    for _ in range(draw(st.integers(5, 25))):
        key, payload = draw(st.sampled_from(pool))
        env = m.unpack(payload)
        cls = m.MESSAGE_TYPES[env.type]
        kind = draw(st.sampled_from([*MUTATORS, "duplicate", "future", "stale", "key"]))
        if kind == "duplicate":
            junk.append((key, payload))
            continue
        if kind in ("future", "stale"):
            step = k + FUTURE_WINDOW + draw(st.integers(1, 3)) if kind == "future" else None
            if step is None:
                if k == 0:
                    continue
                step = draw(st.integers(0, k - 1))
            bad = m.encode(env.msg, session=SESSION, step=step, sender=env.sender)
            junk.append((key, bad))
            continue
        if kind == "key":
            other = [kk for kk, p in pool if m.unpack(p).sender != env.sender]
            junk.append((draw(st.sampled_from(other)), payload))
            continue
        got = _MUT[kind](draw, cls, env.msg, env.step, payload)
        if got is None or got[2]:  # not applicable, or a decode option: not a payload fault
            continue
        junk.append((key, _retarget(got[0])))
    return junk


def _retarget(payload: bytes) -> bytes:
    """The fuzz payloads are of session 'fz' and its senders: make the valid parts ours."""
    import msgpack

    try:
        env = msgpack.unpackb(payload)
    except Exception:
        return payload
    if isinstance(env, dict) and env.get("session") == "fz":
        env["session"] = SESSION
    return msgpack.packb(env, use_bin_type=True)


_MUT = MUTATORS


@pytest.fixture(scope="module")
def clean(recorded):  # (the reference mailbox's: every implementation must give it)
    scn, items = recorded
    mail = mb.PyMailbox(_codec(scn))
    steps = _by_step(items)
    res = _run(mail, steps, _script(items))
    assert mail.codec.rejected == 0 and mail.codec.received == len(items)
    return res


def test_recorded_stream_alone(recorded, clean):
    scn, items = recorded
    n_waits = sum(len(r[2]) if isinstance(r[2], list) else 1 for r in clean)
    assert n_waits == len(items)  # every message was returned by exactly one wait


@settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
)
@given(data=st.data())
def test_bad_messages_change_nothing_of_the_valid_stream(recorded, clean, impl, data):
    scn, items = recorded
    steps = _by_step(items)
    mixed: dict[int, list] = {}
    n_bad = 0
    for k in sorted(steps):
        junk = _junk(data.draw, steps, k, scn)
        n_bad += len(junk)
        seq = list(steps[k])
        for item in junk:  # each at a random place among the step's valid samples; a copy
            # comes after its original (a rogue copies what it saw)
            lo = seq.index(item) + 1 if item in seq else 0
            seq.insert(data.draw(st.integers(lo, len(seq))), item)
        mixed[k] = seq
    mail = impl(_codec(scn))
    assert _run(mail, mixed, _script(items)) == clean
    # every bad sample rejected once (an exact duplicate: it, or the original after it)
    assert mail.codec.rejected == n_bad, dict(mail.codec.reasons)
    assert mail.codec.received == len(items)


# --------------------------------------------------------------------------------------------
# The Mailbox's own rejections
# --------------------------------------------------------------------------------------------


def _cmd(k, sender="robot/0", x=1.0, stamp=None):
    return m.encode(
        m.Command(position=np.array([x, 0.0])), session="s", step=k, sender=sender, stamp=stamp
    )


def _mail(impl, **kw):
    codec = m.Codec(
        "s",
        "sim/0",
        quiet,
        members=m.session_members(range(3)),
        robot_ids=range(3),
        max_step=1000,
    )
    return impl(codec, **kw)


KEY0 = "activesense/s/robot/0/command"


def test_window_bounds_the_future(impl):
    mail = _mail(impl, window=4)
    assert mail.put(KEY0, _cmd(4)) is not None  # floor 0 + 4: kept
    assert mail.ahead is None
    assert mail.put(KEY0, _cmd(5)) is None
    assert mail.codec.reasons == Counter({"future-step": 1}) and mail.ahead == 5
    assert mail.put(KEY0, b"\xc1") is None and mail.ahead == 5  # only valid ones tell
    mail.advance(2)
    assert mail.put(KEY0, _cmd(6)) is not None and mail.put(KEY0, _cmd(1)) is None
    assert mail.codec.reasons["stale-step"] == 1
    assert mail.wait_one(m.Command, 4, "robot/0", time.monotonic()).step == 4
    assert mail.codec.received == 2 and mail.codec.rejected == 3


def test_duplicates_key_mismatch_and_strangers(impl):
    mail = _mail(impl)
    p = _cmd(0)
    assert mail.put(KEY0, p) is not None
    assert mail.put(KEY0, p) is None  # exact duplicate
    assert mail.put("activesense/s/robot/1/command", _cmd(0)) is None  # robot/0 on robot/1's key
    assert mail.put("activesense/s/hw/0/sensing", _cmd(0, x=2.0)) is None
    assert mail.put(KEY0, _cmd(0, x=3.0)) is not None  # another command of step 0
    assert mail.put("activesense/s/robot/2/command", _cmd(0, "robot/2")) is not None
    got = mail.wait(m.Command, 0, {"robot/0"}, time.monotonic())
    assert got["robot/0"].msg.position[0] == 1.0  # the first; the second: duplicate
    assert mail.codec.reasons == Counter({"duplicate": 2, "key": 2, "unexpected-sender": 1})
    assert mail.codec.received == 1 and mail._n_kept == 0
    mail.advance(1)
    assert mail.put(KEY0, p) is None and mail.codec.reasons["stale-step"] == 1


def test_the_same_payload_after_it_was_taken_is_a_duplicate(impl):
    mail = _mail(impl)
    p = _cmd(0)
    mail.put(KEY0, p)
    assert mail.next(m.Command, 0, {"robot/0"}, time.monotonic()).step == 0
    assert mail.put(KEY0, p) is None and mail.codec.reasons == Counter({"duplicate": 1})
    with pytest.raises(Timeout):
        mail.next(m.Command, 0, {"robot/0"}, time.monotonic())


def test_kept_store_is_bounded(impl):
    mail = _mail(impl, max_kept=3)
    for i in range(5):
        mail.put(KEY0, _cmd(1, x=float(i)))
    assert mail._n_kept == 3 and mail.codec.reasons == Counter({"kept-full": 2})
    mail.advance(2)  # the three never waited for: stale
    assert mail._n_kept == 0 and mail.codec.reasons["stale-step"] == 3
    assert mail.codec.received == 0 and mail.codec.rejected == 5


def test_joining_takes_any_step_and_keeps_the_newest(impl):
    mail = _mail(impl, window=2, joining=True)
    for k in (40, 41, 90, 91, 92):
        assert mail.put(KEY0, _cmd(k)) is not None
    assert sorted(k for _, k in mail._kept) == [91, 92]
    assert mail.codec.reasons == Counter({"stale-step": 3})
    assert mail.newest_step(m.Command) == 92
    mail.advance(92)  # joined: the window applies again
    assert mail.put(KEY0, _cmd(95)) is None and mail.codec.reasons["future-step"] == 1
    assert mail.put(KEY0, _cmd(1001)) is None  # the session's last step is 1000


def test_a_respawned_process_joins(impl, monkeypatch):
    monkeypatch.setenv("ACTIVESENSE_RESTARTS", "1")
    assert _mail(impl).joining and _mail(impl).put(KEY0, _cmd(500)) is not None
    monkeypatch.setenv("ACTIVESENSE_RESTARTS", "0")
    assert not _mail(impl).joining and _mail(impl).put(KEY0, _cmd(500)) is None
    monkeypatch.delenv("ACTIVESENSE_RESTARTS")
    assert not _mail(impl).joining


def test_wait_up_drops_who_leaves_and_gives_suspects_a_grace_only(impl):
    """The sim's and the fusion center's wait: senders that leave are not waited for, a silent
    suspect costs the grace and no more, a suspect that did send is taken."""
    codec = m.Codec("s", "sim/0", quiet)
    mail = impl(codec)
    cmd = m.Command(position=np.zeros(2))
    for i in (0, 1, 3):
        mail.put(None, m.encode(cmd, session="s", step=0, sender=f"robot/{i}"))
    up = {"robot/0", "robot/1", "robot/2", "robot/3", "robot/4"}
    calls = []

    def who_is_up():  # robot/2 leaves while the wait goes on
        calls.append(1)
        if len(calls) > 2:
            up.discard("robot/2")
        return up - {"robot/3", "robot/4"}

    t0 = time.monotonic()
    got = mail.wait_up(
        m.Command, 0, who_is_up, t0 + 5.0, suspects={"robot/3", "robot/4"}, poll=0.01, grace=0.2
    )
    took = time.monotonic() - t0
    assert set(got) == {"robot/0", "robot/1", "robot/3"}  # robot/3 (suspect) had sent
    assert 0.2 <= took < 1.0  # robot/2 stopped being waited for; robot/4 got the grace only
    assert codec.rejected == 0


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    senders=st.lists(st.sampled_from(["robot/0", "robot/1", "robot/2"]), min_size=0, max_size=6),
    stamps=st.lists(st.integers(0, 2), min_size=6, max_size=6),
    want=st.sampled_from(["robot/0", "robot/1"]),
)
def test_wait_one_is_wait_for_one_sender(impl, senders, stamps, want):
    """wait_one returns what wait({sender}) returns, and rejects the same (strangers,
    duplicates) with the same counts, over random arrivals of one type and step."""
    rng = np.random.default_rng(len(senders))
    boxes = [impl(m.Codec(SESSION, "fusion/0", quiet)) for _ in range(2)]
    for j, who in enumerate(senders):
        msg = m.Command(position=rng.standard_normal(2))
        payload = m.encode(msg, session=SESSION, step=3, sender=who, stamp=stamps[j])
        for box in boxes:
            box.put(None, payload)
    deadline = time.monotonic()  # nothing more comes: what is kept decides
    got = boxes[0].wait(m.Command, 3, {want}, deadline).get(want)
    try:
        one = boxes[1].wait_one(m.Command, 3, want, deadline)
    except Timeout:
        one = None
    assert (got is None) == (one is None)
    if got is not None:
        assert one is not None and got.stamp == one.stamp
        np.testing.assert_array_equal(got.msg.position, one.msg.position)
    assert boxes[0].codec.reasons == boxes[1].codec.reasons
    assert boxes[0]._n_kept == boxes[1]._n_kept == 0


# --------------------------------------------------------------------------------------------
# The compiled mailbox against the Python one
# --------------------------------------------------------------------------------------------

_SENDERS = ["robot/0", "robot/1", "robot/2", "sim/0", "nobody/9"]
_KEYS = [None, KEY0, "activesense/s/robot/1/command", "activesense/s/hw/0/sensing",
         "activesense/s/robot/2/command", "other/key", "activesense/s/x/y/z/w"]  # fmt: skip


def _note(reject, details: list, reason: str, detail: str = "") -> None:
    details.append((reason, detail))
    reject(reason, detail)


def _state(mail) -> tuple:
    kept = {k: [_fingerprint(e) for e in v] for k, v in mail._kept.items()}
    seen = {k: dict(v) for k, v in mail._seen.items()}
    c = mail.codec
    return (kept, seen, mail._n_kept, mail.floor, mail.ahead, mail.joining,
            c.received, c.rejected, dict(c.reasons), mail.details)  # fmt: skip


def _apply(mail, op) -> object:
    """One operation; what it returned (a fingerprint) or raised (type and text)."""
    kind = op[0]
    now = time.monotonic()
    try:
        if kind == "put":
            env = mail.put(op[1], op[2])
            return None if env is None else _fingerprint(env)
        if kind == "box":  # through the inbox: the waits take it in
            mail.box.put((op[1], op[2]))
            return None
        if kind == "take":
            return mail._take_in(now)
        if kind == "one":
            return _fingerprint(mail.wait_one(m.Command, op[1], op[2], now))
        if kind == "next":
            return _fingerprint(mail.next(m.Command, op[1], set(op[2]), now))
        if kind == "wait":
            got = mail.wait(m.Command, op[1], set(op[2]), now)
            return sorted((k, _fingerprint(e)) for k, e in got.items())
        if kind == "advance":
            mail.advance(op[1])
            return None
        if kind == "newest":
            return mail.newest_step(m.Command)
    except Timeout as exc:
        return ("Timeout", str(exc))
    raise AssertionError(kind)


_payloads = st.builds(
    _cmd,
    st.integers(0, 9),
    st.sampled_from(_SENDERS),
    st.sampled_from([0.0, 1.0, 2.0]),
    st.integers(0, 2),
)
_ops = st.one_of(
    st.tuples(st.just("put"), st.sampled_from(_KEYS), _payloads),
    st.tuples(st.just("box"), st.sampled_from(_KEYS), _payloads),
    st.tuples(st.just("put"), st.sampled_from(_KEYS), st.just(b"\xc1")),
    st.tuples(st.just("take")),
    st.tuples(st.just("one"), st.integers(0, 9), st.sampled_from(_SENDERS)),
    st.tuples(st.just("next"), st.integers(0, 9), st.sets(st.sampled_from(_SENDERS), max_size=3)),
    st.tuples(st.just("wait"), st.integers(0, 9), st.sets(st.sampled_from(_SENDERS), max_size=3)),
    st.tuples(st.just("advance"), st.integers(0, 9)),
    st.tuples(st.just("newest")),
)


@pytest.mark.skipif(len(IMPLS) < 2, reason="the package was installed without its C module")
@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    ops=st.lists(_ops, max_size=60),
    window=st.sampled_from([None, 1, 3]),
    max_kept=st.sampled_from([2, 6, 10_000]),
    joining=st.booleans(),
    by_codec=st.booleans(),
)
def test_compiled_mailbox_is_the_python_one(ops, window, max_kept, joining, by_codec):
    """Over random puts (valid, malformed, stale, future, duplicate, on wrong keys, from
    strangers), takes through the inbox, waits, advances: the C mailbox returns and raises
    what the Python one does, and leaves the same state and counts after every operation
    (decoding by the codec's decoder directly, or by ``Codec.decode``)."""
    boxes = [c(_mail_codec(), window=window, max_kept=max_kept, joining=joining) for c in IMPLS]
    if by_codec:  # the compiled one decoding by Codec.decode (as under bench profile --timers)
        boxes[1]._decode = boxes[1].codec.decode
    for box in boxes:  # the rejections' details too, not only their counts
        box.details = []
        box.codec.reject = functools.partial(_note, box.codec.reject, box.details)
    for op in ops:
        out = [_apply(b, op) for b in boxes]
        assert out[0] == out[1], op
        assert _state(boxes[0]) == _state(boxes[1]), op


def _mail_codec() -> m.Codec:
    return m.Codec(
        "s", "sim/0", quiet, members=m.session_members(range(3)), robot_ids=range(3), max_step=8
    )
