"""Codec: round trip of every message type, rejection (counted, never raised) of bad input."""

import json

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from activesense.runtime import messages as m

ROBOTS = (0, 1, 2, 3)
LANDMARKS = 5


def _pd(rng, d):
    """A random symmetric positive definite d x d matrix."""
    A = rng.standard_normal((d, d))
    return A @ A.T + 0.1 * np.eye(d)


def _rows(rng, ids, k):
    """k rows [id, range > 0, bearing] with ids drawn from ``ids``."""
    return np.column_stack(
        [rng.choice(ids, size=k), rng.uniform(0.1, 50.0, k), rng.uniform(-np.pi, np.pi, k)]
    ).reshape(k, 3)


def sensing(v, omega, dt) -> m.HwSensing:
    """A robot's sensing of odometry ticks (v, omega, dt) and no measurements."""
    none = np.zeros((0, 3))
    return m.HwSensing(v=v, omega=omega, dt=dt, rel=none, target=np.zeros(0), landmarks=none)


def valid_example(cls, rng, n=3):
    """A random message of type ``cls`` that passes every check of a codec whose session has
    robots ROBOTS and a map of LANDMARKS landmarks (n: the size of its symbolic dimensions)."""
    f = rng.standard_normal
    ids = np.sort(rng.choice(ROBOTS, size=min(n, len(ROBOTS)), replace=False)).astype(np.int64)
    if cls is m.HwSensing:
        return cls(
            v=f(n),
            omega=f(n),
            dt=rng.uniform(0.0, 0.5, n),
            rel=_rows(rng, list(ROBOTS), n),
            target=rng.uniform(0.1, 3.0, int(rng.integers(0, 3))),
            landmarks=_rows(rng, list(range(LANDMARKS)), int(rng.integers(0, n + 1))),
        )
    if cls is m.Truth:
        return m.Truth(ids=ids, poses=f((ids.size, 3)), target=f(4))
    if cls is m.RobotReport:
        return m.RobotReport(
            pose=f(3),
            cov=_pd(rng, 3),
            phi=f((3, 3)),
            rel=_rows(rng, list(ROBOTS), n),
            target=rng.uniform(0.1, 3.0, int(rng.integers(0, 3))),
            landmarks=_rows(rng, list(range(LANDMARKS)), int(rng.integers(0, n + 1))),
        )
    if cls is m.Posterior:
        d = 3 * ids.size
        return m.Posterior(
            ids=ids,
            x=f((ids.size, 3)),
            P=_pd(rng, d),
            accepted=int(rng.integers(0, 9)),
            rejected=int(rng.integers(0, 9)),
        )
    if cls is m.RobotPoses:
        return m.RobotPoses(
            ids=ids, x=f((ids.size, 3)), P=np.array([_pd(rng, 3) for _ in ids]).reshape(-1, 3, 3)
        )
    if cls is m.TargetBelief:
        order = rng.permutation(ids).astype(np.int64)
        return m.TargetBelief(
            x_post=f(4),
            P_post=_pd(rng, 4),
            x_pred=f(4),
            P_pred=_pd(rng, 4),
            order=order,
            cs=f((order.size, 2)),
            objective0=float(rng.uniform(0, 9)),
            max_sweeps=int(rng.integers(1, 5)),
            rtol=float(rng.uniform(0.001, 0.5)),
            ids=ids,
            x=f((ids.size, 3)),
            P=np.array([_pd(rng, 3) for _ in ids]).reshape(-1, 3, 3),
        )
    if cls is m.Proposal:
        mm = max(1, ids.size)
        return m.Proposal(
            sweep=int(rng.integers(0, 4)),
            turn=int(rng.integers(0, mm)),
            s=f(2),
            ss=f((mm, 2)),
            objective=float(rng.uniform(0, 9)),
            prev_objective=float(rng.uniform(0, 9)),
            done=bool(rng.integers(0, 2)),
        )
    if cls is m.Command:
        return m.Command(position=f(2))
    if cls is m.RelativePose:
        return m.RelativePose(x=f(3), P=_pd(rng, 3))
    if cls is m.Stats:
        return m.Stats(
            sent=int(rng.integers(0, 99)),
            received=int(rng.integers(0, 99)),
            rejected=int(rng.integers(0, 99)),
            reasons=json.dumps({"duplicate": 2}),
            timeouts=0,
            late=1,
            cpu_s=float(rng.uniform(0, 9)),
            latency_ns=rng.integers(0, 10**9, n).astype(np.int64),
            sweeps=rng.integers(0, 5, n).astype(np.int64),
        )
    raise AssertionError(f"no example of {cls.TYPE}: add one")


def _example(cls, rng, n=3):
    return valid_example(cls, rng, n)


@pytest.mark.parametrize("cls", list(m.MESSAGE_TYPES.values()), ids=list(m.MESSAGE_TYPES))
def test_round_trip_every_type(cls):
    rng = np.random.default_rng(0)
    msg = _example(cls, rng)
    codec = m.Codec("s1", "robot/0")
    env = codec.decode(codec.encode(msg, step=7), expected=cls, step=7)
    assert env is not None and env.type == cls.TYPE and env.step == 7 and env.sender == "robot/0"
    for name in m.specs(cls):
        a, b = getattr(msg, name), getattr(env.msg, name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape
            assert np.array_equal(a, b)  # raw bytes: bit-exact
        else:
            assert a == b
    assert codec.sent == 1 and codec.received == 1 and codec.rejected == 0


@pytest.mark.parametrize("cls", list(m.MESSAGE_TYPES.values()), ids=list(m.MESSAGE_TYPES))
def test_schema_validates_the_envelope(cls):
    jsonschema = pytest.importorskip("jsonschema")
    schema = m.json_schema(cls)
    jsonschema.Draft202012Validator.check_schema(schema)
    env = msgpack.unpackb(
        m.encode(_example(cls, np.random.default_rng(1)), session="s", step=0, sender="sim/0")
    )
    # JSON has no bytes: validate with the raw data as a (base64-like) string
    for v in env["body"].values():
        if isinstance(v, dict):
            v["data"] = v["data"].hex()
    jsonschema.validate(env, schema)
    assert json.dumps(schema)


@given(
    a=hnp.arrays(
        np.float64,
        hnp.array_shapes(min_dims=1, max_dims=1, max_side=20),
        elements=st.floats(allow_nan=False, allow_infinity=False),
    ),
)
@settings(max_examples=50, deadline=None)
def test_round_trip_property(a):
    codec = m.Codec("s", "sim/0")
    msg = sensing(v=a, omega=-a, dt=np.abs(a))
    env = codec.decode(codec.encode(msg, step=1))
    assert np.array_equal(env.msg.v, a) and np.array_equal(env.msg.omega, -a)


def _raw(**over):
    env = msgpack.unpackb(
        m.encode(m.Command(position=np.array([1.0, 2.0])), session="s", step=3, sender="robot/1")
    )
    env.update(over)
    return env


BAD = {
    "garbage": b"\xc1\x00\x01",
    "not a map": msgpack.packb([1, 2, 3]),
    "version": msgpack.packb(_raw(v=99)),
    "unknown type": msgpack.packb(_raw(type="nope")),
    "wrong session": msgpack.packb(_raw(session="other")),
    "bad step": msgpack.packb(_raw(step="3")),
    "missing field": msgpack.packb(_raw(body={})),
    "extra field": msgpack.packb(_raw(body={**_raw()["body"], "x": 1})),
    "bad shape": msgpack.packb(
        _raw(body={"position": {"dtype": "<f8", "shape": [3], "data": b"\0" * 24}})
    ),
    "short data": msgpack.packb(
        _raw(body={"position": {"dtype": "<f8", "shape": [2], "data": b"\0" * 8}})
    ),
    "wrong dtype": msgpack.packb(
        _raw(body={"position": {"dtype": "<f4", "shape": [2], "data": b"\0" * 8}})
    ),
    "non-finite": m.encode(
        m.Command(position=np.array([np.inf, 0.0])), session="s", step=3, sender="robot/1"
    ),
}


@pytest.mark.parametrize("payload", list(BAD.values()), ids=list(BAD))
def test_bad_input_is_rejected_and_counted(payload, caplog):
    codec = m.Codec("s", "fusion/0")
    assert codec.decode(payload) is None
    assert codec.rejected == 1 and codec.received == 0 and sum(codec.reasons.values()) == 1
    assert "rejected message" in caplog.text


def test_step_and_type_checks():
    codec = m.Codec("s", "sim/0")
    payload = m.encode(m.Command(position=np.zeros(2)), session="s", step=3, sender="robot/0")
    assert codec.decode(payload, step=4) is None
    assert codec.decode(payload, expected=m.HwSensing) is None
    assert codec.decode(payload, min_step=4) is None
    assert codec.decode(payload, step=3, expected=m.Command) is not None
    assert codec.rejected == 3 and codec.received == 1


def test_symbolic_dimensions_must_agree():
    with pytest.raises(m.MessageError, match="dimension"):
        m.unpack(
            m.encode(
                sensing(v=np.zeros(3), omega=np.zeros(2), dt=np.zeros(3)),
                session="s",
                step=0,
                sender="sim/0",
            )
        )


def test_encode_refuses_unregistered_types():
    with pytest.raises(TypeError):
        m.encode(object(), session="s", step=0, sender="x")
