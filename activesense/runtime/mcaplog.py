"""session.mcap: every wire message on its key, plus Foxglove visualization channels.

Wire channels: topic = the Zenoh key, message encoding ``msgpack`` (in MCAP's well-known
registry), one JSON schema per message type (schema encoding ``jsonschema``; the schema describes
the msgpack envelope, raw array bytes marked ``contentEncoding: binary``). Visualization
channels: JSON encoding with Foxglove's ``foxglove.SceneUpdate`` (robots, target, 3-sigma
ellipses; truth and estimate) and ``foxglove.PosesInFrame`` (trajectories), since Foxglove does
not decode msgpack.

Small chunks (64 KiB): a recorder killed mid-session loses at most its open chunk and the file
stays readable by a streaming reader.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from activesense.runtime import messages as m

CHUNK_SIZE = 64 * 1024
WORLD = "world"


class McapLog:
    """An MCAP writer: channels registered on first use, one message type per topic.

    Parameters
    ----------
    path : path-like
        The file to write (truncated).
    chunk_size : int
        Chunk size in bytes.
    """

    def __init__(self, path: str | Path, chunk_size: int = CHUNK_SIZE):
        self.path = Path(path)
        self._f = open(self.path, "wb")
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="activesense")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._seq: dict[int, int] = {}
        self._finished = False
        self.written = 0

    # -- registration ---------------------------------------------------------------------------
    def _schema(self, name: str, encoding: str, schema) -> int:
        """Schema id of ``name``, registered on first use (``schema``: dict or a callable
        returning it, called only then)."""
        sid = self._schemas.get(name)
        if sid is None:
            doc = schema() if callable(schema) else schema
            sid = self._w.register_schema(
                name=name, encoding=encoding, data=json.dumps(doc).encode()
            )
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
        if self._finished:
            raise ValueError(f"{self.path}: write after finish()")
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._w.add_message(
            channel_id=cid, log_time=log_time, data=data, publish_time=publish_time, sequence=seq
        )
        self.written += 1

    # -- public ---------------------------------------------------------------------------------
    def write_wire(self, topic: str, env: m.Envelope, payload: bytes, log_time: int) -> None:
        """Record a wire message verbatim on its key (``env``: its validated envelope; the body
        may be left undecoded)."""
        cls = m.MESSAGE_TYPES[env.type]
        self._refuse_other_type(topic, cls.TYPE)
        sid = self._schema(f"activesense.{cls.TYPE}", "jsonschema", lambda: m.json_schema(cls))
        cid = self._channel(topic, cls.TYPE, "msgpack", sid)
        self._add(cid, log_time, payload, env.stamp)

    def write_json(self, topic: str, schema_name: str, obj: dict, log_time: int) -> None:
        """Record a JSON message of a Foxglove schema."""
        self._refuse_other_type(topic, schema_name)
        sid = self._schema(schema_name, "jsonschema", FOXGLOVE_SCHEMAS[schema_name])
        cid = self._channel(topic, schema_name, "json", sid)
        self._add(cid, log_time, json.dumps(obj, separators=(",", ":")).encode(), log_time)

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

    def __exit__(self, *exc) -> None:
        self.finish()


# --------------------------------------------------------------------------------------------
# Foxglove visualization
# --------------------------------------------------------------------------------------------

_VEC3 = {
    "type": "object",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
}
_QUAT = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in "xyzw"},
}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer"}},
}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_PRIMS = {
    "arrows": {
        "pose": _POSE,
        "shaft_length": {"type": "number"},
        "shaft_diameter": {"type": "number"},
        "head_length": {"type": "number"},
        "head_diameter": {"type": "number"},
        "color": _COLOR,
    },
    "spheres": {"pose": _POSE, "size": _VEC3, "color": _COLOR},
    "lines": {
        "type": {"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
        "pose": _POSE,
        "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": _VEC3},
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer"}},
    },
    "texts": {
        "pose": _POSE,
        "billboard": {"type": "boolean"},
        "font_size": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "color": _COLOR,
        "text": {"type": "string"},
    },
}
_ENTITY = {
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": _TIME,
        "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": {"type": "object"}},
        **{
            k: {"type": "array", "items": {"type": "object", "properties": v}}
            for k, v in _PRIMS.items()
        },
        **{
            k: {"type": "array", "items": {"type": "object"}}
            for k in ("cubes", "cylinders", "triangles", "models")
        },
    },
    "required": ["timestamp", "frame_id", "id"],
}
FOXGLOVE_SCHEMAS = {
    "foxglove.SceneUpdate": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "foxglove.SceneUpdate",
        "description": "An update to the entities displayed in a 3D scene",
        "type": "object",
        "properties": {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {"type": "array", "items": _ENTITY},
        },
        "required": ["deletions", "entities"],
    },
    "foxglove.PosesInFrame": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "foxglove.PosesInFrame",
        "description": "An array of timestamped poses for an object or reference frame in 3D space",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "poses": {"type": "array", "items": _POSE},
        },
        "required": ["timestamp", "frame_id", "poses"],
    },
}

VIZ_TOPICS = {
    "/viz/truth": "foxglove.SceneUpdate",
    "/viz/estimate": "foxglove.SceneUpdate",
}


def _t(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def _pose(x: float, y: float, theta: float = 0.0) -> dict:
    return {
        "position": {"x": float(x), "y": float(y), "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)},
    }


def _color(r, g, b, a=1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def ellipse_points(mean, cov, nsigma: float = 3.0, n: int = 36) -> list[dict]:
    """Points of the ``nsigma`` ellipse of a 2-D Gaussian (closed loop)."""
    c = np.asarray(cov, dtype=float)[:2, :2]
    w, V = np.linalg.eigh(0.5 * (c + c.T))
    w = np.sqrt(np.clip(w, 0.0, None))
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    pts = (V @ (nsigma * w[:, None] * np.vstack([np.cos(a), np.sin(a)]))).T + np.asarray(mean)[:2]
    return [{"x": float(p[0]), "y": float(p[1]), "z": 0.0} for p in pts]


def _entity(ident: str, ns: int, **prims) -> dict:
    e = {
        "timestamp": _t(ns),
        "frame_id": WORLD,
        "id": ident,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    }
    e.update(prims)
    return e


def _arrow(x, y, th, color) -> dict:
    return {
        "pose": _pose(x, y, th),
        "shaft_length": 0.5,
        "shaft_diameter": 0.12,
        "head_length": 0.25,
        "head_diameter": 0.3,
        "color": color,
    }


def _sphere(x, y, size, color) -> dict:
    return {"pose": _pose(x, y), "size": {"x": size, "y": size, "z": size}, "color": color}


def _loop(points, color, thickness=0.04) -> dict:
    return {
        "type": 1,
        "pose": _pose(0, 0),
        "thickness": thickness,
        "scale_invariant": False,
        "points": points,
        "color": color,
        "colors": [],
        "indices": [],
    }


def _label(x, y, s, color) -> dict:
    return {
        "pose": _pose(x, y + 0.6),
        "billboard": True,
        "font_size": 0.4,
        "scale_invariant": False,
        "color": color,
        "text": s,
    }


TRUTH_COLOR = _color(0.2, 0.8, 0.2)
EST_COLOR = _color(0.2, 0.4, 1.0)
TARGET_COLOR = _color(1.0, 0.3, 0.2)


class Visualizer:
    """Turns wire messages into Foxglove scene updates and trajectories, written to a log."""

    #: poses kept per trajectory (bounded, so a long session does not grow quadratically)
    window = 250
    #: a trajectory message every this many updates (each carries the whole window)
    every = 5

    def __init__(self, log: McapLog):
        self.log = log
        self._tracks: dict[str, list[dict]] = {}
        self._count: dict[str, int] = {}

    def _trajectory(self, name: str, ns: int, x, y, th=0.0) -> None:
        poses = self._tracks.setdefault(name, [])
        poses.append(_pose(x, y, th))
        del poses[: -self.window]
        self._count[name] = n = self._count.get(name, 0) + 1
        if n % self.every != 1 and self.every > 1:
            return
        self.log.write_json(
            f"/viz/trajectory/{name}",
            "foxglove.PosesInFrame",
            {"timestamp": _t(ns), "frame_id": WORLD, "poses": poses},
            ns,
        )

    def feed(self, env: m.Envelope, log_time: int) -> None:
        msg = env.msg
        ns = log_time
        if isinstance(msg, m.Truth):
            ents = []
            for i, p in zip(msg.ids, msg.poses, strict=True):
                ents.append(_entity(f"truth/robot_{i}", ns, arrows=[_arrow(*p, TRUTH_COLOR)]))
                self._trajectory(f"truth_robot_{i}", ns, *p)
            if msg.target.size:
                t = msg.target
                ents.append(
                    _entity("truth/target", ns, spheres=[_sphere(t[0], t[1], 0.4, TRUTH_COLOR)])
                )
                self._trajectory("truth_target", ns, t[0], t[1])
            self.log.write_json(
                "/viz/truth", "foxglove.SceneUpdate", {"deletions": [], "entities": ents}, ns
            )
        elif isinstance(msg, m.Posterior):
            ents = []
            for j, i in enumerate(msg.ids):
                p = msg.x[j]
                cov = msg.P[3 * j : 3 * j + 2, 3 * j : 3 * j + 2]
                ents.append(
                    _entity(
                        f"estimate/robot_{i}",
                        ns,
                        arrows=[_arrow(*p, EST_COLOR)],
                        lines=[_loop(ellipse_points(p, cov), EST_COLOR)],
                        texts=[_label(p[0], p[1], f"robot {i}", EST_COLOR)],
                    )
                )
                self._trajectory(f"robot_{i}", ns, *p)
            self.log.write_json(
                "/viz/robots", "foxglove.SceneUpdate", {"deletions": [], "entities": ents}, ns
            )
        elif isinstance(msg, m.TargetBelief):
            x = msg.x_post
            ent = _entity(
                "estimate/target",
                ns,
                spheres=[_sphere(x[0], x[1], 0.4, TARGET_COLOR)],
                lines=[_loop(ellipse_points(x, msg.P_post), TARGET_COLOR)],
                texts=[_label(x[0], x[1], "target", TARGET_COLOR)],
            )
            self.log.write_json(
                "/viz/target", "foxglove.SceneUpdate", {"deletions": [], "entities": [ent]}, ns
            )
            self._trajectory("target", ns, x[0], x[1])


class SessionLog:
    """The recorder's writer: wire messages verbatim, plus their visualization.

    With ``defer_viz`` the visualization channels are written at :meth:`finish` from the
    messages kept until then (with their original log times), so that building them costs the
    session nothing while it runs: on a small machine the recorder competes with the step's
    processes for CPU. A recorder killed before finishing then loses the (derived)
    visualization, never the wire messages of its closed chunks.
    """

    #: message types the visualization is made of (only these need decoding)
    VIZ_TYPES = ("truth", "posterior", "target_belief")

    def __init__(self, path: str | Path, chunk_size: int = CHUNK_SIZE, defer_viz: bool = False):
        self.mcap = McapLog(path, chunk_size)
        self.viz = Visualizer(self.mcap)
        self.defer_viz = defer_viz
        self._kept: list[tuple[m.Envelope, int]] = []
        self._finished = False

    def record(self, topic: str, env: m.Envelope, payload: bytes, log_time: int) -> None:
        self.mcap.write_wire(topic, env, payload, log_time)
        if env.type in self.VIZ_TYPES:
            if env.msg is None:
                env = m.unpack(payload)
            if self.defer_viz:
                self._kept.append((env, log_time))
            else:
                self.viz.feed(env, log_time)

    def finish(self) -> None:
        """Write the deferred visualization and close; safe to call twice."""
        if self._finished:
            return
        self._finished = True
        try:
            for env, t in self._kept:
                self.viz.feed(env, t)
            self._kept.clear()
        finally:
            self.mcap.finish()
