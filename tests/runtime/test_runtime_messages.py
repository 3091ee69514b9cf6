"""Codec: round trip of every message type, rejection (counted, never raised) of bad input."""

import json

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from activesense.runtime import messages as m


def _example(cls, rng, n=3):
    vals = {}
    for name, spec in m.specs(cls).items():
        if spec.kind == "array":
            shape = tuple(n if isinstance(d, str) else d for d in spec.shape)
            if spec.dtype == "i8":
                vals[name] = rng.integers(-5, 5, size=shape).astype(np.int64)
            else:
                vals[name] = rng.standard_normal(shape)
        elif spec.kind == "float":
            vals[name] = float(rng.standard_normal())
        elif spec.kind == "int":
            vals[name] = int(rng.integers(0, 100))
        elif spec.kind == "bool":
            vals[name] = True
        else:
            vals[name] = "x"
    if cls is m.Posterior:
        vals["P"] = rng.standard_normal((3 * n, 3 * n))
    return cls(**vals)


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
    msg = m.Odometry(v=a, omega=-a, dt=np.abs(a))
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
    assert codec.decode(payload, expected=m.Odometry) is None
    assert codec.decode(payload, min_step=4) is None
    assert codec.decode(payload, step=3, expected=m.Command) is not None
    assert codec.rejected == 3 and codec.received == 1


def test_symbolic_dimensions_must_agree():
    with pytest.raises(m.MessageError, match="dimension"):
        m.unpack(
            m.encode(
                m.Odometry(v=np.zeros(3), omega=np.zeros(2), dt=np.zeros(3)),
                session="s",
                step=0,
                sender="sim/0",
            )
        )


def test_encode_refuses_unregistered_types():
    with pytest.raises(TypeError):
        m.encode(object(), session="s", step=0, sender="x")
