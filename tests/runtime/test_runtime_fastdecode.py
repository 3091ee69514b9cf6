"""The decoder's fast path (msgspec, closed-form small covariance checks) against the reference
path (msgpack + Python checks, LAPACK): it accepts only what the reference accepts, with the same
values, and declines everything else to the reference, which then names the reason."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from scipy.linalg import lapack
from test_runtime_fuzz import TYPES, corpus_settings, malformed, strict_codec, valid_payload

from activesense.runtime import messages as m


def _fast(payload: bytes, policy: m.Policy):
    """The fast path alone: the message, or None where it declines."""
    try:
        env, cls = m._fast_envelope(payload, policy.max_payload)
        return m._fast_body(cls, env.body, policy)
    except m._Fallback:
        return None


def _same(a, b) -> None:
    assert type(a) is type(b)
    for name in m.specs(type(a)):
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, name
            assert np.array_equal(x, y), name
            assert x.flags.writeable, name
        else:
            assert type(x) is type(y) and x == y, name


@pytest.mark.parametrize("typ", TYPES)
def test_valid_messages_take_the_fast_path_with_the_reference_values(typ):
    cls = m.MESSAGE_TYPES[typ]
    pol = strict_codec().policy
    for seed in range(60):
        _, payload = valid_payload(cls, seed, 1 + seed % 4, 1 + seed % 30)
        fast = _fast(payload, pol)
        assert fast is not None, (typ, seed)  # taken for every valid message
        ref = m.unpack(payload, pol).msg  # the reference path: msgpack + from_body
        _same(fast, ref)
        # a decoded array is its own and writeable, as the reference path's copies are
        for name in m.specs(cls):
            v = getattr(fast, name)
            if isinstance(v, np.ndarray):
                v.flat[:1] = v.flat[:1]


def test_the_fast_path_accepts_no_malformed_body():
    """Every malformed payload of the fuzz test: the fast path declines it, or accepts a body
    the reference accepts too (the rejection then comes from the envelope's checks against the
    session, common to both paths) and the codec still rejects it by the reference's reason."""
    pol = strict_codec().policy
    seen = {"declined": 0, "policy": 0}

    @corpus_settings(250)
    @given(malformed())
    def prop(case):
        cls, bad, _ = case
        for kind, payload, expected, kw in bad:
            fast = _fast(payload, pol)
            if fast is None:
                seen["declined"] += 1
            else:
                seen["policy"] += 1
                _same(fast, m.unpack(payload, pol).msg)  # the body is valid by the reference
            codec = strict_codec()
            assert codec.decode(payload, **kw) is None, (cls.TYPE, kind)
            assert set(codec.reasons) <= expected, (cls.TYPE, kind, dict(codec.reasons))

    prop()
    assert seen["declined"] > 1000 and seen["policy"] > 50, seen


def _cholesky_ok(P) -> bool:
    return lapack.dpotrf(np.array(P, dtype=float), lower=1, clean=0)[1] == 0


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_small_closed_form_pd_implies_lapack_cholesky(n):
    rng = np.random.default_rng(n)
    decided = 0
    for trial in range(4000):
        kind = trial % 5
        Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
        if kind == 0:  # well conditioned
            ev = rng.uniform(0.1, 10.0, n)
        elif kind == 1:  # nearly singular, either side of zero
            ev = rng.uniform(0.1, 10.0, n)
            ev[0] = rng.choice([-1, 1]) * 10.0 ** rng.uniform(-18, -6)
        elif kind == 2:  # indefinite
            ev = rng.uniform(-5.0, 5.0, n)
        elif kind == 3:  # huge and tiny scales
            ev = 10.0 ** rng.uniform(-150, 150, n)
        else:  # symmetric by construction but with a zero or negative variance
            ev = rng.uniform(0.1, 10.0, n)
        P = (Q * ev) @ Q.T
        P = (P + P.T) / 2
        if kind == 4:
            P[n - 1, n - 1] = -abs(P[n - 1, n - 1]) * rng.uniform(0, 1)
        if m._small_pd(P):
            decided += 1
            assert _cholesky_ok(P), (P, np.linalg.eigvalsh(P))
        elif kind == 0:
            pytest.fail(f"a well-conditioned covariance left to LAPACK: {P}")
    assert decided > 900  # every well-conditioned one (800) and more
    # an asymmetric one is never decided here (the reference's tolerance applies to it)
    P = np.eye(n) * 2.0
    if n > 1:
        P[0, 1] = 1e-12
        assert not m._small_pd(P)


def test_check_cov_rejects_what_lapack_rejects():
    for P in ([[1.0, 2.0], [2.0, 1.0]], [[0.0]], [[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1e-300]]):
        with pytest.raises(m.MessageError) as exc:
            m._check_cov("P", np.array(P))
        assert exc.value.reason == "covariance"


@pytest.mark.parametrize("typ", TYPES)
def test_encoding_is_msgpacks_own_bytes(typ):
    """The encoder (msgspec, a plan per type) writes what msgpack.packb writes for the same
    envelope built field by field from the schema (the reference to_body of arrays)."""
    import msgpack

    cls = m.MESSAGE_TYPES[typ]
    for seed in range(30):
        msg, payload = valid_payload(cls, seed, 1 + seed % 4, 1 + seed % 30)
        env = msgpack.unpackb(payload, raw=False)
        ref = {}
        for name, spec in m.specs(cls).items():
            v = getattr(msg, name)
            if spec.kind == "array":
                a = np.ascontiguousarray(v, dtype=np.dtype(spec.dtype).newbyteorder("<"))
                ref[name] = {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}
            else:
                ref[name] = {"float": float, "int": int, "bool": bool, "str": str}[spec.kind](v)
        env["body"] = ref
        assert payload == msgpack.packb(env, use_bin_type=True), (typ, seed)
        # a non-contiguous or other-dtype array takes the converting path, same bytes
        for name, spec in m.specs(cls).items():
            v = getattr(msg, name)
            if spec.kind == "array" and v.ndim == 2 and v.shape[0] == v.shape[1] and v.size:
                swapped = dict(msg.__dict__, **{name: np.asfortranarray(v)})
                alt = object.__new__(cls)
                alt.__dict__.update(swapped)
                st = env["stamp"]
                got = m.encode(alt, session=env["session"], step=env["step"],
                               sender=env["sender"], stamp=st)  # fmt: skip
                assert got == payload, (typ, name)


@pytest.mark.parametrize("typ", TYPES)
def test_the_generated_encoder_writes_the_reference_bytes_or_declines(typ):
    """The per-type encoder (one literal of the type's fields) takes every message the runtime
    builds, with the bytes of the general plan; an array that needs converting (another
    dtype, Fortran order, a list) is declined and left to the general plan."""
    cls = m.MESSAGE_TYPES[typ]
    fast = m._fast_encoder(cls)
    for seed in range(30):
        msg, payload = valid_payload(cls, seed, 1 + seed % 4, 1 + seed % 30)
        env = m.unpack_header(payload)
        args = (env.session, env.step, env.stamp, env.sender)
        ref = m._encode_reference(
            msg, session=env.session, step=env.step, sender=env.sender, stamp=env.stamp
        )
        assert ref == payload
        assert fast(msg, *args) == ref, (typ, seed)
        for name, spec in m.specs(cls).items():
            if spec.kind != "array":
                continue
            v = getattr(msg, name)
            for alt_v in (v.tolist(), v.astype(np.float32 if v.dtype.kind == "i" else np.int64)):
                alt = object.__new__(cls)
                alt.__dict__.update(dict(msg.__dict__, **{name: alt_v}))
                assert fast(alt, *args) is None, (typ, name)
            if v.ndim == 2 and min(v.shape) > 1:
                alt = object.__new__(cls)
                alt.__dict__.update(dict(msg.__dict__, **{name: np.asfortranarray(v)}))
                assert fast(alt, *args) is None, (typ, name)
