"""Every wire message of a session, defined once: schema, msgpack codec, validation.

Envelope (a msgpack map)::

    {"v": SCHEMA_VERSION, "type": str, "session": str, "step": int, "stamp": int (ns),
     "sender": str, "body": {field: value}}

Arrays travel as ``{"dtype": "<f8", "shape": [..], "data": <raw little-endian bytes>}``. A
message type is a frozen dataclass whose fields carry a :class:`Spec` (kind, shape, dtype); the
codec derives encoding, decoding, validation and the JSON schema (for the MCAP log) from it.
Symbolic dimensions (``"n"``) must agree between the fields of one message.

A receiver calls :meth:`Codec.decode`; a message that fails (wrong type, session, step, shape,
dtype, non-finite value) is rejected and counted, with a log line naming the reason, and
``None`` is returned: it never raises on bad input.

References: ARCHITECTURE.md, "Messages and logs".
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import re
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

SCHEMA_VERSION = 1

log = logging.getLogger("activesense.runtime.messages")


class MessageError(ValueError):
    """A message that cannot be decoded or does not match its schema."""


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
    shape: tuple = ()
    dtype: str = "f8"
    doc: str = ""


def arr(*shape, dtype: str = "f8", doc: str = ""):
    """A dataclass field holding an array of the given (partly symbolic) shape."""
    return field(metadata={"spec": Spec("array", tuple(shape), dtype, doc)})


def num(doc: str = "", default=dataclasses.MISSING):
    return field(default=default, metadata={"spec": Spec("float", doc=doc)})


def integer(doc: str = "", default=dataclasses.MISSING):
    return field(default=default, metadata={"spec": Spec("int", doc=doc)})


def text(doc: str = "", default=dataclasses.MISSING):
    return field(default=default, metadata={"spec": Spec("str", doc=doc)})


def flag(doc: str = "", default=dataclasses.MISSING):
    return field(default=default, metadata={"spec": Spec("bool", doc=doc)})


#: message type name -> class
MESSAGE_TYPES: dict[str, type] = {}


def message(name: str):
    """Register a frozen dataclass as the wire message type ``name``."""

    def deco(cls):
        cls = dataclass(frozen=True, eq=False)(cls)
        cls.TYPE = name
        if name in MESSAGE_TYPES:
            raise TypeError(f"message type {name!r} defined twice")
        MESSAGE_TYPES[name] = cls
        return cls

    return deco


@functools.cache
def _specs(cls) -> tuple:
    return tuple((f.name, f.metadata["spec"]) for f in dataclasses.fields(cls))


def specs(cls) -> dict[str, Spec]:
    """Field name -> :class:`Spec` of a message type, in field order."""
    return dict(_specs(cls))


# --------------------------------------------------------------------------------------------
# Message types. Frames: world frame (m, rad); poses are [x, y, theta].
# --------------------------------------------------------------------------------------------


@message("odometry")
class Odometry:
    """Odometry ticks of one robot from step k-1 to k (sim or hardware -> robot i).

    Tick j: forward velocity v[j] (m/s), turn rate omega[j] (rad/s), held for dt[j] (s).
    Empty at step 0.
    """

    v: np.ndarray = arr("n", doc="forward velocity per tick, m/s")
    omega: np.ndarray = arr("n", doc="turn rate per tick, rad/s")
    dt: np.ndarray = arr("n", doc="duration of each tick, s")


@message("measurements")
class Measurements:
    """Exteroceptive measurements of one robot at step k (sim or hardware -> robot i).

    ``rel`` rows: [other robot id, range (m), bearing (rad)] in the robot's frame.
    ``target``: the robot's target measurement by its modality (distance, bearing or both),
    empty when the target is out of sensing range. ``landmarks`` rows: [landmark id, range,
    bearing] (MR.CLAM).
    """

    rel: np.ndarray = arr("r", 3, doc="[robot id, range m, bearing rad]")
    target: np.ndarray = arr("m", doc="target measurement by modality, empty if none")
    landmarks: np.ndarray = arr("l", 3, doc="[landmark id, range m, bearing rad]")


@message("truth")
class Truth:
    """Ground truth at step k (sim -> log only). Empty target when there is none."""

    ids: np.ndarray = arr("n", dtype="i8", doc="robot ids")
    poses: np.ndarray = arr("n", 3, doc="robot poses [x, y, theta]")
    target: np.ndarray = arr("t", doc="target state [px, py, vx, vy], empty if none")


@message("robot_state")
class RobotState:
    """Robot i's propagated state at k (robot -> fusion).

    ``phi`` is the transition accumulated over the odometry ticks since the last fusion
    update, so the fusion center propagates the cross-covariances exactly
    (P_ij <- Phi_i P_ij Phi_j^T, Chapter 5).
    """

    pose: np.ndarray = arr(3, doc="propagated pose [x, y, theta]")
    cov: np.ndarray = arr(3, 3, doc="propagated own covariance")
    phi: np.ndarray = arr(3, 3, doc="accumulated state transition since the last update")


@message("robot_measurements")
class RobotMeasurements:
    """Robot i's own measurements at k, forwarded to the fusion center (robot -> fusion)."""

    rel: np.ndarray = arr("r", 3, doc="[robot id, range m, bearing rad]")
    target: np.ndarray = arr("m", doc="target measurement by modality, empty if none")
    landmarks: np.ndarray = arr("l", 3, doc="[landmark id, range m, bearing rad]")


@message("posterior")
class Posterior:
    """Joint CL posterior of every robot at k (fusion -> robots)."""

    ids: np.ndarray = arr("n", dtype="i8", doc="robot ids, in state order")
    x: np.ndarray = arr("n", 3, doc="posterior poses")
    P: np.ndarray = arr("d", "d", doc="joint posterior covariance, d = 3 n")
    accepted: int = integer(doc="relative measurements accepted by the gate")
    rejected: int = integer(doc="relative measurements rejected by the gate")


@message("target_belief")
class TargetBelief:
    """Target posterior at k, prior for k+1 and the Gauss-Seidel ring set-up (fusion -> robots).

    ``order`` is the ring order (robot ids); ``cs`` the relative positions
    c_i = p_S_i(k) - p_T(k+1|k) of the ring's robots, in ring order (Algorithm 2, s_i^(0) = c_i).
    """

    x_post: np.ndarray = arr("t", doc="target posterior mean at k")
    P_post: np.ndarray = arr("t", "t", doc="target posterior covariance at k")
    x_pred: np.ndarray = arr("t", doc="target prior mean for k+1")
    P_pred: np.ndarray = arr("t", "t", doc="target prior covariance for k+1")
    order: np.ndarray = arr("m", dtype="i8", doc="ring order, robot ids")
    cs: np.ndarray = arr("m", 2, doc="c_i of the ring's robots, ring order")
    objective0: float = num(doc="objective at s^(0) = c")
    max_sweeps: int = integer(doc="ring sweeps at most")
    rtol: float = num(doc="relative objective change that stops the ring")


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

    position: np.ndarray = arr(2, doc="commanded next position, m")


@message("relative_pose")
class RelativePose:
    """A formation follower's relative-pose filter state at k (follower -> log)."""

    x: np.ndarray = arr("d", doc="relative pose estimate")
    P: np.ndarray = arr("d", "d", doc="its covariance")


@message("stats")
class Stats:
    """What one process counted over the session (every process -> recorder, once at the end).

    ``latency_ns`` (sim only): per step, sim step start to all commands applied. ``sweeps``
    (fusion only): ring sweeps per step.
    """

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


def _enc_array(a: np.ndarray, spec: Spec) -> dict:
    a = np.ascontiguousarray(a, dtype=_wire_dtype(spec.dtype))
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def to_body(msg) -> dict:
    """The wire body of a message object (arrays as dtype/shape/bytes)."""
    body = {}
    for name, spec in _specs(type(msg)):
        v = getattr(msg, name)
        if spec.kind == "array":
            body[name] = _enc_array(np.asarray(v), spec)
        elif spec.kind == "float":
            body[name] = float(v)
        elif spec.kind == "int":
            body[name] = int(v)
        elif spec.kind == "bool":
            body[name] = bool(v)
        else:
            body[name] = str(v)
    return body


def encode(msg, *, session: str, step: int, sender: str, stamp: int | None = None) -> bytes:
    """msgpack bytes of ``msg`` in its envelope."""
    cls = type(msg)
    if getattr(cls, "TYPE", None) not in MESSAGE_TYPES:
        raise TypeError(f"{cls.__name__} is not a registered message type")
    env = {
        "v": SCHEMA_VERSION,
        "type": cls.TYPE,
        "session": session,
        "step": int(step),
        "stamp": time.time_ns() if stamp is None else int(stamp),
        "sender": sender,
        "body": to_body(msg),
    }
    return msgpack.packb(env, use_bin_type=True)


@functools.cache
def _wire_dtype(dtype: str) -> np.dtype:
    return np.dtype(dtype).newbyteorder("<")


def _dec_array(name: str, raw: Any, spec: Spec, dims: dict) -> np.ndarray:
    if not isinstance(raw, dict) or len(raw) != 3:
        raise MessageError(f"field {name!r}: expected an array map dtype/shape/data")
    try:
        dt, shape, data = raw["dtype"], raw["shape"], raw["data"]
    except KeyError:
        raise MessageError(f"field {name!r}: expected an array map dtype/shape/data") from None
    want = _wire_dtype(spec.dtype)
    if dt != want.str:
        raise MessageError(f"field {name!r}: dtype {dt!r}, expected {want.str!r}")
    if (
        not isinstance(shape, list)
        or len(shape) != len(spec.shape)
        or not all(type(n) is int and n >= 0 for n in shape)
    ):
        raise MessageError(f"field {name!r}: shape {shape!r}, expected {list(spec.shape)}")
    for got, exp in zip(shape, spec.shape, strict=True):
        if type(exp) is int:
            if got != exp:
                raise MessageError(f"field {name!r}: shape {shape}, expected {list(spec.shape)}")
        elif dims.setdefault(exp, got) != got:
            raise MessageError(f"field {name!r}: dimension {exp}={got}, elsewhere {dims[exp]}")
    if not isinstance(data, bytes) or len(data) != want.itemsize * math.prod(shape):
        raise MessageError(f"field {name!r}: {len(data)} data bytes for shape {shape}")
    a = np.frombuffer(data, dtype=want).reshape(shape)
    a = a.astype(want.newbyteorder("=")) if not want.isnative else a.copy()
    # A finite sum proves every element finite; only an overflowing sum needs the full check.
    if a.dtype.kind == "f" and a.size:
        with np.errstate(over="ignore", invalid="ignore"):
            total = a.sum()
        if not math.isfinite(total) and not np.isfinite(a).all():
            raise MessageError(f"field {name!r}: non-finite values")
    return a


def from_body(cls, body: Any):
    """The message object of a wire body; raises :class:`MessageError` on any mismatch."""
    sp = _specs(cls)
    if not isinstance(body, dict):
        raise MessageError("body is not a map")
    if len(body) != len(sp) or any(n not in body for n, _ in sp):
        names = {n for n, _ in sp}
        missing = sorted(names - set(body))
        extra = sorted(set(body) - names)
        raise MessageError(f"{cls.TYPE}: missing fields {missing}, unknown fields {extra}")
    dims: dict = {}
    vals = {}
    for name, spec in sp:
        v = body[name]
        if spec.kind == "array":
            vals[name] = _dec_array(name, v, spec, dims)
        elif spec.kind == "float":
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise MessageError(f"field {name!r}: {v!r} is not a number")
            if not np.isfinite(v):
                raise MessageError(f"field {name!r}: non-finite {v!r}")
            vals[name] = float(v)
        elif spec.kind == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                raise MessageError(f"field {name!r}: {v!r} is not an integer")
            vals[name] = v
        elif spec.kind == "bool":
            if not isinstance(v, bool):
                raise MessageError(f"field {name!r}: {v!r} is not a bool")
            vals[name] = v
        else:
            if not isinstance(v, str):
                raise MessageError(f"field {name!r}: {v!r} is not a string")
            vals[name] = v
    return cls(**vals)


def unpack_header(payload: bytes) -> Envelope:
    """The envelope only (``msg`` is None): validated version, type, session, step, stamp and
    sender, the body left undecoded. For a recorder that stores messages verbatim."""
    return _unpack(payload, body=False)


def unpack(payload: bytes) -> Envelope:
    """Decode and validate; raises :class:`MessageError` with the reason."""
    return _unpack(payload, body=True)


def _unpack(payload: bytes, body: bool) -> Envelope:
    try:
        env = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types on garbage
        raise MessageError(f"not msgpack: {exc.__class__.__name__}") from None
    if not isinstance(env, dict):
        raise MessageError("envelope is not a map")
    if env.get("v") != SCHEMA_VERSION:
        raise MessageError(f"schema version {env.get('v')!r}, expected {SCHEMA_VERSION}")
    cls = MESSAGE_TYPES.get(env.get("type"))
    if cls is None:
        raise MessageError(f"unknown message type {env.get('type')!r}")
    for k, t in (("session", str), ("step", int), ("stamp", int), ("sender", str)):
        if not isinstance(env.get(k), t) or isinstance(env.get(k), bool):
            raise MessageError(f"envelope field {k!r}: {env.get(k)!r}")
    return Envelope(
        env["type"],
        env["session"],
        env["step"],
        env["stamp"],
        env["sender"],
        from_body(cls, env.get("body")) if body else None,
    )


class Codec:
    """Encoder/decoder of one process, with its counters.

    Parameters
    ----------
    session : str
        The session id; messages of other sessions are rejected.
    sender : str
        This process's name, ``role/id``, written in every envelope.
    """

    def __init__(self, session: str, sender: str, logger: logging.Logger | None = None):
        self.session = session
        self.sender = sender
        self.sent = 0
        self.received = 0
        self.rejected = 0
        self.reasons: Counter = Counter()
        self.log = logger or log

    def encode(self, msg, step: int, stamp: int | None = None) -> bytes:
        self.sent += 1
        return encode(msg, session=self.session, step=step, sender=self.sender, stamp=stamp)

    def decode(
        self,
        payload: bytes,
        expected: type | tuple[type, ...] | None = None,
        step: int | None = None,
        min_step: int | None = None,
        body: bool = True,
    ) -> Envelope | None:
        """The envelope, or None (rejected, counted and logged) when it fails validation.

        ``body=False`` checks the envelope only (``msg`` None; ``expected`` not checked)."""
        try:
            env = _unpack(payload, body)
            if env.session != self.session:
                raise MessageError(f"session {env.session!r}, expected {self.session!r}")
            if body and expected is not None and not isinstance(env.msg, expected):
                raise MessageError(f"type {env.type!r} where {expected!r} was expected")
            if step is not None and env.step != step:
                raise MessageError(f"step {env.step}, expected {step}")
            if min_step is not None and env.step < min_step:
                raise MessageError(f"stale step {env.step} < {min_step}")
        except MessageError as exc:
            self.reject(str(exc))
            return None
        self.received += 1
        return env

    def reject(self, reason: str) -> None:
        self.rejected += 1
        self.reasons[re.sub(r"-?\d+(\.\d+)?", "N", reason)[:80]] += 1
        self.log.warning("rejected message: %s", reason)

    def stats(self, latency_ns=(), sweeps=(), timeouts: int = 0, late: int = 0) -> Stats:
        return Stats(
            sent=self.sent,
            received=self.received,
            rejected=self.rejected,
            reasons=json.dumps(dict(self.reasons)),
            timeouts=int(timeouts),
            late=int(late),
            cpu_s=time.process_time(),
            latency_ns=np.asarray(latency_ns, dtype=np.int64).reshape(-1),
            sweeps=np.asarray(sweeps, dtype=np.int64).reshape(-1),
        )


# --------------------------------------------------------------------------------------------
# JSON schemas (for the MCAP log)
# --------------------------------------------------------------------------------------------


def _field_schema(spec: Spec) -> dict:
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


def json_schema(cls) -> dict:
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


def empty(*shape) -> np.ndarray:
    """An empty float array of the given shape (e.g. ``empty(0, 3)``)."""
    return np.zeros(shape, dtype=float)


__all__ = [
    "SCHEMA_VERSION",
    "MESSAGE_TYPES",
    "Codec",
    "Envelope",
    "MessageError",
    "encode",
    "unpack",
    "json_schema",
    "to_body",
    "from_body",
]
