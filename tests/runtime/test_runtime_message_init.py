"""The wire messages' ``__init__`` (one ``__dict__`` assignment) against the dataclass's own."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest

from activesense.runtime import messages as m


def _reference(cls):
    """The same fields made into a frozen dataclass: its ``__init__`` is the dataclass's."""
    fields = [
        (f.name, f.type, dataclasses.field(default=f.default)) for f in dataclasses.fields(cls)
    ]
    return dataclasses.make_dataclass(cls.__name__, fields, frozen=True, eq=False)


def _values(cls, rng):
    out = {}
    for f in dataclasses.fields(cls):
        kind = f.metadata["spec"].kind
        out[f.name] = {
            "array": lambda: rng.normal(size=(2, 3)),
            "float": lambda: float(rng.normal()),
            "int": lambda: int(rng.integers(100)),
            "bool": lambda: bool(rng.integers(2)),
            "str": lambda: "x",
        }[kind]()
    return out


@pytest.mark.parametrize("name", sorted(m.MESSAGE_TYPES))
def test_every_message_builds_as_its_dataclass_does(name):
    cls = m.MESSAGE_TYPES[name]
    ref = _reference(cls)
    assert cls.__init__ is not ref.__init__
    assert "_set" in cls.__init__.__code__.co_names or "_set" in cls.__init__.__code__.co_freevars
    sig, ref_sig = inspect.signature(cls.__init__), inspect.signature(ref.__init__)
    assert [(p.name, p.kind, p.default) for p in sig.parameters.values()] == [
        (p.name, p.kind, p.default) for p in ref_sig.parameters.values()
    ]
    rng = np.random.default_rng(len(name))
    vals = _values(cls, rng)
    by_kw, want = cls(**vals), ref(**vals)
    by_pos = cls(*vals.values())
    for got in (by_kw, by_pos):
        assert list(vars(got)) == list(vars(want))
        for k, v in vars(want).items():
            assert vars(got)[k] is v  # the very objects, not copies
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(by_kw, next(iter(vals)), 1)
    first, *rest = vals
    with pytest.raises(TypeError):
        cls(**{k: vals[k] for k in rest})  # one missing
    with pytest.raises(TypeError):
        cls(**vals, extra=1)
    with pytest.raises(TypeError):
        cls(vals[first], **vals)  # the first given twice
    assert cls.__init__.__qualname__ == f"{cls.__qualname__}.__init__"


def test_encoded_and_decoded_through_the_new_init_the_same():
    msg = m.Proposal(
        sweep=1, turn=0, s=np.array([0.5, -1.0]), ss=np.array([[0.5, -1.0], [2.0, 3.0]]),
        objective=1.5, prev_objective=2.5, done=False,
    )  # fmt: skip
    ref = _reference(m.Proposal)
    old = m.Proposal.__new__(m.Proposal)
    object.__setattr__(old, "__dict__", vars(ref(**vars(msg))))
    a = m.encode(msg, session="s", step=3, sender="robot/0")
    b = m.encode(old, session="s", step=3, sender="robot/0")
    assert m.unpack_header(a).type == "proposal"
    env_a, env_b = m.unpack(a), m.unpack(b)
    for k in vars(msg):
        assert np.array_equal(getattr(env_a.msg, k), getattr(env_b.msg, k))
        assert np.array_equal(getattr(env_a.msg, k), getattr(msg, k))


def test_defaults_and_the_cases_left_to_the_dataclass():
    @dataclasses.dataclass(frozen=True, eq=False)
    class WithDefaults:
        a: int
        b: float = 2.5
        c: str = "c"

    ref_vals = vars(WithDefaults(1, c="z"))
    m._one_dict_init(WithDefaults)
    assert vars(WithDefaults(1, c="z")) == ref_vals == {"a": 1, "b": 2.5, "c": "z"}
    assert inspect.signature(WithDefaults.__init__).parameters["b"].default == 2.5
    with pytest.raises(TypeError):
        WithDefaults()

    @dataclasses.dataclass(frozen=True, eq=False)
    class Posted:
        a: int

        def __post_init__(self):
            object.__setattr__(self, "a", self.a * 2)

    @dataclasses.dataclass(frozen=True, eq=False)
    class Factory:
        a: list = dataclasses.field(default_factory=list)

    @dataclasses.dataclass(frozen=True, eq=False)
    class KwOnly:
        a: int = dataclasses.field(kw_only=True)

    for cls in (Posted, Factory, KwOnly):
        before = cls.__init__
        m._one_dict_init(cls)
        assert cls.__init__ is before
    assert Posted(2).a == 4 and Factory().a == [] and KwOnly(a=1).a == 1
