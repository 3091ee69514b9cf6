"""The decoder's compiled path (activesense/runtime/_wire.c) against the Python path
(``Codec(compiled=False)``: msgspec and the Python checks, msgpack and the reference checks
behind it): it takes every valid message with the Python path's values, it takes no malformed
payload of the fuzz corpus, it decides a covariance only where LAPACK agrees, and it declines
what it does not handle (the Python path then decides and names the reason)."""

from __future__ import annotations

import gc
import os
import sys

import msgpack
import numpy as np
import pytest
from hypothesis import given
from scipy.linalg import lapack
from test_runtime_fastdecode import _same as _same_values
from test_runtime_fuzz import (
    LANDMARKS,
    ROBOTS,
    SENDER,
    SESSION,
    STEPS,
    TYPES,
    corpus_settings,
    malformed,
    strict_codec,
    valid_payload,
)

from activesense.runtime import messages as m

if m._wire is None:  # .ci/run sets ACTIVESENSE_REQUIRE_WIRE: there, a missing build fails
    if os.environ.get("ACTIVESENSE_REQUIRE_WIRE"):
        pytest.fail("the compiled decoder was not built", pytrace=False)
    pytest.skip("installed without the compiled decoder (no C compiler)", allow_module_level=True)

#: the types the compiled path takes (stats, once a session, is the Python path's)
COMPILED = [t for t in TYPES if t != "stats"]


def _python(**kw) -> m.Codec:
    return m.Codec(
        SESSION,
        "fusion/0",
        members=m.session_members(ROBOTS),
        robot_ids=ROBOTS,
        landmarks=LANDMARKS,
        max_step=STEPS,
        max_payload=64 * 1024,
        compiled=False,
        **kw,
    )


def _decoder(policy: m.Policy | None = None, session: str = SESSION):
    return m.compiled_decoder(session, strict_codec().policy if policy is None else policy)


def _c(dec, payload, expected=None, step=None, min_step=None, max_step=None, body=True):
    return dec.decode(payload, expected, step, min_step, max_step, body)


def _same_msg(a, b) -> None:
    _same_values(a, b)  # test_runtime_fastdecode's: type, dtypes, shapes, values, writeable
    for name in m.specs(type(a)):
        x = getattr(a, name)
        assert not isinstance(x, np.ndarray) or x.flags.c_contiguous, name


def _same(a: m.Envelope, b: m.Envelope) -> None:
    assert type(a) is m.Envelope
    for f in ("type", "session", "step", "stamp", "sender"):
        x, y = getattr(a, f), getattr(b, f)
        assert type(x) is type(y) and x == y, f
    if b.msg is None:
        assert a.msg is None
    else:
        _same_msg(a.msg, b.msg)


def test_it_takes_every_type_but_the_sessions_statistics():
    assert sorted(_decoder().types()) == COMPILED


@pytest.mark.parametrize("typ", COMPILED)
def test_valid_messages_are_taken_with_the_python_paths_values(typ):
    cls = m.MESSAGE_TYPES[typ]
    dec, ref = _decoder(), _python()
    for seed in range(60):
        _, payload = valid_payload(cls, seed, 1 + seed % 4, 1 + seed % 30)
        got = _c(dec, payload)
        assert got is not None, (typ, seed)
        _same(got, ref.decode(payload))
        head = _c(dec, payload, body=False)  # the recorder's: the envelope only
        _same(head, ref.decode(payload, body=False))
        for name in m.specs(cls):  # its arrays are its own
            v = getattr(got.msg, name)
            if isinstance(v, np.ndarray) and v.size:
                v.flat[0] = v.flat[0] + 1.0
                assert not np.array_equal(v, getattr(_c(dec, payload).msg, name))


def test_any_msgpack_spelling_of_a_message_is_taken():
    """Maps in another order, ints in wider encodings, floats as float32: the same message."""
    dec, ref = _decoder(), _python()
    for typ in COMPILED:
        cls = m.MESSAGE_TYPES[typ]
        for seed in range(10):
            _, payload = valid_payload(cls, seed, 1 + seed % 4, 1 + seed % 30)
            env = msgpack.unpackb(payload)
            env["body"] = dict(reversed(list(env["body"].items())))
            for a in env["body"].values():
                if type(a) is dict:
                    a_items = list(a.items())
                    a.clear()
                    a.update(reversed(a_items))
            respelled = msgpack.packb(dict(reversed(list(env.items()))), use_bin_type=True)
            _same(_c(dec, respelled), ref.decode(respelled))
            # a step of 5 in a uint64's 9 bytes; a float field as a float32
            wide = payload.replace(
                msgpack.packb("step") + msgpack.packb(env["step"]),
                msgpack.packb("step") + b"\xcf" + int(env["step"]).to_bytes(8, "big"),
            )
            assert wide != payload
            _same(_c(dec, wide), ref.decode(wide))
    belief = m.MESSAGE_TYPES["target_belief"]
    _, payload = valid_payload(belief, 3, 3, 7)
    env = msgpack.unpackb(payload)
    env["body"]["rtol"] = 0.25  # exact in float32
    f32 = msgpack.packb(env, use_bin_type=True, use_single_float=True)
    got = _c(dec, f32)
    assert got is not None and got.msg.rtol == 0.25
    _same(got, ref.decode(f32))


def test_the_compiled_path_takes_no_malformed_payload():
    """Every malformed payload of the fuzz corpus (its decode arguments with it): declined.
    The codec then rejects it by the Python path's reason (test_runtime_fuzz.py)."""
    dec = _decoder()
    kinds: set[str] = set()

    @corpus_settings(300)
    @given(malformed())
    def prop(case):
        cls, bad, valid = case
        assert cls.TYPE == "stats" or _c(dec, valid) is not None
        for kind, payload, expected, kw in bad:
            assert _c(dec, payload, **kw) is None, (cls.TYPE, kind, expected)
            kinds.add(kind)

    prop()
    assert len(kinds) >= 17, kinds


def test_the_policy_and_the_callers_window():
    dec = _decoder()
    cls = m.MESSAGE_TYPES["proposal"]
    msg, payload = valid_payload(cls, 1, 3, 7)
    assert _c(dec, payload, expected=cls, step=7, min_step=7, max_step=7) is not None
    assert _c(dec, payload, expected=(m.Command, cls)) is not None
    assert _c(dec, payload, expected=m.Command) is None  # wrong-message
    assert _c(dec, payload, expected=m.Command, body=False) is not None  # not checked then
    assert _c(dec, payload, step=6) is None
    assert _c(dec, payload, min_step=8) is None
    assert _c(dec, payload, max_step=6) is None
    assert _c(dec, bytearray(payload)) is None  # the Python path takes other buffers
    assert _c(dec, memoryview(payload)) is None
    assert _c(_decoder(session=SESSION + "x"), payload) is None
    tight = m.Policy(members=None, robots=None, max_payload=len(payload) - 1)
    assert _c(_decoder(tight), payload) is None
    assert _c(_decoder(m.Policy(max_payload=len(payload))), payload) is not None
    for who in ("robot/99", "fusion/0", "sim/0", "robot", "robot/3/x"):  # not a robot member
        bad = m.encode(msg, session=SESSION, step=7, sender=who)
        assert _c(dec, bad) is None, who
        # without members, anyone may send it (as the Python path)
        assert _c(_decoder(m.Policy()), bad) is not None, who
    for k in (STEPS + 1, -1):
        assert _c(dec, m.encode(msg, session=SESSION, step=k, sender="robot/3")) is None
    assert _c(dec, m.encode(msg, session=SESSION, step=STEPS, sender="robot/3")) is not None
    # a non-ASCII sender or session: the Python path's to decide
    env = msgpack.unpackb(payload)
    env["sender"] = "robot/3é"
    assert _c(_decoder(m.Policy()), msgpack.packb(env, use_bin_type=True)) is None
    # trailing bytes after the envelope, an ext value, a map key that is not a string
    assert _c(dec, payload + b"\x00") is None
    env = msgpack.unpackb(payload)
    env["body"]["sweep"] = msgpack.ExtType(1, b"x")
    assert _c(dec, msgpack.packb(env, use_bin_type=True)) is None
    head = msgpack.unpackb(payload)
    head["body"] = {"x": msgpack.ExtType(1, b"x")}
    assert _c(dec, msgpack.packb(head, use_bin_type=True), body=False) is None
    head["body"] = {1: 2}
    assert _c(dec, msgpack.packb(head, use_bin_type=True, strict_types=False), body=False) is None
    head["body"] = {"a": [None, True, 1.5, b"x", "y", {"k": -3}]}  # any body, header only
    got = _c(dec, msgpack.packb(head, use_bin_type=True), body=False)
    assert got is not None and got.msg is None


def _lapack_ok(P) -> bool:
    return lapack.dpotrf(np.array(P, dtype=float), lower=1, clean=0)[1] == 0


@pytest.mark.parametrize("d", [1, 2, 3, 4, 5, 8, 12, 30])
def test_a_covariance_is_decided_only_where_lapack_agrees(d):
    """Random covariances (well conditioned, nearly singular either side of zero, indefinite,
    scaled 1e-150 to 1e150, asymmetric by a little or a lot), in a relative pose: where the
    compiled path takes one, LAPACK's Cholesky succeeds and the Python path takes it too;
    a well-conditioned symmetric one it always takes."""
    rng = np.random.default_rng(d)
    dec, ref = _decoder(), _python()
    taken = 0
    for trial in range(600 if d < 12 else 150):
        kind = trial % 6
        Q, _ = np.linalg.qr(rng.standard_normal((d, d)))
        ev = rng.uniform(0.1, 10.0, d)
        if kind == 1:
            ev[0] = rng.choice([-1, 1]) * 10.0 ** rng.uniform(-18, -6)
        elif kind == 2:
            ev = rng.uniform(-5.0, 5.0, d)
        elif kind == 3:
            ev = 10.0 ** rng.uniform(-150, 150, d)
        P = (Q * ev) @ Q.T
        P = (P + P.T) / 2
        if kind == 4 and d > 1:  # asymmetric: within the tolerance or well beyond it
            P[0, d - 1] += P[0, 0] * 10.0 ** rng.uniform(-14, -6)
        if kind == 5:
            P[d - 1, d - 1] = -abs(P[d - 1, d - 1]) * rng.uniform(0, 1)
        msg = m.RelativePose(x=np.zeros(d), P=P)
        payload = m.encode(msg, session=SESSION, step=1, sender="robot/1")
        got = _c(dec, payload)
        if got is not None:
            taken += 1
            assert _lapack_ok(P), (kind, np.linalg.eigvalsh((P + P.T) / 2))
            _same(got, ref.decode(payload))
        elif kind == 0:
            pytest.fail(f"a well-conditioned covariance declined: {P}")
    assert taken >= (100 if d < 12 else 25)


def _poses(P):
    return m.RobotPoses(ids=np.arange(len(P)), x=np.zeros((len(P), 3)), P=P)


def _belief_with_poses(P):
    n = len(P)
    return m.TargetBelief(
        x_post=np.zeros(4), P_post=np.eye(4), x_pred=np.zeros(4), P_pred=np.eye(4),
        order=np.arange(n), cs=np.zeros((n, 2)), objective0=1.0, max_sweeps=3, rtol=0.01,
        ids=np.arange(n), x=np.zeros((n, 3)), P=P,
    )  # fmt: skip


@pytest.mark.parametrize("make", [_poses, _belief_with_poses], ids=["poses", "belief"])
def test_the_stack_of_pose_covariances_is_checked_block_by_block(make):
    """In RobotPoses and in the belief that carries the poses alike."""
    dec, ref = _decoder(), _python()
    P = np.stack([np.diag([1.0, 2.0, 0.5])] * 4)
    ok = make(P)
    assert _c(dec, m.encode(ok, session=SESSION, step=1, sender="fusion/0")) is not None
    for b in range(4):
        for spoil in ("negative", "asymmetric", "singular"):
            Q = P.copy()
            if spoil == "negative":
                Q[b, 2, 2] = -0.1
            elif spoil == "asymmetric":
                Q[b, 0, 1] = 0.3
            else:
                Q[b] = np.ones((3, 3))
            bad = m.encode(make(Q), session=SESSION, step=1, sender="fusion/0")
            assert _c(dec, bad) is None, (b, spoil)
            assert ref.decode(bad) is None and set(ref.reasons) == {"covariance"}
            ref.reasons.clear()


def test_a_codec_takes_the_compiled_path_and_counts_as_before():
    codec, ref = strict_codec(), _python()
    cls = m.MESSAGE_TYPES["robot_report"]
    _, payload = valid_payload(cls, 4, 2, 3)
    got = codec.decode(payload)
    assert codec._compiled is not None and codec._compiled[2] is not None
    _same(got, ref.decode(payload))
    assert codec.received == ref.received == 1 and not codec.reasons
    # a rejection goes by the Python path, with its reason
    assert codec.decode(payload[:-3]) is None and dict(codec.reasons) == {"truncated": 1}
    # a new policy (or session) makes a new compiled decoder, not the old one's answers
    codec.policy = m.Policy(members=frozenset({"sim/0"}))
    assert codec.decode(payload) is None and codec.reasons["sender"] == 1
    assert m.Codec(SESSION, "x", compiled=False).decode(payload) is not None
    off = m.Codec(SESSION, "x", compiled=False)
    off.decode(payload)
    assert off._compiled is not None and off._compiled[2] is None


def test_no_reference_is_kept_or_lost_per_message():
    """A leaked or stolen reference per call shows in the reference counts of what every call
    touches: the classes (each instance holds one: a leaked message shows), the field names,
    the session, True and False."""
    dec = _decoder()
    payloads = []
    for typ in COMPILED:
        payload = valid_payload(m.MESSAGE_TYPES[typ], 5, 3, 4)[1]
        payloads += [payload, payload[:-1], payload.replace(b"fusion/0", b"fusion/9")]
    watched = [m.Envelope, True, False, SESSION, *(m.MESSAGE_TYPES[t] for t in COMPILED)]
    watched += [n for t in COMPILED for n in m.specs(m.MESSAGE_TYPES[t])]
    for p in payloads:  # warm
        _c(dec, p), _c(dec, p, body=False)
    gc.collect()  # (an instance holds its class: none is left from earlier tests)
    before = [sys.getrefcount(w) for w in watched]
    for _round in range(200):
        for p in payloads:
            _c(dec, p), _c(dec, p, body=False)
    gc.collect()
    after = [sys.getrefcount(w) for w in watched]
    moved = [(w, a - b) for w, a, b in zip(watched, after, before, strict=True) if a != b]
    assert not moved, moved


def test_a_bad_plan_is_an_error_at_construction():
    plans = m._wire_plans()
    name, cls, roles, fields = next(p for p in plans if p[0] == "robot_report")
    without_cov = tuple(f for f in fields if f[0] != "cov")
    with pytest.raises(ValueError, match="cov"):
        m._wire.Decoder([(name, cls, roles, without_cov)], m.Envelope, "s", None, None, None,
                        None, None)  # fmt: skip
    with pytest.raises(TypeError):
        m._wire.Decoder([(name, "not a class", roles, fields)], m.Envelope, "s", None, None,
                        None, None, None)  # fmt: skip
    assert SENDER  # the fuzz corpus's senders are the ones this file's payloads use


# --------------------------------------------------------------------------------------------
# The encoder
# --------------------------------------------------------------------------------------------


def _ref_bytes(msg, session=SESSION, step=5, stamp=1_798_000_000_123_456_789, sender="robot/1"):
    return m._encode_reference(msg, session=session, step=step, sender=sender, stamp=stamp)


@pytest.mark.parametrize("typ", TYPES)
def test_the_compiled_encoder_writes_the_python_encoders_bytes(typ):
    enc = m.compiled_encoder()
    cls = m.MESSAGE_TYPES[typ]
    for seed in range(40):
        msg, _ = valid_payload(cls, seed, 1 + seed % 4, 1 + seed % 30)
        for session, step, stamp, sender in (
            (SESSION, 5, 1_798_000_000_123_456_789, SENDER[typ]),
            ("s" * 40, 0, 0, "robot/12"),
            ("é-session", 300, 70_000, "x" * 300),
            ("", 2**31, 2**40, ""),
        ):
            got = enc.encode(msg, session, step, stamp, sender)
            assert got == _ref_bytes(msg, session, step, stamp, sender), (typ, seed, session)
            assert got == m.encode(msg, session=session, step=step, sender=sender, stamp=stamp)


def test_every_msgpack_width_is_the_python_encoders():
    enc = m.compiled_encoder()
    ints = [0, 1, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**63 - 1]
    ints += [-1, -32, -33, -128, -129, -32768, -32769, -(2**31), -(2**31) - 1, -(2**63)]
    for v in ints:  # an int field, and a step
        msg = m.Stats(
            sent=v, received=0, rejected=0, reasons="{}", timeouts=0, late=0, cpu_s=0.5,
            latency_ns=np.zeros(0, dtype=np.int64), sweeps=np.arange(3),
        )  # fmt: skip
        assert enc.encode(msg, SESSION, v, 7, "sim/0") == _ref_bytes(
            msg, step=v, stamp=7, sender="sim/0"
        ), v
    for n in (0, 31, 32, 255, 256, 65535, 65536):  # str, array-length and bin headers
        msg = m.Stats(
            sent=1, received=0, rejected=0, reasons="r" * n, timeouts=np.int64(3),
            late=True, cpu_s=np.float64(0.25), latency_ns=np.arange(n // 8 + 1),
            sweeps=np.zeros(n, dtype=np.int64),
        )  # fmt: skip
        assert enc.encode(msg, SESSION, 1, 2, "sim/0") == _ref_bytes(
            msg, step=1, stamp=2, sender="sim/0"
        ), n
    # dimensions past every int width, floats given as ints, bools from numpy
    pose = m.RelativePose(x=np.zeros(300), P=np.eye(300))
    assert enc.encode(pose, SESSION, 1, 2, "robot/1") == _ref_bytes(pose, step=1, stamp=2)
    prop = m.Proposal(sweep=np.int32(2), turn=1, s=np.zeros(2), ss=np.zeros((3, 2)),
                      objective=3, prev_objective=np.float32(0.5), done=np.bool_(True))  # fmt: skip
    assert enc.encode(prop, SESSION, 1, 2, "robot/1") == _ref_bytes(prop, step=1, stamp=2)


def _report(pose, cov, phi) -> m.RobotReport:
    """A robot report with no measurements in it."""
    none = np.zeros((0, 3))
    return m.RobotReport(pose=pose, cov=cov, phi=phi, rel=none, target=np.zeros(0), landmarks=none)


def test_the_compiled_encoder_declines_what_needs_converting():
    enc = m.compiled_encoder()
    P = np.asfortranarray(np.diag([1.0, 2.0, 3.0]) + 0.1)
    cases = [
        _report(pose=np.zeros(3), cov=P, phi=np.eye(3)),  # Fortran order
        _report(pose=np.zeros(3, dtype=np.float32), cov=np.eye(3), phi=np.eye(3)),
        _report(pose=[0.0, 0.0, 0.0], cov=np.eye(3), phi=np.eye(3)),  # a list
        _report(pose=np.zeros(3).view(np.recarray), cov=np.eye(3), phi=np.eye(3)),
        _report(pose=np.zeros(3, dtype=">f8"), cov=np.eye(3), phi=np.eye(3)),
        m.Command(position=np.zeros(4)[::2]),  # not contiguous
    ]
    for msg in cases:
        assert enc.encode(msg, SESSION, 1, 2, "robot/1") is None
        # the Python encoder converts it: the message as its arrays' values say
        got = m.unpack(m.encode(msg, session=SESSION, step=1, sender="robot/1", stamp=2)).msg
        for name in m.specs(type(msg)):
            assert np.array_equal(getattr(got, name), np.asarray(getattr(msg, name)))
    ok = m.Command(position=np.zeros(2))
    assert enc.encode(ok, SESSION, np.int64(1), 2, "robot/1") is None  # the caller's int()
    assert enc.encode(ok, SESSION, 2**64, 2, "robot/1") is None
    assert enc.encode(ok, b"s", 1, 2, "robot/1") is None
    assert enc.encode(object(), SESSION, 1, 2, "robot/1") is None
    assert enc.encode(ok, SESSION, 1, 2, "robot/1") is not None


def test_the_encoder_keeps_and_loses_no_reference():
    enc = m.compiled_encoder()
    msgs = [valid_payload(m.MESSAGE_TYPES[t], 2, 3, 4)[0] for t in TYPES]
    msgs.append(_report(pose=[0.0, 0.0, 0.0], cov=np.eye(3), phi=np.eye(3)))  # declined
    watched = [SESSION, "robot/1", True, False, *(m.MESSAGE_TYPES[t] for t in TYPES)]
    watched += [n for t in TYPES for n in m.specs(m.MESSAGE_TYPES[t])]
    fields = [getattr(x, n) for x in msgs for n in m.specs(type(x))]
    watched += [f for f in fields if type(f) is not int or not -5 <= f <= 256]  # (shared ints)
    for x in msgs:
        enc.encode(x, SESSION, 1, 2, "robot/1")
    gc.collect()
    before = [sys.getrefcount(w) for w in watched]
    for _round in range(300):
        for x in msgs:
            enc.encode(x, SESSION, 1, 2, "robot/1")
    gc.collect()
    after = [sys.getrefcount(w) for w in watched]
    moved = [(w, a - b) for w, a, b in zip(watched, after, before, strict=True) if a != b]
    assert not moved, moved


def test_activesense_wire_0_switches_the_compiled_path_off(monkeypatch):
    monkeypatch.setenv(m.WIRE_ENV, "0")
    m.compiled_encoder.cache_clear()
    try:
        assert not m.compiled_path() and m.compiled_encoder() is None
        codec, ref = strict_codec(), _python()
        _, payload = valid_payload(m.MESSAGE_TYPES["sensing"], 1, 2, 3)
        _same(codec.decode(payload), ref.decode(payload))
        assert codec._compiled is not None and codec._compiled[2] is None  # Python path only
        msg = valid_payload(m.MESSAGE_TYPES["proposal"], 1, 2, 3)[0]
        assert m.encode(msg, session=SESSION, step=1, sender="robot/1", stamp=2) == _ref_bytes(
            msg, step=1, stamp=2
        )
    finally:
        m.compiled_encoder.cache_clear()
    monkeypatch.delenv(m.WIRE_ENV)
    assert m.compiled_path() and m.compiled_encoder() is not None


def test_a_codecs_encode_takes_the_compiled_path_with_its_clock():
    import time

    codec = m.Codec(SESSION, "robot/1")
    for typ in TYPES:
        msg = valid_payload(m.MESSAGE_TYPES[typ], 3, 2, 3)[0]
        t0 = time.time_ns()
        got = codec.encode(msg, 9)
        t1 = time.time_ns()
        stamp = msgpack.unpackb(got)["stamp"]
        assert t0 <= stamp <= t1
        assert got == _ref_bytes(msg, step=9, stamp=stamp, sender="robot/1"), typ
        assert codec.encode(msg, 9, stamp=5) == _ref_bytes(msg, step=9, stamp=5, sender="robot/1")
    assert codec.sent == 2 * len(TYPES)


def test_a_field_whose_conversion_changes_the_message_is_encoded_safely():
    """A scalar field's __float__ may run any code, here replacing the message's arrays
    while the encoder holds them: the encoder stays on the values it took (or declines), and
    what it writes decodes."""
    enc = m.compiled_encoder()

    class Sly:
        def __init__(self, msg):
            self.msg = msg

        def __float__(self):
            self.msg.__dict__["ss"] = np.zeros((500, 2))  # the message changes meanwhile
            return 0.5

    msg = m.Proposal(sweep=1, turn=0, s=np.ones(2), ss=np.ones((3, 2)), objective=1.0,
                     prev_objective=1.0, done=False)  # fmt: skip
    msg.__dict__["objective"] = Sly(msg)
    for _ in range(50):
        msg.__dict__["ss"] = np.ones((3, 2))
        out = enc.encode(msg, SESSION, 1, 2, "robot/1")
        if out is not None:
            got = m.unpack(out).msg
            assert got.objective == 0.5 and got.ss.shape in ((3, 2), (500, 2))
