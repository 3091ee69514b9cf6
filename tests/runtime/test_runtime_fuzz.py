"""Every message type's decoder, fuzzed: more than 10,000 malformed payloads, each rejected with
the reason of its kind (counted by reason, logged rate-limited), none raising.

Kinds: truncated, garbage, wrong types (envelope and body), wrong dtypes, wrong shapes,
missing and unknown fields, NaN and inf, covariances that are not symmetric positive definite
(zero or negative variances, indefinite, asymmetric), values out of range (negative durations,
ranges, counts, objectives; turns outside the ring), unknown robot and landmark ids, senders
that are not session members (or of a role that does not send the type), wrong session,
stale and future steps, and oversize payloads. Duplicates are the Mailbox's (see
test_runtime_mailbox.py, which interleaves these payloads into a recorded stream).
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_runtime_messages import LANDMARKS, ROBOTS, valid_example

from activesense.runtime import messages as m
from activesense.runtime import scenario as sc
from activesense.runtime.mailbox import Mailbox

SESSION = "fz"
STEPS = 50
LIMIT = 64 * 1024  # small, so that oversize payloads are cheap to build

#: a legal sender of each type
SENDER = {
    "sensing": "sim/0",
    "truth": "sim/0",
    "robot_report": "robot/2",
    "posterior": "fusion/0",
    "robot_poses": "fusion/0",
    "target_belief": "fusion/0",
    "proposal": "robot/3",
    "command": "robot/0",
    "relative_pose": "robot/1",
    "stats": "recorder/0",
}

#: the covariance fields of each type
COVS = {
    "robot_report": ("cov",),
    "posterior": ("P",),
    "robot_poses": ("P",),
    "target_belief": ("P_post", "P_pred", "P"),
    "relative_pose": ("P",),
}


def strict_codec(logger=None) -> m.Codec:
    return m.Codec(
        SESSION,
        "fusion/0",
        logger,
        members=m.session_members(ROBOTS),
        robot_ids=ROBOTS,
        landmarks=LANDMARKS,
        max_step=STEPS,
        max_payload=LIMIT,
    )


def _pack(env: dict) -> bytes:
    return msgpack.packb(env, use_bin_type=True)


def _arr(a) -> dict:
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def _enc(msg, step: int, sender: str) -> bytes:
    return m.encode(msg, session=SESSION, step=step, sender=sender)


def _replace(msg, **kw):
    vals = {n: getattr(msg, n) for n in m.specs(type(msg))}
    vals.update(kw)
    return type(msg)(**vals)


# --------------------------------------------------------------------------------------------
# Mutators: (draw, cls, msg, step, payload) -> (bad payload, expected reasons, decode kwargs),
# or None when the kind does not apply to the type.
# --------------------------------------------------------------------------------------------


def truncated(draw, cls, msg, step, payload):
    return payload[: draw(st.integers(0, len(payload) - 1))], {"truncated"}, {}


def garbage(draw, cls, msg, step, payload):
    raw = draw(st.binary(min_size=0, max_size=64))
    head = {"truncated", "not-msgpack", "envelope", "version"}
    return b"\xc1" + raw, head, {}  # 0xc1: never used by msgpack


def envelope_types(draw, cls, msg, step, payload):
    env = msgpack.unpackb(payload)
    choice = draw(st.sampled_from(["session", "step", "stamp", "sender", "drop", "extra", "v"]))
    if choice == "drop":
        del env[draw(st.sampled_from(["session", "step", "stamp", "sender"]))]
        return _pack(env), {"envelope"}, {}
    if choice == "extra":
        env["extra"] = 1
        return _pack(env), {"envelope"}, {}
    if choice == "v":
        env["v"] = draw(st.sampled_from([0, 2, "1", 1.0, True, None]))
        return _pack(env), {"version"}, {}
    wrong = {
        "session": [1, None, b"fz", ["fz"]],
        "step": ["3", 3.0, None, True, [3]],
        "stamp": ["0", 1.5, None, False],
        "sender": [0, None, b"sim/0", {"a": 1}],
    }[choice]
    env[choice] = draw(st.sampled_from(wrong))
    return _pack(env), {"envelope"}, {}


def unknown_type(draw, cls, msg, step, payload):
    env = msgpack.unpackb(payload)
    env["type"] = draw(st.sampled_from(["nope", "", "Posterior", 3, None]))
    return _pack(env), {"unknown-type"}, {}


def body_types(draw, cls, msg, step, payload):
    env = msgpack.unpackb(payload)
    name, spec = draw(st.sampled_from(sorted(m.specs(cls).items())))
    wrong = {
        "array": ["x", 1, [1.0, 2.0], None, {"a": 1, "b": 2, "c": 3}, {"dtype": "<f8"}],
        "float": ["1.0", None, [1.0], True, b"\x00"],
        "int": [1.5, "1", None, True, [1]],
        "bool": [1, 0, "true", None],
        "str": [1, b"x", None, ["x"]],
    }[spec.kind]
    value = draw(st.sampled_from(wrong))
    if spec.kind == "array" and draw(st.booleans()):
        value = dict(env["body"][name], data=draw(st.sampled_from(["ab", 1, None, [0]])))
    env["body"][name] = value
    return _pack(env), {"type"}, {}


def fields(draw, cls, msg, step, payload):
    env = msgpack.unpackb(payload)
    choice = draw(st.sampled_from(["missing", "unknown", "not a map"]))
    if choice == "missing":
        del env["body"][draw(st.sampled_from(sorted(env["body"])))]
    elif choice == "unknown":
        env["body"]["extra"] = 0.0
    else:
        env["body"] = draw(st.sampled_from([[1, 2], "body", None, 3]))
    return _pack(env), {"fields"}, {}


def dtypes(draw, cls, msg, step, payload):
    arrays = [n for n, s in m.specs(cls).items() if s.kind == "array"]
    if not arrays:
        return None
    env = msgpack.unpackb(payload)
    name = draw(st.sampled_from(arrays))
    have = env["body"][name]["dtype"]
    env["body"][name]["dtype"] = draw(
        st.sampled_from([d for d in ("<f4", ">f8", "<i8", "<f8", "|u1", "<c16", "") if d != have])
    )
    return _pack(env), {"dtype"}, {}


def shapes(draw, cls, msg, step, payload):
    sp = m.specs(cls)
    arrays = [n for n, s in sp.items() if s.kind == "array"]
    env = msgpack.unpackb(payload)
    name = draw(st.sampled_from(arrays))
    a = getattr(msg, name)
    spec = sp[name]
    choice = draw(st.sampled_from(["rank", "bytes", "fixed", "shared", "negative"]))
    fixed = [j for j, d in enumerate(spec.shape) if isinstance(d, int)]
    symbols = Counter(d for s in sp.values() if s.kind == "array" for d in s.shape)
    shared = [j for j, d in enumerate(spec.shape) if isinstance(d, str) and symbols[d] > 1]
    if choice == "fixed" and fixed:
        j = draw(st.sampled_from(fixed))
        shape = list(a.shape)
        shape[j] += draw(st.sampled_from([-1, 1, 2])) if shape[j] > 0 else 1
        env["body"][name] = _arr(np.ones(shape, dtype=a.dtype))
    elif choice == "shared" and shared:
        j = draw(st.sampled_from(shared))
        shape = list(a.shape)
        shape[j] += 1
        env["body"][name] = _arr(np.ones(shape, dtype=a.dtype))
    elif choice == "negative":
        env["body"][name]["shape"] = [-1] * a.ndim
    elif choice == "rank" or a.size == 0:
        extra = draw(st.sampled_from([1, -1])) if a.ndim > 0 else 1
        shape = list(a.shape) + [1] if extra > 0 else list(a.shape)[:-1]
        env["body"][name]["shape"] = shape
    else:  # data length does not match the shape
        data = env["body"][name]["data"]
        cut = draw(st.integers(1, len(data)))
        env["body"][name]["data"] = data[:-cut] if draw(st.booleans()) else data + b"\0" * cut
    return _pack(env), {"shape"}, {}


def non_finite(draw, cls, msg, step, payload):
    sp = m.specs(cls)
    cand = [
        n
        for n, s in sp.items()
        if (s.kind == "array" and s.dtype == "f8" and getattr(msg, n).size) or s.kind == "float"
    ]
    if not cand:
        return None
    name = draw(st.sampled_from(cand))
    bad = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    env = msgpack.unpackb(payload)
    if sp[name].kind == "float":
        env["body"][name] = float(bad)
    else:
        a = getattr(msg, name).copy().reshape(-1)
        a[draw(st.integers(0, a.size - 1))] = bad
        env["body"][name] = _arr(a.reshape(getattr(msg, name).shape))
    return _pack(env), {"non-finite"}, {}


def covariance(draw, cls, msg, step, payload):
    names = COVS.get(cls.TYPE)
    if not names:
        return None
    name = draw(st.sampled_from(names))
    P = getattr(msg, name)
    stack = P.ndim == 3  # one covariance per robot: one of them spoiled
    if stack:
        if not len(P):
            return None
        b = draw(st.integers(0, len(P) - 1))
        whole, P = P, P[b]
    d = P.shape[0]
    if d == 0:
        return None
    choice = draw(st.sampled_from(["negative variance", "zero", "indefinite", "asymmetric"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if choice == "negative variance":
        Q = P.copy()
        j = draw(st.integers(0, d - 1))
        Q[j, j] = -draw(st.floats(0.0, 10.0))  # zero or negative
    elif choice == "zero":
        Q = np.zeros_like(P)
    elif choice == "indefinite":
        U, _ = np.linalg.qr(rng.standard_normal((d, d)))
        ev = rng.uniform(0.1, 2.0, d)
        ev[draw(st.integers(0, d - 1))] = -draw(st.floats(0.01, 5.0))
        Q = (U * ev) @ U.T
        Q = 0.5 * (Q + Q.T)
        if d == 1:
            Q = -np.abs(Q)
    else:
        if d < 2:
            return None
        Q = P.copy()
        Q[0, d - 1] += draw(st.floats(0.01, 10.0)) * (1.0 + abs(P[0, d - 1]))
    if stack:
        Q, whole = whole.copy(), Q
        Q[b] = whole
    return _enc(_replace(msg, **{name: Q}), step, SENDER[cls.TYPE]), {"covariance"}, {}


def out_of_range(draw, cls, msg, step, payload):
    neg = -draw(st.floats(1e-9, 1e6))
    t = cls.TYPE
    if t == "sensing" and msg.dt.size and (not len(msg.rel) or draw(st.booleans())):
        dt = msg.dt.copy()
        dt[draw(st.integers(0, dt.size - 1))] = neg
        bad = _replace(msg, dt=dt)
    elif t in ("sensing", "robot_report"):
        if not len(msg.rel):
            return None
        rel = msg.rel.copy()
        rel[draw(st.integers(0, len(rel) - 1)), 1] = draw(st.sampled_from([0.0, neg]))
        bad = _replace(msg, rel=rel)
    elif t == "posterior":
        bad = _replace(msg, **{draw(st.sampled_from(["accepted", "rejected"])): -1})
    elif t == "target_belief":
        f = draw(st.sampled_from(["objective0", "max_sweeps", "rtol"]))
        v = {"objective0": neg, "max_sweeps": draw(st.integers(-5, 0))}.get(f)
        if f == "rtol":
            v = draw(st.sampled_from([0.0, 1.0, 1.5, neg]))
        bad = _replace(msg, **{f: v})
    elif t == "proposal":
        f = draw(st.sampled_from(["sweep", "turn", "objective", "prev_objective"]))
        v = {"sweep": -1, "objective": neg, "prev_objective": neg}.get(f)
        if f == "turn":
            v = draw(st.sampled_from([-1, len(msg.ss), len(msg.ss) + 7]))
        bad = _replace(msg, **{f: v})
    elif t == "stats":
        f = draw(st.sampled_from(["sent", "received", "rejected", "timeouts", "late", "cpu_s"]))
        bad = _replace(msg, **{f: -1 if f != "cpu_s" else neg})
    else:
        return None
    return _enc(bad, step, SENDER[t]), {"range"}, {}


def robot_ids(draw, cls, msg, step, payload):
    t = cls.TYPE
    stranger = draw(st.sampled_from([99, -1, len(ROBOTS), 10**9]))
    if t in ("sensing", "robot_report"):
        if not len(msg.rel):
            return None
        rel = msg.rel.copy()
        rel[draw(st.integers(0, len(rel) - 1)), 0] = draw(
            st.sampled_from([float(stranger), 0.5, 2.25])
        )
        bad = _replace(msg, rel=rel)
    elif t in ("truth", "posterior", "robot_poses", "target_belief"):
        name = "ids"
        if t == "target_belief" and draw(st.booleans()):
            name = "order"
        ids = getattr(msg, name).copy()
        if not ids.size:
            return None
        if ids.size >= 2 and draw(st.booleans()):
            ids[1] = ids[0]  # repeated
        else:
            ids[draw(st.integers(0, ids.size - 1))] = stranger
        bad = _replace(msg, **{name: ids})
    else:
        return None
    return _enc(bad, step, SENDER[t]), {"robot-id"}, {}


def landmark_ids(draw, cls, msg, step, payload):
    if cls.TYPE not in ("sensing", "robot_report"):
        return None
    j = draw(st.sampled_from([LANDMARKS, LANDMARKS + 3, -1, 0.5]))
    row = np.array([[j, 2.0, 0.1]])
    return (
        _enc(_replace(msg, landmarks=np.vstack([msg.landmarks, row])), step, SENDER[cls.TYPE]),
        {"landmark-id"},
        {},
    )


def senders(draw, cls, msg, step, payload):
    t = cls.TYPE
    wrong_role = [
        s for s in sorted(m.session_members(ROBOTS)) if s.split("/")[0] not in m.SENDER_ROLES[t]
    ]
    who = draw(st.sampled_from(["robot/99", "nobody/0", "", "fusion/1", "sim"] + wrong_role))
    return _enc(msg, step, who), {"sender"}, {}


def sessions(draw, cls, msg, step, payload):
    other = draw(st.sampled_from(["other", "", SESSION + "x", SESSION.upper()]))
    return m.encode(msg, session=other, step=step, sender=SENDER[cls.TYPE]), {"session"}, {}


def steps(draw, cls, msg, step, payload):
    choice = draw(st.sampled_from(["negative", "after last", "stale", "future", "wrong"]))
    who = SENDER[cls.TYPE]
    if choice == "negative":
        return _enc(msg, -draw(st.integers(1, 10**6)), who), {"stale-step"}, {}
    if choice == "after last":
        return _enc(msg, STEPS + draw(st.integers(1, 10**9)), who), {"future-step"}, {}
    if choice == "stale":
        return payload, {"stale-step"}, {"min_step": step + draw(st.integers(1, 5))}
    if choice == "future" and step > 0:
        return payload, {"future-step"}, {"max_step": step - draw(st.integers(1, step))}
    return payload, {"wrong-step"}, {"step": step + 1}


def oversize(draw, cls, msg, step, payload):
    env = msgpack.unpackb(payload)
    env["body"]["pad"] = b"\0" * (LIMIT - len(payload) + draw(st.integers(1, 4096)))
    return _pack(env), {"oversize"}, {}


MUTATORS = {
    "truncated": truncated,
    "garbage": garbage,
    "envelope types": envelope_types,
    "unknown type": unknown_type,
    "body types": body_types,
    "fields": fields,
    "dtypes": dtypes,
    "shapes": shapes,
    "non-finite": non_finite,
    "covariance": covariance,
    "range": out_of_range,
    "robot ids": robot_ids,
    "landmark ids": landmark_ids,
    "senders": senders,
    "sessions": sessions,
    "steps": steps,
    "oversize": oversize,
}

TYPES = sorted(m.MESSAGE_TYPES)


def valid_payload(cls, seed: int, n: int, step: int):
    msg = valid_example(cls, np.random.default_rng(seed), n)
    return msg, _enc(msg, step, SENDER[cls.TYPE])


@st.composite
def malformed(draw):
    """(type, kind, bad payload, expected reasons, decode kwargs, valid payload)."""
    cls = m.MESSAGE_TYPES[draw(st.sampled_from(TYPES))]
    msg, payload = valid_payload(
        cls, draw(st.integers(0, 2**32 - 1)), draw(st.integers(1, 4)), draw(st.integers(1, 40))
    )
    step = msgpack.unpackb(payload)["step"]
    out = []
    for kind, mutate in MUTATORS.items():
        got = mutate(draw, cls, msg, step, payload)
        if got is not None:
            out.append((kind, *got))
    return cls, out, payload


class Records(logging.Handler):
    def __init__(self):
        super().__init__()
        self.records = []

    def emit(self, record):
        self.records.append(record)


MIN_PAYLOADS = 10_000


def corpus_settings(n: int):
    """hypothesis settings of the malformed-payload corpus: ``n`` examples, reproducible."""
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
    )


def test_fuzz_every_decoder_rejects_every_kind_by_its_reason():
    logger = logging.getLogger("test.fuzz")
    logger.propagate = False
    handler = Records()
    logger.addHandler(handler)
    codec = strict_codec(logger)
    mail = Mailbox(strict_codec(logging.getLogger("test.fuzz.mailbox")))
    mail.codec.log.propagate = False
    mail.codec.log.addHandler(logging.NullHandler())
    counts: Counter = Counter()  # (type, kind) -> bad payloads decoded
    reasons: Counter = Counter()
    puts = [0]

    @corpus_settings(900)
    @given(malformed())
    def prop(case):
        cls, bad, valid = case
        before = codec.received
        assert codec.decode(valid) is not None, "the valid payload of the example"
        assert codec.received == before + 1
        for kind, payload, expected, kw in bad:
            n_before = dict(codec.reasons)
            env = codec.decode(payload, **kw)  # never raises
            assert env is None, (cls.TYPE, kind)
            new = {r for r, c in codec.reasons.items() if c != n_before.get(r, 0)}
            assert len(new) == 1 and new <= expected, (cls.TYPE, kind, new, expected)
            reasons.update(new)
            if not kw:  # the same payload through a Mailbox: rejected there too, no raise
                assert mail.put("k", payload) is None, (cls.TYPE, kind)
                puts[0] += 1
            counts[(cls.TYPE, kind)] += 1

    prop()
    total = sum(counts.values())
    print(f"\n{total} malformed payloads, by reason: {dict(sorted(reasons.items()))}")
    assert total >= MIN_PAYLOADS
    assert codec.rejected == total  # every one rejected, once
    assert mail.codec.rejected == puts[0] and mail.codec.received == 0 and mail._n_kept == 0
    # every kind exercised on every type it applies to
    for t in TYPES:
        for kind in ("truncated", "body types", "shapes", "non-finite", "senders", "oversize"):
            assert counts[(t, kind)] >= 20, (t, kind, counts[(t, kind)])
    for t in COVS:
        assert counts[(t, "covariance")] >= 20
    for t in ("sensing", "robot_report", "truth", "posterior", "robot_poses",
              "target_belief"):  # fmt: skip
        assert counts[(t, "robot ids")] >= 20
    want = set(m.REASONS) - {
        "duplicate",
        "unexpected-sender",
        "key",
        "kept-full",
        "invalid",
        "wrong-message",
    }
    assert want <= set(reasons), sorted(want - set(reasons))
    # the counts by reason travel in the end-of-session Stats message
    st_ = codec.stats()
    back = m.unpack(m.encode(st_, session=SESSION, step=STEPS, sender="fusion/0")).msg
    assert json.loads(back.reasons) == dict(codec.reasons) and back.rejected == total
    # logged rate-limited: the first of each reason, then the 10th, 100th, ...
    logged = Counter(r.args[0] for r in handler.records)
    for reason, n in codec.reasons.items():
        assert logged[reason] == 1 + sum(1 for p in range(1, 8) if 10**p <= n), reason
    assert len(handler.records) < total / 100


def test_defaults_keep_current_callers_working():
    """Without a session policy: any sender and robot id, but schema and values still checked."""
    codec = m.Codec(SESSION, "fusion/0")
    rng = np.random.default_rng(3)
    post = valid_example(m.Posterior, rng, 3)
    post = _replace(post, ids=np.array([7, 8, 9]))
    assert codec.decode(_enc(post, 2, "anybody/5")) is not None
    nan = _replace(post, x=np.full((3, 3), np.nan))
    assert codec.decode(_enc(nan, 2, "anybody/5")) is None
    assert codec.reasons == Counter({"non-finite": 1}) and codec.received == 1


def test_oversize_is_checked_before_unpacking_at_the_limit():
    codec = strict_codec()
    msg, payload = valid_payload(m.Command, 0, 1, 3)
    env = msgpack.unpackb(payload)
    env["body"]["pad"] = b""
    base = len(_pack(env))
    env["body"]["pad"] = b"\0" * (LIMIT - base - 2)  # bin8/16 header sizes: adjust to LIMIT
    while len(_pack(env)) < LIMIT:
        env["body"]["pad"] += b"\0"
    at = _pack(env)
    assert len(at) == LIMIT
    assert codec.decode(at) is None and codec.reasons == Counter({"fields": 1})  # unpacked
    assert codec.decode(at + b"\0") is None and codec.reasons["oversize"] == 1  # not unpacked
    assert codec.decode(b"\xc1" * (LIMIT + 1)) is None and codec.reasons["oversize"] == 2


def test_for_scenario_knows_the_session():
    scn = sc.load("default")
    codec = m.Codec.for_scenario(scn, "s", "fusion/0")
    pol = codec.policy
    assert pol.members == {"robot/0", "robot/1", "robot/2", "sim/0", "fusion/0", "recorder/0"}
    assert pol.robots == {0, 1, 2} and pol.landmarks == 0 and pol.max_step == scn.steps
    assert pol.max_payload >= 1 << 20
    e = np.zeros(0)
    rel = m.HwSensing(
        v=e, omega=e, dt=e, rel=np.array([[3.0, 1.0, 0.0]]), target=e, landmarks=np.zeros((0, 3))
    )
    assert codec.decode(m.encode(rel, session="s", step=0, sender="sim/0")) is None
    assert codec.reasons == Counter({"robot-id": 1})


# --------------------------------------------------------------------------------------------
# No false rejects: every message of every shipped scenario passes the strictest codec
# --------------------------------------------------------------------------------------------

MRCLAM = Path(__file__).resolve().parents[3] / "shared" / "data" / "mrclam" / "Dataset6"


@pytest.mark.parametrize("name", sc.available())
def test_every_message_of_every_scenario_passes(name, tmp_path):
    from mcap.reader import make_reader

    from activesense.runtime import inprocess

    scn = sc.load(name)
    if scn.robots.role == "replay":
        if not MRCLAM.is_dir():
            pytest.skip("MR.CLAM Dataset 6 not available")
        from activesense.launch_scripts.launcher import with_recording

        scn = with_recording(scn.with_overrides(dataset=str(MRCLAM), steps=120))
    else:
        scn = scn.with_overrides(steps=6)
    inprocess.run(scn, tmp_path, session="inprocess")
    codec = m.Codec.for_scenario(scn, "inprocess", "recorder/0")
    n = 0
    with open(tmp_path / "session.mcap", "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            if channel.message_encoding == "msgpack":
                assert codec.decode(msg.data) is not None, (channel.topic, dict(codec.reasons))
                n += 1
    assert n > 0 and codec.rejected == 0 and codec.received == n
