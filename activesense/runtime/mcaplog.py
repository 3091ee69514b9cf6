"""session.mcap: every wire message on its key, plus Foxglove visualization channels.

Wire channels: topic = the Zenoh key, message encoding ``msgpack`` (in MCAP's well-known
registry), one JSON schema per message type (schema encoding ``jsonschema``; the schema describes
the msgpack envelope, raw array bytes marked ``contentEncoding: binary``).

Visualization channels (message encoding ``json``, schema encoding ``jsonschema``, Foxglove's own
schemas embedded verbatim from ``foxglove_schemas/``, since Foxglove does not decode msgpack):

=============================  =======================  ==========================================
topic                          schema                   content
=============================  =======================  ==========================================
``/viz/truth``                 foxglove.SceneUpdate     true robots (arrows) and target (sphere)
``/viz/robots``                foxglove.SceneUpdate     estimated robots, 3-sigma position ellipses
``/viz/target``                foxglove.SceneUpdate     estimated target, 3-sigma position ellipse
``/viz/plan``                  foxglove.SceneUpdate     each robot's commanded next position (the
                                                        ring's result), a line from its estimate
``/viz/trajectory/NAME``       foxglove.PosesInFrame    last poses of robot_i, target (estimates),
                                                        truth_robot_i, truth_target
``/plot/trace``                activesense.plot.trace   per step: trace of the position covariance
``/plot/error``                activesense.plot.error   per step: position error against the truth
``/plot/latency``              activesense.plot.latency per step: truth sent -> last command sent
=============================  =======================  ==========================================

Chunks and flushing: messages go into an lz4 chunk, closed and written when it reaches
``chunk_size`` bytes or when its first message is ``flush_after`` seconds old (checked on every
message and on :meth:`McapLog.tick`, which the recorder calls when idle); the file is unbuffered,
so a closed chunk is in the kernel at once. A recorder killed by SIGKILL thus loses at most its
open chunk (``flush_after`` seconds plus one idle tick), and the file stays readable up to its
last closed chunk by a streaming reader.

The visualization channels are drawn by :class:`SessionLog` when the file is finished (or, with
a live view, as the messages come): see its ``defer_viz``.
"""

from __future__ import annotations

import functools
import itertools
import json
import math
import struct
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, cast

import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, IndexType, Writer
from numpy.typing import ArrayLike

from activesense.estimation.metrics import ellipse_xy, position_error, rmse
from activesense.runtime import messages as m

if TYPE_CHECKING:
    from activesense.runtime.live import LiveView

#: suffix of the spool of messages to draw when the file is finished (SessionLog.defer_viz)
VIZ_SPOOL_SUFFIX = ".viz-spool"
#: write buffer of that spool, bytes
SPOOL_BUFFER = 1 << 20
_SPOOL_HEAD = struct.Struct("<Iq")  # payload bytes, log time (ns)

#: chunk size bound, bytes (the time bound below usually closes a chunk first)
CHUNK_SIZE = 1024 * 1024
#: a chunk is closed and written once its first message is this old, s
FLUSH_AFTER_S = 0.5
WORLD = "world"
#: MCAP metadata record holding the resolved scenario (key ``json``: the scenario JSON text)
SCENARIO_METADATA = "activesense.scenario"
SCENARIO_KEY = "json"


class _WriteThrough:
    """A write-through view of an unbuffered file: what the writer writes (a closed chunk and
    its indexes) reaches the kernel at once and so survives a SIGKILL. (The writer would wrap a
    raw file in a buffer of its own.)"""

    def __init__(self, raw: IO[bytes]):
        self._raw = raw

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view.nbytes:
            view = view[self._raw.write(view) :]
        return len(data)

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        pass


#: an MCAP Message record's head: opcode, record length, channel id, sequence, log time,
#: publish time (the data follows)
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")


class _MessageIndex(MessageIndex):
    """mcap's MessageIndex record, written with one pack of all its entries (mcap's writes
    each time and offset with a call of its own: two calls per message when a chunk closes)."""

    def write(self, stream: Any) -> None:
        recs = self.records
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write(struct.pack(f"<HI{2 * len(recs)}Q", self.channel_id, 16 * len(recs),
                                 *itertools.chain.from_iterable(recs)))  # fmt: skip
        stream.finish_record()


class _FastMessages:
    """mcap's ``Writer.add_message`` written out: the same bytes, the same chunk, index and
    statistics entries, in a few lines instead of about forty Python calls (a message record,
    five struct packs and three seeks into the chunk's buffer, a dataclass, properties), which
    the recorder paid for each of the session's messages (docs/cpu.md).

    It uses the writer's own state (mcap 1.6's, name-mangled), so :meth:`of` returns None when
    the installed mcap is not laid out so, and the writer's ``add_message`` is called instead.
    ``tests/runtime/test_runtime_mcaplog.py`` holds the two to the same file, byte for byte."""

    def __init__(self, writer: Writer):
        w: Any = writer
        self._chunk = w._Writer__chunk_builder
        self._stats = w._Writer__statistics
        self._size = int(w._Writer__chunk_size)
        self._finalize = w._Writer__finalize_chunk
        self._rec = self._chunk.record_writer
        for name in ("message_indices", "num_messages", "message_start_time", "message_end_time"):
            getattr(self._chunk, name)
        self._rec._buffer.tell()
        for name in ("message_count", "message_start_time", "message_end_time"):
            getattr(self._stats, name)
        if not hasattr(self._stats.channel_message_counts, "__missing__"):
            raise AttributeError("channel_message_counts: not a defaultdict")

    @classmethod
    def of(cls, writer: Writer) -> _FastMessages | None:
        try:
            return cls(writer)
        except AttributeError:
            return None

    def add_many(self, log: McapLog, items: Iterable[tuple[int, int, bytes, int]]) -> None:
        """Write each ``(channel id, log time, data, publish time)`` of ``items`` as a message
        of ``log`` (its sequence numbers, count and chunk age: :meth:`McapLog._add_many`), in
        one loop: a batch of the recorder's costs one Python frame, not five a message."""
        st, cb, size, rec = self._stats, self._chunk, self._size, self._rec
        finalize = self._finalize
        counts, indices, head = st.channel_message_counts, cb.message_indices, _MESSAGE_HEAD.pack
        seqs, clock, flush_after, op = log._seq, log._clock, log.flush_after, Opcode.MESSAGE
        for cid, log_time, data, publish_time in items:
            seq = seqs.get(cid, 0)
            seqs[cid] = seq + 1
            if st.message_count == 0 or log_time < st.message_start_time:
                st.message_start_time = log_time
            if log_time > st.message_end_time:
                st.message_end_time = log_time
            counts[cid] += 1
            st.message_count += 1
            if cb.num_messages == 0 or log_time < cb.message_start_time:
                cb.message_start_time = log_time
            if log_time > cb.message_end_time:
                cb.message_end_time = log_time
            buf = rec._buffer  # a new one after every chunk (RecordBuilder.end)
            index = indices.get(cid)
            if index is None:
                index = indices[cid] = _MessageIndex(channel_id=cid, records=[])
            index.records.append((log_time, buf.tell()))
            cb.num_messages += 1
            buf.write(head(op, 22 + len(data), cid, seq, log_time, publish_time))
            buf.write(data)
            if buf.tell() > size:
                finalize()
            log.written += 1
            if log._open_since is None:
                log._open_since = clock()
            elif clock() - log._open_since >= flush_after:  # McapLog.tick
                log.flush()


class McapLog:
    """An MCAP writer: channels registered on first use, one message type per topic, chunks
    closed by size or age.

    Parameters
    ----------
    path : path-like
        The file to write (truncated).
    chunk_size : int
        Chunk size bound in bytes.
    flush_after : float
        Age (s, by ``clock``) of a chunk's first message at which the chunk is closed.
    clock : callable
        Monotonic clock in seconds.
    """

    def __init__(
        self,
        path: str | Path,
        chunk_size: int = CHUNK_SIZE,
        flush_after: float = FLUSH_AFTER_S,
        clock: Callable[[], float] = time.monotonic,
    ):
        if chunk_size < 1 or not flush_after > 0:
            raise ValueError(
                f"chunk_size {chunk_size!r}, flush_after {flush_after!r}: expected positive"
            )
        self.path = Path(path)
        self._f = open(self.path, "wb", buffering=0)
        self._w = Writer(
            # mcap asks for an IO; it uses write, tell and flush of it, all _WriteThrough has
            _WriteThrough(self._f),  # type: ignore[arg-type]
            chunk_size=chunk_size,
            compression=CompressionType.LZ4,
            # no attachments: the writer would otherwise point a summary offset at an empty
            # attachment-index group, which an MCAP checker (pymcap-cli doctor) reports
            index_types=IndexType.CHUNK | IndexType.MESSAGE | IndexType.METADATA,
        )
        self._w.start(profile="", library="activesense")
        self._fast = _FastMessages.of(self._w)
        self.flush_after = float(flush_after)
        self._clock = clock
        self._open_since: float | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._seq: dict[int, int] = {}
        self._finished = False
        self.written = 0
        self.flushes = 0

    # -- registration ---------------------------------------------------------------------------
    def _schema(self, name: str, encoding: str, schema: Callable[[], Any]) -> int:
        """Schema id of ``name``, registered on first use (``schema``: bytes, a dict, or a
        callable returning either, called only then)."""
        sid = self._schemas.get(name)
        if sid is None:
            doc = schema() if callable(schema) else schema
            data = doc if isinstance(doc, bytes) else json.dumps(doc).encode()
            sid = self._w.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = sid
        return sid

    def _refuse_other_type(self, topic: str, type_name: str) -> None:
        got = self._channels.get(topic)
        if got is not None and got[1] != type_name:
            raise ValueError(
                f"topic {topic!r} carries {got[1]!r}; refusing a second type {type_name!r}"
            )

    def _channel(self, topic: str, type_name: str, encoding: str, schema_id: int) -> int:
        got = self._channels.get(topic)
        if got is None:
            cid = self._w.register_channel(
                topic=topic,
                message_encoding=encoding,
                schema_id=schema_id,
                metadata={"type": type_name},
            )
            self._channels[topic] = (cid, type_name)
            return cid
        cid, registered = got
        if registered != type_name:
            raise ValueError(
                f"topic {topic!r} carries {registered!r}; refusing a second type {type_name!r}"
            )
        return cid

    def _add(self, cid: int, log_time: int, data: bytes, publish_time: int) -> None:
        self._add_many(((cid, log_time, data, publish_time),))

    def _add_many(self, items: Iterable[tuple[int, int, bytes, int]]) -> None:
        """Write each ``(channel id, log time, data, publish time)`` of ``items`` in order:
        the next sequence number of its channel, then a chunk closed when its first message is
        ``flush_after`` old (:meth:`tick` after each message)."""
        if self._finished:
            raise ValueError(f"{self.path}: write after finish()")
        if self._fast is not None:
            self._fast.add_many(self, items)
            return
        for cid, log_time, data, publish_time in items:
            seq = self._seq.get(cid, 0)
            self._seq[cid] = seq + 1
            self._w.add_message(
                channel_id=cid, log_time=log_time, data=data, publish_time=publish_time,
                sequence=seq,
            )  # fmt: skip
            self.written += 1
            if self._open_since is None:
                self._open_since = self._clock()
            else:
                self.tick()

    # -- public ---------------------------------------------------------------------------------
    def write_wire(self, topic: str, env: m.Envelope, payload: bytes, log_time: int) -> None:
        """Record a wire message verbatim on its key (``env``: its validated envelope; the body
        may be left undecoded)."""
        got = self._channels.get(topic)
        cid = got[0] if got is not None and got[1] == env.type else self._wire_channel(topic, env)
        self._add(cid, log_time, payload, env.stamp)

    def write_wires(
        self,
        rows: Iterable[tuple[str, m.Envelope, bytes, int]],
        on_error: Callable[[tuple[str, m.Envelope, bytes, int], ValueError], None],
    ) -> list[tuple[str, m.Envelope, bytes, int]]:
        """:meth:`write_wire` of every ``(topic, env, payload, log_time)`` of ``rows``, in
        order, the same file (one loop, not a few calls a message); a row refused (a second
        type on its topic, a write after :meth:`finish`) goes to ``on_error`` with its error
        and the others are written. Returns the rows written."""
        written: list[tuple[str, m.Envelope, bytes, int]] = []
        if self._finished:
            for row in rows:
                on_error(row, ValueError(f"{self.path}: write after finish()"))
            return written
        self._add_many(self._channel_rows(rows, on_error, written))
        return written

    def _channel_rows(
        self,
        rows: Iterable[tuple[str, m.Envelope, bytes, int]],
        on_error: Callable[[tuple[str, m.Envelope, bytes, int], ValueError], None],
        written: list[tuple[str, m.Envelope, bytes, int]],
    ) -> Iterator[tuple[int, int, bytes, int]]:
        """``(channel id, log time, payload, stamp)`` of each row that has its channel (made
        on the first message of a topic, as :meth:`write_wire` makes it), in order; the rows
        kept go to ``written``, the others to ``on_error``."""
        channels, keep = self._channels, written.append
        for row in rows:
            topic, env, payload, log_time = row
            got = channels.get(topic)
            if got is not None and got[1] == env.type:
                cid = got[0]
            else:
                try:
                    cid = self._wire_channel(topic, env)
                except ValueError as exc:
                    on_error(row, exc)
                    continue
            keep(row)
            yield cid, log_time, payload, env.stamp

    def _wire_channel(self, topic: str, env: m.Envelope) -> int:
        """The channel of ``topic`` for ``env``'s type, registered (with its schema) on first
        use; ValueError when the topic carries another type."""
        cls = m.MESSAGE_TYPES[env.type]
        self._refuse_other_type(topic, cls.TYPE)
        sid = self._schema(f"activesense.{cls.TYPE}", "jsonschema", lambda: m.json_schema(cls))
        return self._channel(topic, cls.TYPE, "msgpack", sid)

    def write_json(self, topic: str, schema_name: str, data: str | bytes, log_time: int) -> None:
        """Record a JSON message (``data``: a dict, or its JSON text as str or bytes) of one of
        the :func:`json_schema` schemas."""
        self._refuse_other_type(topic, schema_name)
        sid = self._schema(schema_name, "jsonschema", lambda: schema_bytes(schema_name))
        cid = self._channel(topic, schema_name, "json", sid)
        if isinstance(data, dict):
            data = json.dumps(data, separators=(",", ":"))
        if isinstance(data, str):
            data = data.encode()
        self._add(cid, log_time, data, log_time)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write an MCAP metadata record (outside the chunks, at once)."""
        if self._finished:
            raise ValueError(f"{self.path}: write after finish()")
        self._w.add_metadata(name, data)

    def tick(self, now: float | None = None) -> None:
        """Close the open chunk if its first message is ``flush_after`` old."""
        if self._open_since is None or self._finished:
            return
        if (self._clock() if now is None else now) - self._open_since >= self.flush_after:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and write it out now."""
        if self._finished:
            return
        self._w.flush()
        self._open_since = None
        self.flushes += 1

    def finish(self) -> None:
        """Write the summary and close; safe to call twice."""
        if self._finished:
            return
        self._finished = True
        try:
            self._w.finish()
        finally:
            self._f.close()

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()


# --------------------------------------------------------------------------------------------
# Schemas of the visualization channels
# --------------------------------------------------------------------------------------------

SCHEMA_DIR = Path(__file__).with_name("foxglove_schemas")
FOXGLOVE_TYPES = ("foxglove.SceneUpdate", "foxglove.PosesInFrame")


def _plot_schema(name: str, description: str, fields: dict, pattern: str | None) -> dict:
    doc = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": name,
        "description": description,
        "type": "object",
        "properties": {
            "step": {"type": "integer", "minimum": 0, "description": "session step k"},
            **{k: {"type": "number", "description": v} for k, v in fields.items()},
        },
        "additionalProperties": False,
        "required": ["step"],
    }
    if pattern:
        doc["patternProperties"] = {r"^robot_[0-9]+$": {"type": "number", "description": pattern}}
    return doc


PLOT_SCHEMAS = {
    "activesense.plot.trace": _plot_schema(
        "activesense.plot.trace",
        "Trace of the position covariance at step k (m^2): target posterior, each robot's CL "
        "posterior (robot_<id>) and their mean",
        {"target": "target position covariance trace, m^2", "robots_mean": "mean over robots"},
        "robot position covariance trace, m^2",
    ),
    "activesense.plot.error": _plot_schema(
        "activesense.plot.error",
        "Position error of the estimates at step k against the ground truth (m)",
        {"target": "target position error, m", "robots_rms": "RMS over robots, m"},
        "robot position error, m",
    ),
    "activesense.plot.latency": _plot_schema(
        "activesense.plot.latency",
        "Step latency from the envelope stamps: the sim's truth of step k sent to the last "
        "motion command of step k sent (ms)",
        {"latency_ms": "latency, ms", "commands": "commands received for the step"},
        None,
    ),
}
PLOT_SCHEMAS["activesense.plot.latency"]["properties"]["commands"]["type"] = "integer"


def json_schema(name: str) -> dict:
    """The JSON schema of a visualization channel type (Foxglove's, or a plot schema)."""
    return json.loads(schema_bytes(name))


@functools.cache
def schema_bytes(name: str) -> bytes:
    """The schema document of ``name`` as embedded in the MCAP and sent to live clients."""
    if name in FOXGLOVE_TYPES:
        return (SCHEMA_DIR / f"{name.split('.', 1)[1]}.json").read_bytes()
    if name in PLOT_SCHEMAS:
        return json.dumps(PLOT_SCHEMAS[name]).encode()
    raise ValueError(f"schema {name!r}: expected one of {FOXGLOVE_TYPES + tuple(PLOT_SCHEMAS)}")


VIZ_TOPICS = {
    "/viz/truth": "foxglove.SceneUpdate",
    "/viz/robots": "foxglove.SceneUpdate",
    "/viz/target": "foxglove.SceneUpdate",
    "/viz/plan": "foxglove.SceneUpdate",
    "/plot/trace": "activesense.plot.trace",
    "/plot/error": "activesense.plot.error",
    "/plot/latency": "activesense.plot.latency",
}
TRAJECTORY_PREFIX = "/viz/trajectory/"


# --------------------------------------------------------------------------------------------
# Scene building, as JSON text: the scenes are made of a few templates filled with numbers
# (json.dumps of nested dicts cost the recorder 2-3x more CPU per message in all)
# --------------------------------------------------------------------------------------------


def _num(v: float) -> str:
    """A JSON number (inputs are validated finite)."""
    return repr(float(v))


def _time_json(ns: int) -> str:
    return f'{{"sec":{int(ns // 1_000_000_000)},"nsec":{int(ns % 1_000_000_000)}}}'


def _pose_json(x: float, y: float, theta: float = 0.0) -> str:
    """foxglove.Pose of a planar pose: position (x, y, 0), rotation theta about z."""
    return (
        f'{{"position":{{"x":{_num(x)},"y":{_num(y)},"z":0.0}},"orientation":'
        f'{{"x":0.0,"y":0.0,"z":{_num(math.sin(theta / 2))},"w":{_num(math.cos(theta / 2))}}}}}'
    )


def _color(r: float, g: float, b: float, a: float = 1.0) -> str:
    return f'{{"r":{_num(r)},"g":{_num(g)},"b":{_num(b)},"a":{_num(a)}}}'


_IDENTITY = _pose_json(0.0, 0.0)


def ellipse_points(
    mean: Sequence[float] | np.ndarray, cov: ArrayLike, nsigma: float = 3.0, n: int = 36
) -> list[dict[str, float]]:
    """Points (foxglove.Point3 dicts) of the ``nsigma`` ellipse of a 2-D Gaussian, a closed
    loop: the points p with (p - mean)^T cov^-1 (p - mean) = nsigma^2."""
    xs, ys = ellipse_xy(mean, np.asarray(cov, dtype=float)[:2, :2], nsigma, n)
    return [{"x": float(x), "y": float(y), "z": 0.0} for x, y in zip(xs, ys, strict=True)]


def _points_json(xs: np.ndarray, ys: np.ndarray) -> str:
    return ",".join(
        f'{{"x":{x!r},"y":{y!r},"z":0.0}}' for x, y in zip(xs.tolist(), ys.tolist(), strict=True)
    )


def _entity(
    ident: str,
    ns: int,
    arrows: Iterable[str] = (),
    spheres: Iterable[str] = (),
    lines: Iterable[str] = (),
    texts: Iterable[str] = (),
) -> str:
    """A foxglove.SceneEntity in the world frame, kept until replaced (lifetime 0)."""
    return (
        f'{{"timestamp":{_time_json(ns)},"frame_id":"{WORLD}","id":{json.dumps(ident)},'
        f'"lifetime":{{"sec":0,"nsec":0}},"frame_locked":false,"metadata":[],'
        f'"arrows":[{",".join(arrows)}],"cubes":[],"spheres":[{",".join(spheres)}],'
        f'"cylinders":[],"lines":[{",".join(lines)}],"triangles":[],'
        f'"texts":[{",".join(texts)}],"models":[]}}'
    )


def _arrow(x: float, y: float, th: float, color: str) -> str:
    return (
        f'{{"pose":{_pose_json(x, y, th)},"shaft_length":0.5,"shaft_diameter":0.12,'
        f'"head_length":0.25,"head_diameter":0.3,"color":{color}}}'
    )


def _sphere(x: float, y: float, size: float, color: str) -> str:
    s = _num(size)
    return f'{{"pose":{_pose_json(x, y)},"size":{{"x":{s},"y":{s},"z":{s}}},"color":{color}}}'


def _line(points_json: str, color: str, kind: int, thickness: float = 0.04) -> str:
    """kind: 0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST."""
    return (
        f'{{"type":{int(kind)},"pose":{_IDENTITY},"thickness":{_num(thickness)},'
        f'"scale_invariant":false,"points":[{points_json}],"color":{color},'
        f'"colors":[],"indices":[]}}'
    )


def _label(x: float, y: float, s: str, color: str) -> str:
    return (
        f'{{"pose":{_pose_json(x, float(y) + 0.6)},"billboard":true,"font_size":0.4,'
        f'"scale_invariant":false,"color":{color},"text":{json.dumps(s)}}}'
    )


def _scene(*entities: str) -> str:
    """A foxglove.SceneUpdate replacing ``entities`` (by id, per topic)."""
    return f'{{"deletions":[],"entities":[{",".join(entities)}]}}'


TRUTH_COLOR = _color(0.2, 0.8, 0.2)
EST_COLOR = _color(0.2, 0.4, 1.0)
TARGET_COLOR = _color(1.0, 0.3, 0.2)
PLAN_COLOR = _color(1.0, 0.6, 0.0)


#: emit(topic, schema name, JSON text, log time ns)
Emit = Callable[[str, str, str, int], None]


class Visualizer:
    """Turns decoded wire messages into the visualization channels, as they arrive.

    Scenes are emitted per message; the plot channels once per step k, when the sim's truth of
    step k + 2 arrives, or at :meth:`close`. (The truth of k + 1 is sent once every command of
    step k reached the sim, but the recorder may get a command after it, over another link: a
    step of slack.) Errors need the truth of the step, traces and latency do not. A message of
    a step whose plots were emitted is still drawn, and counted in ``late``.
    """

    #: poses kept per trajectory (bounded, so a long session does not grow quadratically)
    window = 250
    #: a trajectory message every this many updates (each carries the whole window)
    every = 5

    def __init__(self, emit: Emit):
        self.emit = emit
        self._tracks: dict[str, deque] = {}
        self._count: dict[str, int] = {}
        self._steps: dict[int, dict] = {}  # step -> plot fields gathered so far
        self._truth: dict[int, m.Truth] = {}
        self._est: dict[int, tuple[float, float]] = {}  # robot id -> latest estimated position
        self._closed = -1  # plots emitted for every step up to this one
        self._last_ns = 0
        self.late = 0

    def _trajectory(self, name: str, ns: int, x: float, y: float, th: float = 0.0) -> None:
        poses = self._tracks.get(name)
        if poses is None:
            poses = self._tracks[name] = deque(maxlen=self.window)
        poses.append(_pose_json(x, y, th))
        self._count[name] = n = self._count.get(name, 0) + 1
        if self.every > 1 and n % self.every != 1:
            return
        self.emit(
            TRAJECTORY_PREFIX + name,
            "foxglove.PosesInFrame",
            f'{{"timestamp":{_time_json(ns)},"frame_id":"{WORLD}","poses":[{",".join(poses)}]}}',
            ns,
        )

    def _step(self, k: int) -> dict | None:
        if k <= self._closed:
            self.late += 1
            return None
        rec = self._steps.get(k)
        if rec is None:
            rec = self._steps[k] = {"trace": {}, "est": {}}
        return rec

    def feed(self, env: m.Envelope, log_time: int) -> None:
        """Draw one decoded message (types other than those drawn are ignored)."""
        msg, ns, k = env.msg, log_time, env.step
        self._last_ns = max(self._last_ns, ns)
        if isinstance(msg, m.Truth):
            self._close_before(k - 1, ns)
            self._truth[k] = msg
            rec = self._step(k)
            if rec is not None:
                rec["t0"] = env.stamp
            ents = []
            for i, p in zip(msg.ids, msg.poses, strict=True):
                # p: a pose row, 3 values (the schema's shape), which the checker cannot count
                arrow = _arrow(*p, TRUTH_COLOR)  # type: ignore[call-arg]
                ents.append(_entity(f"truth/robot_{int(i)}", ns, arrows=[arrow]))
                self._trajectory(f"truth_robot_{int(i)}", ns, *p)
            if msg.target.size:
                t = msg.target
                ents.append(
                    _entity("truth/target", ns, spheres=[_sphere(t[0], t[1], 0.4, TRUTH_COLOR)])
                )
                self._trajectory("truth_target", ns, t[0], t[1])
            self.emit("/viz/truth", "foxglove.SceneUpdate", _scene(*ents), ns)
        elif isinstance(msg, m.Posterior):
            rec = self._step(k)
            ents = []
            for j, i in enumerate(msg.ids):
                i = int(i)
                p = msg.x[j]
                cov = msg.P[3 * j : 3 * j + 2, 3 * j : 3 * j + 2]
                ents.append(
                    _entity(
                        f"estimate/robot_{i}",
                        ns,
                        arrows=[_arrow(*p, EST_COLOR)],  # type: ignore[call-arg]  # 3 values
                        lines=[_line(_points_json(*ellipse_xy(p, cov)), EST_COLOR, 1)],
                        texts=[_label(p[0], p[1], f"robot {i}", EST_COLOR)],
                    )
                )
                self._trajectory(f"robot_{i}", ns, *p)
                self._est[i] = (float(p[0]), float(p[1]))
                if rec is not None:
                    rec["trace"][f"robot_{i}"] = float(cov[0, 0] + cov[1, 1])
                    rec["est"][i] = (float(p[0]), float(p[1]))
            self.emit("/viz/robots", "foxglove.SceneUpdate", _scene(*ents), ns)
        elif isinstance(msg, m.TargetBelief):
            x, P = msg.x_post, msg.P_post
            ent = _entity(
                "estimate/target",
                ns,
                spheres=[_sphere(x[0], x[1], 0.4, TARGET_COLOR)],
                lines=[_line(_points_json(*ellipse_xy(x, P)), TARGET_COLOR, 1)],
                texts=[_label(x[0], x[1], "target", TARGET_COLOR)],
            )
            self.emit("/viz/target", "foxglove.SceneUpdate", _scene(ent), ns)
            self._trajectory("target", ns, x[0], x[1])
            rec = self._step(k)
            if rec is not None:
                rec["trace"]["target"] = float(P[0, 0] + P[1, 1])
                rec["target_est"] = (float(x[0]), float(x[1]))
        elif isinstance(msg, m.Command):
            i = int(env.sender.rsplit("/", 1)[1])
            px, py = float(msg.position[0]), float(msg.position[1])
            lines = []
            if i in self._est:
                ex, ey = self._est[i]
                pts = _points_json(np.array([ex, px]), np.array([ey, py]))
                lines.append(_line(pts, PLAN_COLOR, 0, thickness=0.03))
            ent = _entity(
                f"plan/robot_{i}", ns, spheres=[_sphere(px, py, 0.25, PLAN_COLOR)], lines=lines
            )
            self.emit("/viz/plan", "foxglove.SceneUpdate", _scene(ent), ns)
            rec = self._step(k)
            if rec is not None:
                rec["t1"] = max(rec.get("t1", env.stamp), env.stamp)
                rec["commands"] = rec.get("commands", 0) + 1

    def _close_before(self, k: float, ns: int) -> None:
        """Emit the plots of every open step before ``k``."""
        for s in sorted(s for s in self._steps if s < k):
            self._emit_plots(s, self._steps.pop(s), ns)
            self._closed = max(self._closed, s)
        for s in [s for s in self._truth if s < k]:
            del self._truth[s]

    def _emit_plots(self, k: int, rec: dict, ns: int) -> None:
        # errors against the truth of the step, here: the sim's truth of step k and the
        # estimates of step k travel different links and may arrive in either order
        tr, err = rec["trace"], {}
        truth = self._truth.get(k)
        if truth is not None:
            true_xy = {int(i): p for i, p in zip(truth.ids, truth.poses, strict=True)}
            for i, (x, y) in sorted(rec["est"].items()):
                if i in true_xy:
                    err[f"robot_{i}"] = position_error((x, y), true_xy[i])
            if "target_est" in rec and truth.target.size:
                x, y = rec["target_est"]
                err["target"] = position_error((x, y), truth.target)
        robots = [v for n, v in tr.items() if n.startswith("robot_")]
        if robots:
            tr["robots_mean"] = float(np.mean(robots))
        robots = [v for n, v in err.items() if n.startswith("robot_")]
        if robots:
            err["robots_rms"] = rmse(robots)
        for topic, fields in (("/plot/trace", tr), ("/plot/error", err)):
            if fields:
                self.emit(topic, VIZ_TOPICS[topic], json.dumps({"step": k, **fields}), ns)
        if "t0" in rec and "t1" in rec:
            obj = {
                "step": k,
                "latency_ms": (rec["t1"] - rec["t0"]) / 1e6,
                "commands": rec["commands"],
            }
            self.emit("/plot/latency", VIZ_TOPICS["/plot/latency"], json.dumps(obj), ns)

    def close(self) -> None:
        """Emit the plots of the steps still open."""
        self._close_before(math.inf, self._last_ns)


class SessionLog:
    """The recorder's writer: wire messages verbatim, plus their visualization, written as
    they arrive (to the MCAP and, given ``live``, to a live view).

    Parameters
    ----------
    path : path-like
        The session.mcap to write.
    chunk_size, flush_after : int, float
        Chunk policy of :class:`McapLog`.
    scenario_json : str, optional
        The resolved scenario's JSON text, stored as the metadata record
        ``activesense.scenario`` (key ``json``) at once.
    live : object, optional
        A sink with ``log(topic, schema_name, data: bytes, log_time)`` and ``close()``
        (:class:`activesense.runtime.live.LiveView`) that gets every visualization message.
    defer_viz : bool, optional
        Draw the visualization when the file is finished rather than as messages arrive
        (default: when there is no ``live`` view). The messages it is drawn from are spooled
        to a file beside ``path`` as they come (one buffered append, no decoding), and read
        back by :meth:`finish`: during a session the recorder then only validates envelopes
        and writes wire messages, the Foxglove conversion costs the session's steps nothing,
        and memory stays flat. A recorder killed before :meth:`finish` leaves every wire
        message of its closed chunks but no visualization (``activesense report`` draws from
        the wire messages anyway).
    earlier : sequence of path-like, optional
        Earlier segments of the session whose visualization was never drawn (a killed
        recorder's, which left its spool behind): with ``defer_viz``, :meth:`finish` draws
        them first, from the wire messages a streaming reader gets from them (their closed
        chunks; their spools, partly still in a killed process's buffer, are not read), into
        this file, then removes their spools. So the last segment holds the visualization of
        every step recorded. Ignored with a live view (drawn as they came, the killed
        segments hold theirs up to their last closed chunk).
    """

    #: message types the visualization is made of (only these need their bodies decoded)
    VIZ_TYPES = frozenset(("truth", "posterior", "target_belief", "command"))

    def __init__(
        self,
        path: str | Path,
        chunk_size: int = CHUNK_SIZE,
        flush_after: float = FLUSH_AFTER_S,
        scenario_json: str | None = None,
        live: LiveView | None = None,
        defer_viz: bool | None = None,
        earlier: Iterable[str | Path] = (),
    ):
        self.mcap = McapLog(path, chunk_size, flush_after)
        self.earlier = [Path(p) for p in earlier]
        self.live = live
        self.live_error: str | None = None
        self.viz = Visualizer(self._emit)
        self._finished = False
        self._spool: IO[bytes] | None = None
        if defer_viz if defer_viz is not None else live is None:
            self._spool_path = Path(path).with_name(Path(path).name + VIZ_SPOOL_SUFFIX)
            self._spool = open(self._spool_path, "w+b", buffering=SPOOL_BUFFER)  # noqa: SIM115
        if scenario_json is not None:
            self.add_scenario(scenario_json)

    def add_scenario(self, scenario_json: str) -> None:
        """Store the scenario JSON text as the ``activesense.scenario`` metadata record."""
        json.loads(scenario_json)  # refuse what a replay could not read back
        self.mcap.add_metadata(SCENARIO_METADATA, {SCENARIO_KEY: scenario_json})

    def _emit(self, topic: str, schema_name: str, text: str, log_time: int) -> None:
        data = text.encode()
        self.mcap.write_json(topic, schema_name, data, log_time)
        if self.live is not None:
            try:
                self.live.log(topic, schema_name, data, log_time)
            except Exception as exc:  # noqa: BLE001 - the live view never stops the recording
                self.live_error = f"{type(exc).__name__}: {exc}"
                self.live = None

    def record(self, topic: str, env: m.Envelope, payload: bytes, log_time: int) -> None:
        """Write a wire message; draw it if it is of a drawn type (its body decoded here if
        ``env`` came without; a body that fails validation raises ValueError after the message
        itself was written)."""
        self.mcap.write_wire(topic, env, payload, log_time)
        if env.type in self.VIZ_TYPES:
            if self._spool is not None:
                self._spool.write(_SPOOL_HEAD.pack(len(payload), log_time))
                self._spool.write(payload)
                return
            if env.msg is None:
                env = m.unpack(payload)
            self.viz.feed(env, log_time)

    def record_many(
        self,
        rows: Sequence[tuple[str, m.Envelope, bytes, int]],
        on_error: Callable[[tuple[str, m.Envelope, bytes, int], ValueError], None],
    ) -> list[tuple[str, m.Envelope, bytes, int]]:
        """:meth:`record` of every ``(topic, env, payload, log_time)`` of ``rows`` (the
        recorder's batch), the same files; a row refused goes to ``on_error`` with its error.
        Returns the rows recorded. With the visualization deferred (its spool), the wire
        messages are written in one loop (:meth:`McapLog.write_wires`), then the drawn ones
        spooled; with a live view, message by message (each one's drawing follows it)."""
        spool = self._spool
        if spool is None:
            done = []
            for row in rows:
                try:
                    self.record(*row)
                except ValueError as exc:
                    on_error(row, exc)
                else:
                    done.append(row)
            return done
        done = self.mcap.write_wires(rows, on_error)
        viz, head = self.VIZ_TYPES, _SPOOL_HEAD.pack
        for _, env, payload, log_time in done:
            if env.type in viz:
                spool.write(head(len(payload), log_time))
                spool.write(payload)
        return done

    def _feed(self, payload: bytes, log_time: int) -> None:
        """Draw one recorded wire message (its envelope was checked when it came; a body that
        does not decode is not drawable and is left out)."""
        try:
            env = m.unpack(payload)
        except m.MessageError:
            return
        self.viz.feed(env, log_time)

    def _draw_earlier(self) -> None:
        """Feed the drawn wire messages of the earlier segments to the visualization, in log
        time order."""
        from activesense.runtime.sessionfile import Segment, iter_segment

        for path in self.earlier:
            for _, channel, msg in iter_segment(Segment(path)):
                if channel.metadata.get("type") not in self.VIZ_TYPES:
                    continue
                self._feed(msg.data, msg.log_time)

    def _draw_spooled(self) -> None:
        """Feed the spooled messages to the visualization, in their order of arrival."""
        # called only with a spool open (finish: ``spooled``)
        spool, self._spool = cast("IO[bytes]", self._spool), None
        try:
            spool.flush()
            spool.seek(0)
            while True:
                head = spool.read(_SPOOL_HEAD.size)
                if len(head) < _SPOOL_HEAD.size:
                    break
                n, log_time = _SPOOL_HEAD.unpack(head)
                self._feed(spool.read(n), log_time)
        finally:
            spool.close()  # removed once the file is finished (finish()): the launcher waits
            # for a recorder while its spool is there and its file grows

    def tick(self) -> None:
        """Close the open chunk if it is old enough (call when idle)."""
        self.mcap.tick()

    def finish(self) -> None:
        """Emit the last plots, write the summary and close; safe to call twice."""
        if self._finished:
            return
        self._finished = True
        drawn_earlier = False
        spooled = self._spool is not None
        try:
            if spooled:
                if self.earlier:
                    self._draw_earlier()
                    drawn_earlier = True
                self._draw_spooled()
            self.viz.close()
        finally:
            try:
                self.mcap.finish()
            finally:
                if self.live is not None:
                    self.live.close()
                if spooled:
                    self._spool_path.unlink(missing_ok=True)
        if drawn_earlier:  # their visualization is in this finished file now
            for path in self.earlier:
                path.with_name(path.name + VIZ_SPOOL_SUFFIX).unlink(missing_ok=True)
