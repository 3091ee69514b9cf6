"""Every wire message of a session, defined once: schema, msgpack codec, validation.

Envelope (a msgpack map)::

    {"v": SCHEMA_VERSION, "type": str, "session": str, "step": int, "stamp": int (ns),
     "sender": str, "body": {field: value}}

Arrays travel as ``{"dtype": "<f8", "shape": [..], "data": <raw little-endian bytes>}``. A
message type is a frozen dataclass whose fields carry a :class:`Spec` (kind, shape, dtype); the
codec derives encoding, decoding, validation and the JSON schema (for the MCAP log) from it.
Symbolic dimensions (``"n"``) must agree between the fields of one message.

A receiver calls :meth:`Codec.decode`; it never raises on bad input. A message that fails is
rejected with one of :data:`REASONS`, counted by reason (the counts travel in the process's
:class:`Stats` at the end of the session) and logged (the first of each reason, then the 10th,
100th, ...), and ``None`` is returned. The checks, in order: payload size (before unpacking),
msgpack, envelope (version, type, session, step, stamp, sender), the sender and the step
against what the codec knows of its session (:class:`Policy`: members, last step), the body
against the schema (fields, kinds, dtypes, shapes, finite values), then each type's value
checks (covariances symmetric positive definite, ranges, durations and counts non-negative,
robot and landmark ids of the session). Stale, future and duplicate messages relative to a
process's current step are the :class:`~activesense.runtime.mailbox.Mailbox`'s to reject.

References: docs/architecture.md and docs/runtime.md.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import os
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import (
    TYPE_CHECKING,
    Annotated,
    Any,
    ClassVar,
    Literal,
    Protocol,
    TypeVar,
    dataclass_transform,
)

import msgpack
import msgspec
import numpy as np

if TYPE_CHECKING:
    from activesense.runtime.scenario import Scenario

SCHEMA_VERSION = 1

log = logging.getLogger("activesense.runtime.messages")


@dataclass(frozen=True)
class Spec:
    """Wire description of one body field.

    Attributes
    ----------
    kind : {"array", "float", "int", "str", "bool"}
        The value kind.
    shape : tuple of (int or str)
        Array shape; a string is a symbolic dimension shared by the fields of a message.
    dtype : str
        numpy dtype of an array (little-endian on the wire).
    doc : str
        What the field is, with units.
    """

    kind: str
    shape: tuple[int | str, ...] = ()
    dtype: str = "f8"
    doc: str = ""


def arr(*shape: int | str, dtype: str = "f8", doc: str = "") -> Any:
    """A dataclass field holding an array of the given (partly symbolic) shape."""
    return field(metadata={"spec": Spec("array", tuple(shape), dtype, doc)})


def num(doc: str = "", default: Any = dataclasses.MISSING) -> Any:
    return field(default=default, metadata={"spec": Spec("float", doc=doc)})


def integer(doc: str = "", default: Any = dataclasses.MISSING) -> Any:
    return field(default=default, metadata={"spec": Spec("int", doc=doc)})


def text(doc: str = "", default: Any = dataclasses.MISSING) -> Any:
    return field(default=default, metadata={"spec": Spec("str", doc=doc)})


def flag(doc: str = "", default: Any = dataclasses.MISSING) -> Any:
    return field(default=default, metadata={"spec": Spec("bool", doc=doc)})


class WireMessage(Protocol):
    """A wire message type as :func:`message` makes it: a frozen dataclass with its name."""

    TYPE: ClassVar[str]
    __dataclass_fields__: ClassVar[dict[str, Any]]


_M = TypeVar("_M", bound=WireMessage)

#: message type name -> class
MESSAGE_TYPES: dict[str, type[WireMessage]] = {}


def _one_dict_init(cls: type) -> None:
    """Give a frozen message dataclass an ``__init__`` that sets the instance's ``__dict__``
    in one assignment, with the dataclass's own signature (the same parameters, order and
    defaults) and the same instance: the dataclass's writes each field through
    ``object.__setattr__`` (a call per field), which made a message about twice as dear to
    build: 2.0 -> 1.1 us for a Proposal, hot (every process builds each message it sends,
    about 24 a step at 3 robots). Right after its caches were flushed it costs about 20 us
    either way: the saving is in instructions, not in cache misses. The codec reads the fields
    from that ``__dict__``, as it fills it when it decodes. A class whose fields this does not
    cover (keyword-only, a default factory, ``init=False``, a ``__post_init__``) keeps the
    dataclass's."""
    fields = dataclasses.fields(cls)
    if hasattr(cls, "__post_init__") or any(
        f.kw_only
        or not f.init
        or f.default_factory is not dataclasses.MISSING
        or f.name in ("self", "_set")
        or f.name.startswith("_d_")
        for f in fields
    ):
        return
    defaults = {f"_d_{f.name}": f.default for f in fields if f.default is not dataclasses.MISSING}
    params = ", ".join(
        f.name if f.default is dataclasses.MISSING else f"{f.name}=_d_{f.name}" for f in fields
    )
    body = ", ".join(f"{f.name!r}: {f.name}" for f in fields)
    ns: dict[str, Any] = {"_set": object.__setattr__, **defaults}
    exec(f"def __init__(self, {params}):\n    _set(self, '__dict__', {{{body}}})\n", ns)  # noqa: S102
    init, old = ns["__init__"], vars(cls)["__init__"]  # the dataclass's
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__module__ = cls.__module__
    init.__doc__ = old.__doc__
    init.__annotations__ = dict(old.__annotations__)
    setattr(cls, "__init__", init)  # noqa: B010


@dataclass_transform(
    eq_default=False, frozen_default=True, field_specifiers=(arr, num, integer, text, flag)
)
def message(name: str) -> Callable[[type[_M]], type[_M]]:
    """Register a frozen dataclass as the wire message type ``name``."""

    def deco(cls: type[_M]) -> type[_M]:
        cls = dataclass(frozen=True, eq=False)(cls)
        _one_dict_init(cls)
        cls.TYPE = name
        if name in MESSAGE_TYPES:
            raise TypeError(f"message type {name!r} defined twice")
        MESSAGE_TYPES[name] = cls
        return cls

    return deco


@functools.cache
def _specs(cls: type[WireMessage]) -> tuple[tuple[str, Spec], ...]:
    return tuple((f.name, f.metadata["spec"]) for f in dataclasses.fields(cls))


def specs(cls: type[WireMessage]) -> dict[str, Spec]:
    """Field name -> :class:`Spec` of a message type, in field order."""
    return dict(_specs(cls))


# --------------------------------------------------------------------------------------------
# Message types. Frames: world frame (m, rad); poses are [x, y, theta].
# --------------------------------------------------------------------------------------------


@message("sensing")
class HwSensing:
    """Robot i's sensing of step k (sim or hardware -> robot i): the odometry ticks from step
    k-1 to k and the exteroceptive measurements at k, in one message.

    Tick j: forward velocity v[j] (m/s), turn rate omega[j] (rad/s), held for dt[j] (s); no
    ticks at step 0. ``rel`` rows: [other robot id, range (m), bearing (rad)] in the robot's
    frame. ``target``: the robot's target measurement by its modality (distance, bearing or
    both), empty when the target is out of sensing range. ``landmarks`` rows: [landmark id,
    range, bearing] (MR.CLAM).
    """

    TYPE: ClassVar[str]  # "sensing", set by @message
    v: np.ndarray = arr("n", doc="forward velocity per tick, m/s")
    omega: np.ndarray = arr("n", doc="turn rate per tick, rad/s")
    dt: np.ndarray = arr("n", doc="duration of each tick, s")
    rel: np.ndarray = arr("r", 3, doc="[robot id, range m, bearing rad]")
    target: np.ndarray = arr("m", doc="target measurement by modality, empty if none")
    landmarks: np.ndarray = arr("l", 3, doc="[landmark id, range m, bearing rad]")


@message("truth")
class Truth:
    """Ground truth at step k (sim -> log only). Empty target when there is none."""

    TYPE: ClassVar[str]  # "truth", set by @message
    ids: np.ndarray = arr("n", dtype="i8", doc="robot ids")
    poses: np.ndarray = arr("n", 3, doc="robot poses [x, y, theta]")
    target: np.ndarray = arr("t", doc="target state [px, py, vx, vy], empty if none")


@message("robot_report")
class RobotReport:
    """Robot i's report of step k to the fusion center: its propagated state and its own
    measurements, in one message (robot -> fusion).

    ``phi`` is the transition accumulated over the odometry ticks since the last fusion
    update, so the fusion center propagates the cross-covariances exactly
    (P_ij <- Phi_i P_ij Phi_j^T, Chapter 5). ``rel``, ``target`` and ``landmarks`` are the
    robot's measurements of step k as the hardware gave them (:class:`HwSensing`).
    """

    TYPE: ClassVar[str]  # "robot_report", set by @message
    pose: np.ndarray = arr(3, doc="propagated pose [x, y, theta]")
    cov: np.ndarray = arr(3, 3, doc="propagated own covariance")
    phi: np.ndarray = arr(3, 3, doc="accumulated state transition since the last update")
    rel: np.ndarray = arr("r", 3, doc="[robot id, range m, bearing rad]")
    target: np.ndarray = arr("m", doc="target measurement by modality, empty if none")
    landmarks: np.ndarray = arr("l", 3, doc="[landmark id, range m, bearing rad]")


@message("posterior")
class Posterior:
    """Joint CL posterior of every robot at k (fusion -> robots)."""

    TYPE: ClassVar[str]  # "posterior", set by @message
    ids: np.ndarray = arr("n", dtype="i8", doc="robot ids, in state order")
    x: np.ndarray = arr("n", 3, doc="posterior poses")
    P: np.ndarray = arr("d", "d", doc="joint posterior covariance, d = 3 n")
    accepted: int = integer(doc="relative measurements accepted by the gate")
    rejected: int = integer(doc="relative measurements rejected by the gate")


@message("robot_poses")
class RobotPoses:
    """Every robot's pose posterior at k: its mean and its own 3x3 block of the joint
    covariance (fusion -> robots, in a session without a target: with one, the same fields go
    in the :class:`TargetBelief`).

    A robot resets its own filter from its block only, so this is what the robots take; the
    joint posterior (:class:`Posterior`, n^2 blocks) goes to the log. Per robot it is O(n)
    bytes and checks instead of O(n^2): the joint one to every robot was O(n^3) a step.
    """

    TYPE: ClassVar[str]  # "robot_poses", set by @message
    ids: np.ndarray = arr("n", dtype="i8", doc="robot ids, in state order")
    x: np.ndarray = arr("n", 3, doc="posterior poses")
    P: np.ndarray = arr("n", 3, 3, doc="each robot's marginal covariance (its block of P)")


@message("target_belief")
class TargetBelief:
    """Target posterior at k, prior for k+1, the Gauss-Seidel ring set-up, and every robot's
    pose posterior at k (fusion -> robots): all a robot takes from the fusion center in a
    session with a target, in one message.

    ``order`` is the ring order (robot ids); ``cs`` the relative positions
    c_i = p_S_i(k) - p_T(k+1|k) of the ring's robots, in ring order (Algorithm 2, s_i^(0) = c_i).
    ``ids``, ``x``, ``P``: each robot's mean and its own 3x3 block of the joint covariance, as
    in :class:`RobotPoses` (which a session without a target sends instead).
    """

    TYPE: ClassVar[str]  # "target_belief", set by @message
    x_post: np.ndarray = arr("t", doc="target posterior mean at k")
    P_post: np.ndarray = arr("t", "t", doc="target posterior covariance at k")
    x_pred: np.ndarray = arr("t", doc="target prior mean for k+1")
    P_pred: np.ndarray = arr("t", "t", doc="target prior covariance for k+1")
    order: np.ndarray = arr("m", dtype="i8", doc="ring order, robot ids")
    cs: np.ndarray = arr("m", 2, doc="c_i of the ring's robots, ring order")
    objective0: float = num(doc="objective at s^(0) = c")
    max_sweeps: int = integer(doc="ring sweeps at most")
    rtol: float = num(doc="relative objective change that stops the ring")
    ids: np.ndarray = arr("n", dtype="i8", doc="robot ids of the poses, in state order")
    x: np.ndarray = arr("n", 3, doc="posterior poses")
    P: np.ndarray = arr("n", 3, 3, doc="each robot's marginal covariance (its block of P)")


@message("proposal")
class Proposal:
    """Robot i's turn of the Gauss-Seidel ring (robot -> its successor, the ring, fusion).

    ``s`` is the new relative position s_i = p_S_i(k+1) - p_T(k+1|k) of Eq. (3.81); ``ss``
    every ring robot's latest proposal (ring order), so the successor builds P_i of Eq. (3.82)
    from this one message; ``objective`` the trace of the posterior with ``ss``, evaluated at
    a sweep's last turn (other turns carry ``prev_objective``: only the stop rule needs it);
    ``prev_objective`` the objective at the end of the previous sweep (s^(0) = c at sweep 0);
    ``done`` ends the ring (Algorithm 2, line 7).
    """

    TYPE: ClassVar[str]  # "proposal", set by @message
    sweep: int = integer(doc="sweep index, from 0")
    turn: int = integer(doc="position of the robot in the ring order")
    s: np.ndarray = arr(2, doc="relative position proposal, m")
    ss: np.ndarray = arr("m", 2, doc="latest proposals of every ring robot, ring order, m")
    objective: float = num(doc="objective after this turn, m^2")
    prev_objective: float = num(doc="objective at the end of the previous sweep, m^2")
    done: bool = flag(doc="the ring stops after this turn")


@message("command")
class Command:
    """Robot i's motion command for k -> k+1: the next position (robot -> sim or hardware)."""

    TYPE: ClassVar[str]  # "command", set by @message
    position: np.ndarray = arr(2, doc="commanded next position, m")


@message("relative_pose")
class RelativePose:
    """A formation follower's relative-pose filter state at k (follower -> log)."""

    TYPE: ClassVar[str]  # "relative_pose", set by @message
    x: np.ndarray = arr("d", doc="relative pose estimate")
    P: np.ndarray = arr("d", "d", doc="its covariance")


@message("stats")
class Stats:
    """What one process counted over the session (every process -> recorder, once at the end).

    ``latency_ns`` (sim only): per step, sim step start to all commands applied. ``sweeps``
    (fusion only): ring sweeps per step.
    """

    TYPE: ClassVar[str]  # "stats", set by @message
    sent: int = integer(doc="messages sent")
    received: int = integer(doc="messages accepted")
    rejected: int = integer(doc="messages rejected")
    reasons: str = text(doc="JSON map reason -> count")
    timeouts: int = integer(doc="waits of the step protocol that passed their deadline")
    late: int = integer(doc="steps over the real-time period (sim only)")
    cpu_s: float = num(doc="CPU time of the process so far (user + system), s")
    latency_ns: np.ndarray = arr("k", dtype="i8", doc="per-step latency, ns (sim only)")
    sweeps: np.ndarray = arr("s", dtype="i8", doc="ring sweeps per step (fusion only)")


# --------------------------------------------------------------------------------------------
# Rejection reasons
# --------------------------------------------------------------------------------------------

#: every reason a message is rejected for (the keys of the counts in :class:`Stats`)
REASONS: dict[str, str] = {
    "oversize": "payload larger than the limit (checked before unpacking)",
    "truncated": "payload ends inside a msgpack value",
    "not-msgpack": "payload is not one msgpack document",
    "envelope": "envelope not a map, a field missing or of the wrong type, or unknown fields",
    "version": "another schema version",
    "unknown-type": "unknown message type",
    "session": "a message of another session",
    "sender": "sender not a member of the session, or of a role that does not send this type",
    "stale-step": "step below the receiver's current step (or negative)",
    "future-step": "step beyond the receiver's window ahead, or beyond the session's last step",
    "wrong-step": "step other than the one asked for",
    "wrong-message": "message type other than the one asked for",
    "fields": "body not a map, or body fields missing or unknown",
    "type": "a value of the wrong type",
    "dtype": "array of the wrong dtype",
    "shape": "array of the wrong shape (or data length, or dimensions that disagree)",
    "non-finite": "NaN or infinite value",
    "covariance": "covariance not symmetric positive definite (e.g. a zero or negative variance)",
    "range": "value out of its range (negative duration, range, count or objective, ...)",
    "robot-id": "robot id not of the session's robots (or not an integer, or repeated)",
    "landmark-id": "landmark id not of the map (or not an integer)",
    "duplicate": "the same message twice",
    "unexpected-sender": "a message from a sender the receiver does not wait for",
    "key": "sender does not match the key the message came on",
    "kept-full": "the receiver's store of messages kept for later steps is full",
    "invalid": "any other failure",
}

#: message type -> roles that may send it (checked when the Codec knows the session's members)
SENDER_ROLES: dict[str, tuple[str, ...]] = {
    "sensing": ("sim", "hw"),
    "truth": ("sim",),
    "robot_report": ("robot",),
    "posterior": ("fusion",),
    "robot_poses": ("fusion",),
    "target_belief": ("fusion",),
    "proposal": ("robot",),
    "command": ("robot",),
    "relative_pose": ("robot",),
    "stats": ("robot", "fusion", "sim", "recorder", "hw"),
}

#: default largest payload, bytes (a Codec made for a scenario computes its own)
MAX_PAYLOAD = 4 << 20


class MessageError(ValueError):
    """A message that cannot be decoded or does not match its schema.

    ``reason`` is one of :data:`REASONS`; ``detail`` says what was wrong (str() is
    ``"reason: detail"``).
    """

    def __init__(self, reason: str, detail: str = ""):
        if reason not in REASONS:  # a free-form message: kept whole as the detail
            reason, detail = "invalid", f"{reason}{': ' if detail else ''}{detail}"
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


def split_reason(text: str) -> tuple[str, str]:
    """``(reason, detail)`` of a rejection text ``"reason: detail"`` (``"invalid"`` when the
    text does not start with a known reason)."""
    head, sep, rest = str(text).partition(": ")
    if head in REASONS:
        return head, rest
    return "invalid", str(text)


@dataclass(frozen=True)
class Policy:
    """What a receiver knows of its session, for the checks that need it (None: not checked).

    Attributes
    ----------
    members : frozenset of str or None
        The senders of the session (``role/id``).
    robots : frozenset of int or None
        The session's robot ids (ids in bodies: HwSensing.rel, Posterior.ids, ...).
    landmarks : int or None
        Number of landmarks of the map (ids 0 .. landmarks - 1).
    max_step : int or None
        The session's last step (its statistics' step).
    max_payload : int or None
        Largest payload accepted, bytes.
    """

    members: frozenset[str] | None = None
    robots: frozenset[int] | None = None
    landmarks: int | None = None
    max_step: int | None = None
    max_payload: int | None = MAX_PAYLOAD


_OPEN = Policy()


def session_members(robot_ids: Iterable[int]) -> frozenset[str]:
    """The senders of a session with these robots: ``robot/i``, ``sim/0``, ``fusion/0``,
    ``recorder/0``."""
    return frozenset([f"robot/{int(i)}" for i in robot_ids] + ["sim/0", "fusion/0", "recorder/0"])


def payload_limit(n_robots: int, steps: int, n_landmarks: int = 0) -> int:
    """A payload bound for a session: 4x its largest legal message (the joint posterior, the
    per-step statistics or a measurement message), at least 1 MiB."""
    d = 3 * int(n_robots)
    posterior = 8 * (d * d + d + n_robots)
    stats = 16 * (int(steps) + 1) + 8192
    meas = 24 * (4 * int(n_robots) + 4 * int(n_landmarks))
    return max(1 << 20, 4 * (max(posterior, stats, meas) + 1024))


# --------------------------------------------------------------------------------------------
# Codec
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Envelope:
    """A decoded message with its envelope."""

    type: str
    session: str
    step: int
    stamp: int
    sender: str
    msg: Any


def _enc_array(a: np.ndarray, spec: Spec) -> dict[str, Any]:
    a = np.ascontiguousarray(a, dtype=_wire_dtype(spec.dtype))
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


#: an encoding plan's field: name, kind, wire dtype (arrays; None otherwise), its str, spec
_EncField = tuple[str, int, "np.dtype[Any] | None", str, Spec]


@functools.cache
def _enc_plan(cls: type[WireMessage]) -> tuple[_EncField, ...]:
    """Per field of ``cls``: (name, kind, wire dtype, its str, spec)."""
    out: list[_EncField] = []
    for name, spec in _specs(cls):
        want = _wire_dtype(spec.dtype) if spec.kind == "array" else None
        out.append((name, _KINDS[spec.kind], want, want.str if want is not None else "", spec))
    return tuple(out)


def to_body(msg: WireMessage) -> dict[str, Any]:
    """The wire body of a message object (arrays as dtype/shape/bytes)."""
    body: dict[str, Any] = {}
    for name, kind, want, want_str, spec in _enc_plan(type(msg)):
        v = getattr(msg, name)
        if kind == _ARRAY:
            if type(v) is np.ndarray and v.dtype == want and v.flags.c_contiguous:
                body[name] = {"dtype": want_str, "shape": list(v.shape), "data": v.tobytes()}
            else:
                body[name] = _enc_array(np.asarray(v), spec)
        elif kind == _FLOAT:
            body[name] = float(v)
        elif kind == _INT:
            body[name] = int(v)
        elif kind == _BOOL:
            body[name] = bool(v)
        else:
            body[name] = str(v)
    return body


#: msgpack encoder of envelopes (msgspec: the same bytes as ``msgpack.packb(..,
#: use_bin_type=True)`` for these maps of str, int, float, bool and bytes, in their order)
_ENCODER = msgspec.msgpack.Encoder()


def encode(
    msg: WireMessage, *, session: str, step: int, sender: str, stamp: int | None = None
) -> bytes:
    """msgpack bytes of ``msg`` in its envelope."""
    stamp = time.time_ns() if stamp is None else int(stamp)
    c = compiled_encoder()
    if c is not None:  # the compiled path: one call (None: an array to convert first)
        out = c.encode(msg, session, step, stamp, sender)
        if out is not None:
            return out
    return _encode_python(msg, session, step, stamp, sender)


def _encode_python(msg: WireMessage, session: str, step: int, stamp: int, sender: str) -> bytes:
    """:func:`encode` without the compiled path: the generated encoder, else the general plan
    (any array-like field); TypeError for a class that is not a message type."""
    cls = type(msg)
    if getattr(cls, "TYPE", None) not in MESSAGE_TYPES:
        raise TypeError(f"{cls.__name__} is not a registered message type")
    out = _fast_encoder(cls)(msg, session, int(step), stamp, sender)
    if out is not None:
        return out
    return _encode_reference(msg, session=session, step=step, sender=sender, stamp=stamp)


def _encode_reference(
    msg: WireMessage, *, session: str, step: int, sender: str, stamp: int | None = None
) -> bytes:
    """:func:`encode` by the general plan (:func:`to_body`): any array-like field."""
    cls = type(msg)
    env = {
        "v": SCHEMA_VERSION,
        "type": cls.TYPE,
        "session": session,
        "step": int(step),
        "stamp": time.time_ns() if stamp is None else int(stamp),
        "sender": sender,
        "body": to_body(msg),
    }
    return _ENCODER.encode(env)


@functools.cache
def _fast_encoder(cls: type[WireMessage]) -> Callable[..., bytes | None]:
    """``enc(msg, session, step, stamp, sender)``: the bytes of :func:`_encode_reference` for
    a message of ``cls`` whose arrays are already contiguous arrays of their wire dtype (what
    the runtime's own messages hold), the envelope and body written out as one literal of the
    type's fields instead of a loop over its plan; None for anything else (the reference then
    converts it). ``tests/runtime/test_runtime_fastdecode.py`` holds the two to the same bytes."""
    env: dict[str, Any] = {
        "_nd": np.ndarray,
        "_E": _ENCODER.encode,
        "_V": SCHEMA_VERSION,
        "_T": cls.TYPE,
    }
    lines = ["def enc(msg, session, step, stamp, sender):"]
    items = []
    casts = {_FLOAT: "float", _INT: "int", _BOOL: "bool", _STR: "str"}
    for j, (name, kind, want, want_str, _) in enumerate(_enc_plan(cls)):
        lines.append(f"    f{j} = msg.{name}")
        if kind == _ARRAY:
            env[f"dt{j}"] = want
            lines += [
                f"    if type(f{j}) is not _nd or f{j}.dtype != dt{j} or not "
                f"f{j}.flags.c_contiguous:",
                "        return None",
            ]
            items.append(
                f"{name!r}: {{'dtype': {want_str!r}, 'shape': list(f{j}.shape), "
                f"'data': f{j}.tobytes()}}"
            )
        else:
            items.append(f"{name!r}: {casts[kind]}(f{j})")
    lines.append(
        "    return _E({'v': _V, 'type': _T, 'session': session, 'step': step, 'stamp': stamp,"
        f" 'sender': sender, 'body': {{{', '.join(items)}}}}})"
    )
    exec(compile("\n".join(lines), f"<fast encoder of {cls.TYPE}>", "exec"), env)
    return env["enc"]


@functools.cache
def _wire_dtype(dtype: str) -> np.dtype[Any]:
    return np.dtype(dtype).newbyteorder("<")


_ARRAY, _FLOAT, _INT, _BOOL, _STR = range(5)
_KINDS = {"array": _ARRAY, "float": _FLOAT, "int": _INT, "bool": _BOOL, "str": _STR}


#: a decoding plan's field: name, kind, shape, wire dtype, its str, itemsize, float?; the
#: dtype is None unless the kind is an array (Any: the kind says which, where it is used)
_Field = tuple[str, int, tuple[int | str, ...], Any, str, int, bool]

#: a type's value checks (raise MessageError)
_Check = Callable[[Any, "Policy"], None]


@functools.cache
def _plan(cls: type[WireMessage]) -> tuple[tuple[_Field, ...], frozenset[str], _Check | None]:
    """The decoding plan of a message type: per field (name, kind, shape, wire dtype, its
    str, itemsize, float?), the set of names, and the value checks."""
    fields: list[_Field] = []
    for name, spec in _specs(cls):
        want = _wire_dtype(spec.dtype) if spec.kind == "array" else None
        fields.append(
            (
                name,
                _KINDS[spec.kind],
                spec.shape,
                want,
                want.str if want is not None else "",
                want.itemsize if want is not None else 0,
                want is not None and want.kind == "f",
            )
        )
    return tuple(fields), frozenset(n for n, *_ in fields), _CHECKS.get(cls.TYPE)


def _dec_array(
    name: str,
    raw: Any,
    shape_spec: tuple[int | str, ...],
    want: np.dtype[Any],
    want_str: str,
    itemsize: int,
    dims: dict[int | str, int],
) -> np.ndarray:
    if type(raw) is not dict or len(raw) != 3:
        raise MessageError("type", f"field {name!r}: expected an array map dtype/shape/data")
    dt, shape, data = raw.get("dtype"), raw.get("shape"), raw.get("data")
    if shape is None or data is None or dt is None:
        raise MessageError("type", f"field {name!r}: expected an array map dtype/shape/data")
    if dt != want_str:
        raise MessageError("dtype", f"field {name!r}: dtype {dt!r}, expected {want_str!r}")
    if type(shape) is not list or len(shape) != len(shape_spec):
        raise MessageError("shape", f"field {name!r}: shape {shape!r}, expected {shape_spec}")
    count = 1
    for got, exp in zip(shape, shape_spec):  # noqa: B905 (lengths checked above)
        if type(got) is not int or got < 0:
            raise MessageError("shape", f"field {name!r}: shape {shape!r}")
        if type(exp) is int:
            if got != exp:
                raise MessageError("shape", f"field {name!r}: shape {shape}, expected {shape_spec}")
        else:
            prev = dims.setdefault(exp, got)
            if prev != got:
                raise MessageError(
                    "shape", f"field {name!r}: dimension {exp}={got}, elsewhere {prev}"
                )
        count *= got
    if type(data) is not bytes:
        raise MessageError("type", f"field {name!r}: data is not bytes")
    if len(data) != itemsize * count:
        raise MessageError("shape", f"field {name!r}: {len(data)} data bytes for shape {shape}")
    a = np.frombuffer(data, dtype=want).reshape(shape)
    return a.copy() if want.isnative else a.astype(want.newbyteorder("="))


def from_body(cls: type[_M], body: Any, policy: Policy | None = None) -> _M:
    """The message object of a wire body; raises :class:`MessageError` on any mismatch: the
    schema (fields, kinds, dtypes, shapes), finite values, and the type's value checks
    (covariances symmetric positive definite, ranges, ids; those that need the session's
    robots or map only with a ``policy`` that knows them)."""
    fields, names, check = _plan(cls)
    if type(body) is not dict:
        raise MessageError("fields", "body is not a map")
    if len(body) != len(fields) or not names.issuperset(body):
        missing = sorted(names - set(body))
        extra = sorted(map(str, set(body) - names))
        raise MessageError("fields", f"{cls.TYPE}: missing fields {missing}, unknown {extra}")
    dims: dict[int | str, int] = {}  # symbolic dimension -> its size in this message
    vals: dict[str, Any] = {}
    for name, kind, shape_spec, want, want_str, itemsize, is_float in fields:
        v = body[name]
        if kind == _ARRAY:
            a = _dec_array(name, v, shape_spec, want, want_str, itemsize, dims)
            if is_float and a.size and not np.isfinite(a).all():
                raise MessageError("non-finite", f"field {name!r}: non-finite values")
            vals[name] = a
        elif kind == _FLOAT:
            tv = type(v)
            if tv is float:
                if not math.isfinite(v):
                    raise MessageError("non-finite", f"field {name!r}: {v!r}")
            elif tv is int:
                v = float(v)
            else:
                raise MessageError("type", f"field {name!r}: {v!r} is not a number")
            vals[name] = v
        elif kind == _INT:
            if type(v) is not int:
                raise MessageError("type", f"field {name!r}: {v!r} is not an integer")
            vals[name] = v
        elif kind == _BOOL:
            if type(v) is not bool:
                raise MessageError("type", f"field {name!r}: {v!r} is not a bool")
            vals[name] = v
        else:
            if type(v) is not str:
                raise MessageError("type", f"field {name!r}: {v!r} is not a string")
            vals[name] = v
    msg = object.__new__(cls)  # every field is set: the frozen __init__'s work, without it
    msg.__dict__.update(vals)
    if check is not None:
        check(msg, policy or _OPEN)
    return msg


_ENV_KEYS = frozenset(("v", "type", "session", "step", "stamp", "sender", "body"))


def _envelope(payload: Any, limit: int | None) -> tuple[dict[str, Any], type[WireMessage]]:
    """The envelope map and the message class, validated (body left undecoded)."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise MessageError("not-msgpack", f"payload is a {type(payload).__name__}, not bytes")
    if limit is not None and len(payload) > limit:
        raise MessageError("oversize", f"{len(payload)} bytes, limit {limit}")
    try:
        env = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types on garbage
        text = str(exc)
        if isinstance(exc, ValueError) and ("incomplete" in text or "exceeds max" in text):
            raise MessageError("truncated", text) from None
        raise MessageError("not-msgpack", f"{exc.__class__.__name__}: {text}") from None
    if type(env) is not dict:
        raise MessageError("envelope", "envelope is not a map")
    v = env.get("v")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise MessageError("version", f"schema version {v!r}, expected {SCHEMA_VERSION}")
    typ = env.get("type")
    cls = MESSAGE_TYPES.get(typ) if type(typ) is str else None
    if cls is None:
        raise MessageError("unknown-type", f"unknown message type {typ!r}")
    if (
        type(env.get("session")) is not str
        or type(env.get("step")) is not int
        or type(env.get("stamp")) is not int
        or type(env.get("sender")) is not str
        or len(env) != 7
        or not _ENV_KEYS.issuperset(env)
    ):
        bad = {k: env.get(k) for k in ("session", "step", "stamp", "sender")}
        raise MessageError("envelope", f"envelope {bad!r} (keys {sorted(map(str, env))})")
    if env["step"] < 0:
        raise MessageError("stale-step", f"negative step {env['step']}")
    return env, cls


def unpack_header(payload: bytes) -> Envelope:
    """The envelope only (``msg`` is None): validated version, type, session, step, stamp and
    sender, the body left undecoded. For a recorder that stores messages verbatim."""
    env, _ = _envelope(payload, None)
    return Envelope(env["type"], env["session"], env["step"], env["stamp"], env["sender"], None)


def unpack(payload: bytes, policy: Policy | None = None) -> Envelope:
    """Decode and validate; raises :class:`MessageError` with the reason."""
    env, cls = _envelope(payload, None if policy is None else policy.max_payload)
    msg = from_body(cls, env["body"], policy)
    return Envelope(env["type"], env["session"], env["step"], env["stamp"], env["sender"], msg)


# --------------------------------------------------------------------------------------------
# The fast path of decoding: the same acceptance, validated in C where msgspec can
# --------------------------------------------------------------------------------------------


class _WireEnvelope(msgspec.Struct, forbid_unknown_fields=True):
    v: int
    type: str
    session: str
    step: int
    stamp: int
    sender: str
    body: msgspec.Raw


_ENVELOPE_DECODER = msgspec.msgpack.Decoder(_WireEnvelope)
_SCALAR_TYPES = {_FLOAT: float, _INT: int, _BOOL: bool, _STR: str}


@functools.cache
def _fast_plan(
    cls: type[WireMessage],
) -> tuple[msgspec.msgpack.Decoder[Any], tuple[_Field, ...], _Check | None]:
    """msgspec's decoder of the body of ``cls`` (its fields' types: arrays as dtype/shape/data
    maps, scalars by kind, every field required, no other) and the decoding plan."""
    fields, _, check = _plan(cls)
    struct = msgspec.defstruct(
        f"_Wire_{cls.TYPE}",
        [
            (n, _wire_array_type(cls.TYPE, n, shape, want_str) if kind == _ARRAY else
             _SCALAR_TYPES[kind])
            for n, kind, shape, _, want_str, *_ in fields
        ],
        forbid_unknown_fields=True,
    )  # fmt: skip
    return msgspec.msgpack.Decoder(struct), fields, check


def _wire_array_type(typ: str, name: str, shape_spec: tuple[int | str, ...], want_str: str) -> Any:
    """The msgspec struct of one array field: its dtype string, its rank and its fixed
    dimensions checked in C (a symbolic dimension: any int >= 0; the builder checks the shared
    ones and the byte count)."""
    dims = tuple(
        Literal[exp] if type(exp) is int else Annotated[int, msgspec.Meta(ge=0)]
        for exp in shape_spec
    )
    shape_t = tuple[dims] if dims else tuple[()]  # type: ignore[valid-type]
    return msgspec.defstruct(
        f"_WireArray_{typ}_{name}",
        [("dtype", Literal[want_str]), ("shape", shape_t), ("data", bytes)],
        forbid_unknown_fields=True,
    )


#: float arrays up to this many values are checked finite by math.fsum (no numpy call)
_FSUM_MAX = 64


def _finite(data: bytes, count: int) -> bool:
    """Are the ``count`` native float64 values of ``data`` all finite? (fsum's result is inf
    or nan when any value is, and it raises on an overflow of finite values: declined.)"""
    if count <= _FSUM_MAX:
        try:
            return math.isfinite(math.fsum(memoryview(data).cast("d")))
        except OverflowError:
            return False
    return bool(np.isfinite(np.frombuffer(data, dtype=np.float64)).all())


class _Fallback(Exception):
    """The fast path declines: the reference path decides (and says why it rejects)."""


def _fast_envelope(payload: Any, limit: int | None) -> tuple[_WireEnvelope, type[WireMessage]]:
    """The envelope (body left raw) and the message class, or _Fallback."""
    if type(payload) is not bytes or (limit is not None and len(payload) > limit):
        raise _Fallback
    try:
        env = _ENVELOPE_DECODER.decode(payload)
    except Exception:  # noqa: BLE001 - msgspec's errors: the reference path names the reason
        raise _Fallback from None
    cls = MESSAGE_TYPES.get(env.type)
    if env.v != SCHEMA_VERSION or cls is None or env.step < 0:
        raise _Fallback
    return env, cls


@functools.cache
def _fast_builder(cls: type[WireMessage]) -> Callable[[Any], dict[str, Any]]:
    """A function ``body -> field values`` for the msgspec body of ``cls``, generated from its
    plan with every check of :func:`from_body`'s schema part written out (dtype, rank, fixed
    and shared dimensions, byte count, finite values), so that a valid body costs no loop over
    a plan; anything else raises _Fallback."""
    fields, _, _ = _plan(cls)
    lines = ["def build(body):"]
    env: dict[str, Any] = {
        "F": _Fallback,
        "_finite": _finite,
        "_nd": np.ndarray,
        "_isfinite": math.isfinite,
    }
    bound: set[int | str] = set()  # the symbolic dimensions met so far
    for j, (name, kind, shape_spec, want, _, itemsize, is_float) in enumerate(fields):
        if kind == _ARRAY:
            if not want.isnative:  # a byte swap is the reference path's
                lines.append("    raise F")
                break
            env[f"dt{j}"] = want
            # dtype, rank, fixed dimensions and dimensions >= 0: checked by msgspec
            # (_wire_array_type); here the shared dimensions and the byte count
            lines += [f"    v = body.{name}", "    s = v.shape"]
            count = []
            for r, exp in enumerate(shape_spec):
                if type(exp) is int:
                    count.append(str(exp))
                elif exp in bound:
                    lines += [f"    if s[{r}] != d_{exp}:", "        raise F"]
                    count.append(f"d_{exp}")
                else:
                    bound.add(exp)
                    lines.append(f"    d_{exp} = s[{r}]")
                    count.append(f"d_{exp}")
            lines += [
                f"    n = {' * '.join(count) or '1'}",
                "    data = v.data",
                f"    if len(data) != {itemsize} * n:",
                "        raise F",
            ]
            if is_float:
                lines += ["    if n and not _finite(data, n):", "        raise F"]
            lines.append(f"    f_{j} = _nd(s, dt{j}, bytearray(data))  # its own, writeable")
        elif kind == _FLOAT:
            lines += [
                f"    x = body.{name}",
                "    if not _isfinite(x):",
                "        raise F",
                f"    f_{j} = float(x)",
            ]
        else:
            lines.append(f"    f_{j} = body.{name}")
    else:
        items = ", ".join(f"{name!r}: f_{j}" for j, (name, *_) in enumerate(fields))
        lines.append(f"    return {{{items}}}")
    exec(compile("\n".join(lines), f"<fast decoder of {cls.TYPE}>", "exec"), env)
    return env["build"]


def _fast_body(cls: type[_M], raw: msgspec.Raw, policy: Policy) -> _M:
    """The message object of a raw body, accepted exactly when :func:`from_body` accepts it
    (with the same values); anything else raises _Fallback."""
    decoder, fields, check = _fast_plan(cls)
    try:
        body = decoder.decode(raw)
    except Exception:  # noqa: BLE001
        raise _Fallback from None
    vals = _fast_builder(cls)(body)
    msg = object.__new__(cls)
    msg.__dict__.update(vals)
    if check is not None:
        try:
            check(msg, policy)
        except MessageError:
            raise _Fallback from None
    return msg


try:  # the compiled path (activesense/runtime/_wire.c); optional: without it, the above
    from activesense.runtime import _wire
except ImportError:  # pragma: no cover - built where a C compiler is (setup.py)
    _wire = None  # type: ignore[assignment]

#: ``ACTIVESENSE_WIRE=0`` in a process's environment: its codecs take the Python path only
#: (the launcher passes its environment on to every process of a session)
WIRE_ENV = "ACTIVESENSE_WIRE"


def compiled_path() -> bool:
    """Do this process's codecs take the compiled path (built, and not switched off by
    ``ACTIVESENSE_WIRE=0``)?"""
    return _wire is not None and os.environ.get(WIRE_ENV, "1") != "0"


@functools.cache
def _wire_plans() -> list[tuple[str, type, tuple[str, ...], tuple[Any, ...]]]:
    """Every message type's plan as the compiled decoder takes it: (type, class, the roles
    that send it, fields); a field (name, kind, shape, wire dtype string, ``'f'``/``'i'``,
    itemsize), a symbolic dimension as ``-(slot + 1)`` (its slot the same in every field of
    the type)."""
    plans = []
    for name, cls in MESSAGE_TYPES.items():
        fields, _, _ = _plan(cls)
        slots: dict[str, int] = {}
        out = []
        for fname, kind, shape, want, want_str, itemsize, is_float in fields:
            dims = tuple(
                d if type(d) is int else -(slots.setdefault(str(d), len(slots)) + 1) for d in shape
            )
            code = 0 if want is None else ord("f" if is_float else want.kind)
            out.append((fname, kind, dims, want_str, code, itemsize))
        plans.append((name, cls, SENDER_ROLES[name], tuple(out)))
    return plans


@functools.cache
def compiled_encoder() -> Any:
    """The compiled encoder of every message type (None when the package was installed
    without it, or ``ACTIVESENSE_WIRE=0``): ``encode(msg, session, step, stamp, sender)``
    returns :func:`_fast_encoder`'s bytes, or None for a message it does not take (an array
    to convert first)."""
    return _wire.Encoder(_wire_plans()) if compiled_path() else None


def compiled_decoder(session: str, policy: Policy) -> Any:
    """The compiled path of a codec of ``session`` with ``policy`` (None when the package
    was installed without it, or ``ACTIVESENSE_WIRE=0``): ``decode(payload, expected, step,
    min_step, max_step, body)``
    returns the Envelope :meth:`Codec.decode` would, or None where it is not sure (the Python
    path then decides and names the reason)."""
    if not compiled_path():
        return None
    return _wire.Decoder(
        _wire_plans(),
        Envelope,
        session,
        policy.members,
        None if policy.robots is None else sorted(policy.robots),
        policy.landmarks,
        policy.max_step,
        policy.max_payload,
    )


#: logged rejections of one reason: the first, then the 10th, 100th, ... (with the count)
def _log_this(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1


class Codec:
    """Encoder/decoder of one process, with its counters.

    Parameters
    ----------
    session : str
        The session id; messages of other sessions are rejected.
    sender : str
        This process's name, ``role/id``, written in every envelope.
    logger : logging.Logger, optional
        Where rejections are logged (rate-limited: the first of each reason, then the 10th,
        100th, ... with the count so far).
    members : iterable of str, optional
        The session's senders (``role/id``, :func:`session_members`); with it, a message from
        anyone else, or of a type its role does not send (:data:`SENDER_ROLES`), is rejected.
        Default: not checked.
    robot_ids : iterable of int, optional
        The session's robot ids; ids in bodies outside them are rejected. Default: not checked.
    landmarks : int, optional
        Number of landmarks of the map; landmark ids outside are rejected. Default: not checked.
    max_step : int, optional
        The session's last step (its statistics'); later steps are rejected. Default: none.
    max_payload : int, optional
        Largest payload accepted, bytes, checked before unpacking (default :data:`MAX_PAYLOAD`).
    compiled : bool, optional
        Take valid messages by the compiled path (:func:`compiled_decoder`, one C call) where
        the package has it (default). False: the Python path only (the tests' reference).

    Use :meth:`for_scenario` to set all of them from a scenario.
    """

    def __init__(
        self,
        session: str,
        sender: str,
        logger: logging.Logger | None = None,
        *,
        members: Iterable[str] | None = None,
        robot_ids: Iterable[int] | None = None,
        landmarks: int | None = None,
        max_step: int | None = None,
        max_payload: int | None = MAX_PAYLOAD,
        compiled: bool = True,
    ):
        self.session = session
        self.sender = sender
        self.sent = 0
        self.received = 0
        self.rejected = 0
        self.reasons: Counter[str] = Counter()
        self.log = logger or log
        self.policy = Policy(
            members=None if members is None else frozenset(map(str, members)),
            robots=None if robot_ids is None else frozenset(int(i) for i in robot_ids),
            landmarks=None if landmarks is None else int(landmarks),
            max_step=None if max_step is None else int(max_step),
            max_payload=None if max_payload is None else int(max_payload),
        )
        self.compiled = bool(compiled)
        self._compiled: tuple[str, Policy, Any] | None = None  # (for session, policy, decoder)

    @classmethod
    def for_scenario(
        cls, scn: Scenario, session: str, sender: str, logger: logging.Logger | None = None
    ) -> Codec:
        """The codec of a process of a session of scenario ``scn``: members, robot ids, map
        size, last step and payload limit from it."""
        return cls(
            session,
            sender,
            logger,
            members=session_members(scn.robot_ids),
            robot_ids=scn.robot_ids,
            landmarks=len(scn.landmarks),
            max_step=scn.steps,
            max_payload=payload_limit(scn.robots.count, scn.steps, len(scn.landmarks)),
        )

    def encode(self, msg: WireMessage, step: int, stamp: int | None = None) -> bytes:
        self.sent += 1
        stamp = time.time_ns() if stamp is None else int(stamp)
        c = compiled_encoder()
        if c is not None:  # encode()'s compiled path, without its frame
            out = c.encode(msg, self.session, step, stamp, self.sender)
            if out is not None:
                return out
        return _encode_python(msg, self.session, step, stamp, self.sender)

    def decode(
        self,
        payload: bytes,
        expected: type | tuple[type, ...] | None = None,
        step: int | None = None,
        min_step: int | None = None,
        body: bool = True,
        max_step: int | None = None,
    ) -> Envelope | None:
        """The envelope, or None (rejected, counted by reason and logged) when it fails
        validation; never raises.

        ``step``: the step asked for; ``min_step`` / ``max_step``: the window of steps
        accepted (below: stale, above: future). ``body=False`` checks the envelope only
        (``msg`` None; ``expected`` not checked)."""
        pol = self.policy
        c = self._compiled
        if c is None or c[0] is not self.session or c[1] is not pol:  # made for these
            dec = compiled_decoder(self.session, pol) if self.compiled else None
            c = self._compiled = (self.session, pol, dec)
        if c[2] is not None:  # the compiled path: one call for a valid message
            out = c[2].decode(payload, expected, step, min_step, max_step, body)
            if out is not None:
                self.received += 1
                return out
        msg = None
        env: dict[str, Any]  # the envelope's fields (the fast path's, or the reference path's)
        try:
            try:  # valid messages: validated in C where it can; the rest below, as before
                fast, cls = _fast_envelope(payload, pol.max_payload)
                if body and (expected is None or issubclass(cls, expected)):
                    msg = _fast_body(cls, fast.body, pol)
                env = {"session": fast.session, "step": fast.step, "stamp": fast.stamp,
                       "sender": fast.sender}  # fmt: skip
            except _Fallback:
                fast = None
                env, cls = _envelope(payload, pol.max_payload)
            k, sender = env["step"], env["sender"]
            if env["session"] != self.session:
                raise MessageError("session", f"{env['session']!r}, expected {self.session!r}")
            if pol.members is not None:
                if sender not in pol.members:
                    raise MessageError("sender", f"{sender!r} is not of the session")
                if sender.partition("/")[0] not in SENDER_ROLES[cls.TYPE]:
                    raise MessageError("sender", f"a {cls.TYPE} from {sender!r}")
            if pol.max_step is not None and k > pol.max_step:
                raise MessageError("future-step", f"step {k} after the last, {pol.max_step}")
            if step is not None and k != step:
                raise MessageError("wrong-step", f"step {k}, expected {step}")
            if min_step is not None and k < min_step:
                raise MessageError("stale-step", f"step {k} < {min_step}")
            if max_step is not None and k > max_step:
                raise MessageError("future-step", f"step {k} > {max_step}")
            if body and expected is not None and not issubclass(cls, expected):
                raise MessageError("wrong-message", f"{cls.TYPE!r} where {expected!r} expected")
            if body and msg is None:
                msg = from_body(cls, env["body"], pol)
        except MessageError as exc:
            self.reject(exc.reason, exc.detail)
            return None
        except Exception as exc:  # a bug, not the input: still never raise on a message
            self.reject("invalid", f"{exc.__class__.__name__}: {exc}")
            return None
        self.received += 1
        out = object.__new__(Envelope)  # Envelope(...) without the frozen __init__'s cost
        out.__dict__.update(
            type=cls.TYPE,
            session=env["session"],
            step=k,
            stamp=env["stamp"],
            sender=sender,
            msg=msg,
        )
        return out

    def reject(self, reason: str, detail: str = "") -> None:
        """Count (by reason) and log a rejected message. ``reason``: one of :data:`REASONS`, or
        a text ``"reason: detail"`` (a free text is counted as ``invalid``)."""
        if reason not in REASONS:
            reason, more = split_reason(reason)
            detail = f"{more}; {detail}" if detail else more
        self.rejected += 1
        self.reasons[reason] += 1
        n = self.reasons[reason]
        if _log_this(n):
            self.log.warning("rejected message (%s, %d so far): %s", reason, n, detail)

    def revoke(self, reason: str, detail: str = "") -> None:
        """Reject a message that :meth:`decode` had accepted (a receiver's own checks: a
        duplicate, an unexpected sender, a stale step): it counts as rejected, not received."""
        self.received -= 1
        self.reject(reason, detail)

    def stats(
        self,
        latency_ns: Iterable[int] | np.ndarray = (),
        sweeps: Iterable[int] | np.ndarray = (),
        timeouts: int = 0,
        late: int = 0,
    ) -> Stats:
        return Stats(
            sent=self.sent,
            received=self.received,
            rejected=self.rejected,
            reasons=json.dumps(dict(sorted(self.reasons.items()))),
            timeouts=int(timeouts),
            late=int(late),
            cpu_s=time.process_time(),
            latency_ns=np.asarray(latency_ns, dtype=np.int64).reshape(-1),
            sweeps=np.asarray(sweeps, dtype=np.int64).reshape(-1),
        )


# --------------------------------------------------------------------------------------------
# Value checks of each message type (after the schema): raise MessageError(reason, detail)
# --------------------------------------------------------------------------------------------

_potrf: Callable[..., Any] | None = None  # scipy's dpotrf, imported on first use


def _cholesky_info(P: np.ndarray) -> int:
    global _potrf
    if _potrf is None:
        from scipy.linalg import lapack

        _potrf = lapack.dpotrf
    return int(_potrf(P, lower=1, clean=0)[1])


#: relative asymmetry tolerated in a covariance (round-off of a filter's update)
SYM_RTOL = 1e-9


#: a closed-form Cholesky pivot of a small covariance below this fraction of its largest
#: variance is left to LAPACK (so that rounding never decides differently from dpotrf)
_PIVOT_MARGIN = 1e-9


def _small_pd(P: np.ndarray) -> bool:
    """True when a small ``P`` (up to SMALL_COV_MAX = 4 rows) is exactly symmetric
    and clearly positive definite (every Cholesky pivot above _PIVOT_MARGIN of its largest
    variance); False: undecided (LAPACK decides)."""
    return _small_pd_rows(P.tolist())


def _small_pd_rows(a: list[list[float]]) -> bool:
    """:func:`_small_pd` of a matrix given as its rows (lists of floats)."""
    n = len(a)
    if n == 4:
        return _pd4(a)
    if n == 1:
        return a[0][0] > 0.0
    if n == 2:
        (a11, a12), (a21, a22) = a
        if a12 != a21 or not a11 > 0.0:
            return False
        tol = _PIVOT_MARGIN * max(a11, abs(a22))
        return a11 > tol and a22 - a12 * a12 / a11 > tol
    (a11, a12, a13), (a21, a22, a23), (a31, a32, a33) = a
    if a12 != a21 or a13 != a31 or a23 != a32 or not a11 > 0.0:
        return False
    tol = _PIVOT_MARGIN * max(a11, abs(a22), abs(a33))
    l21, l31 = a12 / a11, a13 / a11
    d2 = a22 - l21 * a12
    if not (a11 > tol and d2 > tol):
        return False
    l32 = (a23 - l31 * a12) / d2
    return a33 - l31 * a13 - l32 * l32 * d2 > tol


def _pd4(a: list[list[float]]) -> bool:
    """:func:`_small_pd` of a 4x4 (a target's covariance), its Cholesky written out."""
    (a11, a12, a13, a14), (a21, a22, a23, a24), (a31, a32, a33, a34), (a41, a42, a43, a44) = a
    if a12 != a21 or a13 != a31 or a14 != a41 or a23 != a32 or a24 != a42 or a34 != a43:
        return False
    if not a11 > 0.0:
        return False
    tol = _PIVOT_MARGIN * max(a11, abs(a22), abs(a33), abs(a44))
    l21, l31, l41 = a12 / a11, a13 / a11, a14 / a11
    d2 = a22 - l21 * a12
    if not (a11 > tol and d2 > tol):
        return False
    l32, l42 = (a23 - l31 * a12) / d2, (a24 - l41 * a12) / d2
    d3 = a33 - l31 * a13 - l32 * l32 * d2
    if not d3 > tol:
        return False
    l43 = (a34 - l41 * a13 - l42 * l32 * d2) / d3
    return a44 - l41 * a14 - l42 * l42 * d2 - l43 * l43 * d3 > tol


#: covariances up to this size are checked in closed form first (:func:`_small_pd`): 1x1 to
#: 4x4 (a robot's pose, a target's state); a numpy and LAPACK call costs 10x as much right
#: after a process is woken (docs/cpu.md)
SMALL_COV_MAX = 4


def _check_cov(name: str, P: np.ndarray) -> None:
    """Symmetric (to SYM_RTOL of its largest variance) and positive definite (Cholesky; a
    small one that is clearly so in closed form, without a LAPACK call)."""
    if not P.size:
        return
    if P.shape[0] <= SMALL_COV_MAX and _small_pd(P):
        return
    if not (P == P.T).all():
        asym = float(np.abs(P - P.T).max())
        scale = float(np.abs(np.diagonal(P)).max())
        if not asym <= SYM_RTOL * scale:
            raise MessageError("covariance", f"field {name!r}: not symmetric ({asym:.3g})")
    if _cholesky_info(P) != 0:
        raise MessageError("covariance", f"field {name!r}: not positive definite")


def _check_covs(name: str, Ps: np.ndarray) -> None:
    """A stack of covariances (n, d, d), each checked as by :func:`_check_cov` (which one, and
    why). Small ones in closed form from one ``tolist``: the loop runs the same few lines n
    times, where a numpy or LAPACK call per block (or ``np.linalg`` on the stack, with its
    Python wrappers) would cost tens of microseconds right after the process is woken."""
    if not Ps.size:
        return
    undecided: Iterable[int] = range(len(Ps))
    if Ps.shape[1] <= SMALL_COV_MAX:
        undecided = [j for j, rows in enumerate(Ps.tolist()) if not _small_pd_rows(rows)]
    for j in undecided:  # the single check decides (and names the block it rejects)
        _check_cov(f"{name}[{j}]", Ps[j])


def _check_ids(
    name: str, ids: list[float], robots: frozenset[int] | None, unique: bool = True
) -> None:
    for x in ids:
        if x != x // 1 or x < 0:
            raise MessageError("robot-id", f"field {name!r}: id {x!r} is not an index")
        if robots is not None and int(x) not in robots:
            raise MessageError("robot-id", f"field {name!r}: robot {x!r} not of the session")
    if unique and len(set(ids)) != len(ids):
        raise MessageError("robot-id", f"field {name!r}: repeated ids {ids}")


def _check_rows(name: str, rows: np.ndarray, pol: Policy, landmark: bool) -> None:
    """[id, range, bearing] rows: ids known, ranges > 0."""
    if not rows.size:
        return
    for row in rows.tolist():
        j, rng = row[0], row[1]
        if landmark:
            if j != j // 1 or j < 0 or (pol.landmarks is not None and j >= pol.landmarks):
                raise MessageError("landmark-id", f"field {name!r}: landmark {j!r} not of the map")
        elif j != j // 1 or j < 0 or (pol.robots is not None and int(j) not in pol.robots):
            raise MessageError("robot-id", f"field {name!r}: robot {j!r} not of the session")
        if not rng > 0.0:
            raise MessageError("range", f"field {name!r}: range {rng!r} <= 0")


def _nonneg(name: str, v: float) -> None:
    if not v >= 0:
        raise MessageError("range", f"field {name!r}: {v!r} < 0")


def _check_sensing(msg: HwSensing, pol: Policy) -> None:
    if msg.dt.size and not min(msg.dt.tolist()) >= 0.0:  # (finite: checked before)
        raise MessageError("range", "field 'dt': negative tick duration")
    _check_measurements(msg, pol)


def _check_measurements(msg: HwSensing | RobotReport, pol: Policy) -> None:
    _check_rows("rel", msg.rel, pol, False)
    _check_rows("landmarks", msg.landmarks, pol, True)
    if msg.target.size > 2:
        raise MessageError("shape", f"field 'target': {msg.target.size} values, at most 2")


def _check_truth(msg: Truth, pol: Policy) -> None:
    _check_ids("ids", msg.ids.tolist(), pol.robots)
    if msg.target.size not in (0, 4):
        raise MessageError("shape", f"field 'target': {msg.target.size} values, expected 0 or 4")


def _check_report(msg: RobotReport, pol: Policy) -> None:
    _check_cov("cov", msg.cov)
    _check_measurements(msg, pol)


def _check_posterior(msg: Posterior, pol: Policy) -> None:
    n = msg.ids.size
    if msg.P.shape[0] != 3 * n:
        raise MessageError("shape", f"field 'P': {msg.P.shape[0]} rows for {n} robots")
    _check_ids("ids", msg.ids.tolist(), pol.robots)
    _check_cov("P", msg.P)
    _nonneg("accepted", msg.accepted)
    _nonneg("rejected", msg.rejected)


def _check_poses(msg: RobotPoses | TargetBelief, pol: Policy) -> None:
    _check_ids("ids", msg.ids.tolist(), pol.robots)
    _check_covs("P", msg.P)


def _check_belief(msg: TargetBelief, pol: Policy) -> None:
    t = msg.x_post.size
    if t not in (0, 4):
        raise MessageError("shape", f"target state of {t} values, expected 0 or 4")
    _check_cov("P_post", msg.P_post)
    _check_cov("P_pred", msg.P_pred)
    _check_ids("order", msg.order.tolist(), pol.robots)
    _nonneg("objective0", msg.objective0)
    if msg.max_sweeps < 1:
        raise MessageError("range", f"field 'max_sweeps': {msg.max_sweeps} < 1")
    if not 0.0 < msg.rtol < 1.0:
        raise MessageError("range", f"field 'rtol': {msg.rtol} not in (0, 1)")
    _check_poses(msg, pol)


def _check_proposal(msg: Proposal, pol: Policy) -> None:
    _nonneg("sweep", msg.sweep)
    if not 0 <= msg.turn < len(msg.ss):
        raise MessageError("range", f"field 'turn': {msg.turn} not in [0, {len(msg.ss)})")
    _nonneg("objective", msg.objective)
    _nonneg("prev_objective", msg.prev_objective)


def _check_relpose(msg: RelativePose, pol: Policy) -> None:
    _check_cov("P", msg.P)


def _check_stats(msg: Stats, pol: Policy) -> None:
    for name in ("sent", "received", "rejected", "timeouts", "late", "cpu_s"):
        _nonneg(name, getattr(msg, name))
    for name in ("latency_ns", "sweeps"):
        a = getattr(msg, name)
        if a.size and a.min() < 0:
            raise MessageError("range", f"field {name!r}: negative values")
    try:
        reasons = json.loads(msg.reasons)
    except ValueError:
        raise MessageError("type", "field 'reasons': not JSON") from None
    if type(reasons) is not dict or not all(
        type(v) is int and v >= 0 and len(k) <= 64 for k, v in reasons.items()
    ):
        raise MessageError("type", "field 'reasons': not a map reason -> count")


_CHECKS: dict[str, _Check] = {
    "sensing": _check_sensing,
    "truth": _check_truth,
    "robot_report": _check_report,
    "posterior": _check_posterior,
    "robot_poses": _check_poses,
    "target_belief": _check_belief,
    "proposal": _check_proposal,
    "relative_pose": _check_relpose,
    "stats": _check_stats,
}


# --------------------------------------------------------------------------------------------
# JSON schemas (for the MCAP log)
# --------------------------------------------------------------------------------------------


def _field_schema(spec: Spec) -> dict[str, Any]:
    if spec.kind == "array":
        return {
            "type": "object",
            "description": spec.doc + f" (shape {list(spec.shape)}, dtype {spec.dtype})",
            "properties": {
                "dtype": {"type": "string", "const": np.dtype(spec.dtype).newbyteorder("<").str},
                "shape": {
                    "type": "array",
                    "items": {"type": "integer", "minimum": 0},
                    "minItems": len(spec.shape),
                    "maxItems": len(spec.shape),
                },
                "data": {"type": "string", "contentEncoding": "binary"},
            },
            "required": ["dtype", "shape", "data"],
            "additionalProperties": False,
        }
    t = {"float": "number", "int": "integer", "bool": "boolean", "str": "string"}[spec.kind]
    return {"type": t, "description": spec.doc}


def json_schema(cls: type[WireMessage]) -> dict[str, Any]:
    """JSON schema (draft 2020-12) of the envelope of message type ``cls`` as msgpack carries it.

    Raw array bytes are msgpack ``bin``; the schema marks them ``contentEncoding: binary``.
    """
    sp = specs(cls)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"activesense.{cls.TYPE}",
        "description": (cls.__doc__ or "").strip(),
        "type": "object",
        "properties": {
            "v": {"const": SCHEMA_VERSION},
            "type": {"const": cls.TYPE},
            "session": {"type": "string"},
            "step": {"type": "integer"},
            "stamp": {"type": "integer", "description": "ns since the Unix epoch"},
            "sender": {"type": "string"},
            "body": {
                "type": "object",
                "properties": {n: _field_schema(s) for n, s in sp.items()},
                "required": list(sp),
                "additionalProperties": False,
            },
        },
        "required": ["v", "type", "session", "step", "stamp", "sender", "body"],
        "additionalProperties": False,
    }


def empty(*shape: int) -> np.ndarray:
    """An empty float array of the given shape (e.g. ``empty(0, 3)``)."""
    return np.zeros(shape, dtype=float)


__all__ = [
    "SCHEMA_VERSION",
    "MESSAGE_TYPES",
    "MAX_PAYLOAD",
    "REASONS",
    "SENDER_ROLES",
    "Codec",
    "Policy",
    "payload_limit",
    "session_members",
    "split_reason",
    "unpack_header",
    "Envelope",
    "MessageError",
    "WireMessage",
    "encode",
    "unpack",
    "json_schema",
    "to_body",
    "from_body",
]
