"""A recorded session.mcap, read back by step: what ``activesense report`` and ``replay`` use.

A recording is one or more segments: ``session.mcap``, then ``session.1.mcap``,
``session.2.mcap``, ... , one per run of the recorder (a respawned recorder starts a new one,
:func:`next_segment`). They are read together (:func:`segments`, :func:`iter_session`), merged by
log time, each by a streaming reader, so that a segment cut short by a killed recorder gives
every message of its closed chunks; :class:`Segment` says how each one ended.

Works from the wire channels only (``activesense/<session>/<role>/<id>/<stream>``, msgpack),
never from the visualization channels: the ground truth (``sim/0/truth``), the fusion
center's target belief (``fusion/0/target``) and joint posterior (``fusion/0/posterior``),
every robot's command, the statistics, and the hardware stream (``hw/<id>/sensing``) a replay
republishes.

The scenario comes from the MCAP metadata record ``activesense.scenario`` (key ``json``),
with the file ``scenario.json`` beside the recording as the fallback.
"""

from __future__ import annotations

import heapq
import json
import re
import struct
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from activesense.runtime import keys
from activesense.runtime import messages as m
from activesense.runtime import scenario as scmod

#: name of the MCAP metadata record holding the scenario, and its key
SCENARIO_METADATA = "activesense.scenario"
SCENARIO_KEY = "json"

#: the hardware streams a replay republishes, in the sim's order within a step
HW_STREAMS = ("sensing",)
#: the hardware streams of recordings made before a robot's odometry and measurements of a
#: step went in one ``sensing`` message: read as none (such a recording does not replay)
OLD_HW_STREAMS = ("odometry", "measurements")
#: the first segment of a session's recording, in its folder
MCAP_NAME = "session.mcap"


# --------------------------------------------------------------------------------------------
# Segments
# --------------------------------------------------------------------------------------------


def first_segment(path: str | Path) -> Path:
    """The first segment of a recording given as its file or its folder (``DIR/session.mcap``)."""
    path = Path(path)
    return path / MCAP_NAME if path.is_dir() else path


def segment_path(first: str | Path, index: int) -> Path:
    """Segment ``index`` of the recording whose first segment is ``first``: ``first`` itself
    for 0, else ``STEM.<index>.mcap`` beside it (``session.mcap`` -> ``session.2.mcap``)."""
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise ValueError(f"segment index {index!r}: expected an int >= 0")
    first = Path(first)
    return first if index == 0 else first.with_name(f"{first.stem}.{index}{first.suffix}")


def _indexed(first: Path) -> dict[int, Path]:
    pat = re.compile(rf"{re.escape(first.stem)}\.([1-9][0-9]*){re.escape(first.suffix)}")
    found = {0: first} if first.is_file() else {}
    if first.parent.is_dir():
        for p in first.parent.iterdir():
            hit = pat.fullmatch(p.name)
            if hit and p.is_file():
                found[int(hit.group(1))] = p
    return found


def segments(path: str | Path) -> list[Path]:
    """The segments that exist of the recording given as its first segment or its folder, in
    the order the recorder wrote them (by index; ``STEM.<n>.mcap``, n = 1, 2, ... with no
    leading zero; a later segment given as ``path`` is read alone)."""
    found = _indexed(first_segment(path))
    return [found[i] for i in sorted(found)]


def next_segment(first: str | Path) -> Path:
    """Where a respawned recorder writes: the segment after the last one that exists (the
    first segment itself when none does). Never an existing file."""
    found = _indexed(Path(first))
    return segment_path(first, max(found) + 1 if found else 0)


@dataclass
class Segment:
    """One segment as read: how many messages it gave and how it ended.

    Attributes
    ----------
    path : Path
        The file.
    messages : int
        Messages read (wire and visualization).
    finished : bool
        Its footer was read: the recorder finished it (summary and indexes written). False for
        a segment cut short (a killed recorder), read up to its last complete chunk.
    first_ns, last_ns : int or None
        Smallest and largest log time of its wire messages (as they arrived; the visualization
        a finished segment holds may be drawn from earlier segments, at their times).
    end : str
        How a segment that is not finished ended (the reader's error), "" otherwise.
    """

    path: Path
    messages: int = 0
    finished: bool = False
    first_ns: int | None = None
    last_ns: int | None = None
    end: str = ""
    pos: int = 0  # bytes read so far (progress)

    def as_dict(self) -> dict:
        return {
            "file": self.path.name,
            "messages": self.messages,
            "finished": self.finished,
            "wire_log_time_ns": None if self.first_ns is None else [self.first_ns, self.last_ns],
        }


#: what a streaming reader raises at the torn end of a segment cut short (EndOfFile is an
#: McapError; a torn record header is a struct.error; lz4 and zstd raise their own)
_TORN = (McapError, ValueError, struct.error, RuntimeError, zstandard.ZstdError)


def iter_segment(seg: Segment) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """(schema, channel, message) of one segment in file order, streaming; fills ``seg``."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    footer = False
    with open(seg.path, "rb") as f:
        records = StreamReader(f).records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                seg.finished = footer
                break
            except _TORN as exc:
                seg.end = f"{type(exc).__name__}: {exc}"
                break
            if isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                seg.messages += 1
                if ch.message_encoding == "msgpack":
                    t = rec.log_time
                    seg.first_ns = t if seg.first_ns is None else min(seg.first_ns, t)
                    seg.last_ns = t if seg.last_ns is None else max(seg.last_ns, t)
                if seg.messages % 200 == 0:
                    seg.pos = f.tell()
                yield schemas.get(ch.schema_id), ch, rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Footer):
                footer = True
        seg.pos = f.tell()


def iter_session(
    path: str | Path,
) -> tuple[list[Segment], Iterator[tuple[Schema | None, Channel, Message]]]:
    """The segments of a recording (its first segment or its folder) and an iterator of
    (schema, channel, message) over all of them, merged by log time (each segment's own
    order kept; the segments are filled in as it runs)."""
    segs = [Segment(p) for p in segments(path)]
    its = [iter_segment(s) for s in segs]
    if len(its) == 1:
        return segs, its[0]
    return segs, heapq.merge(*its, key=lambda item: item[2].log_time)


@dataclass
class Recording:
    """One recorded session, indexed by step (first message of a (sender, step) kept).

    Attributes
    ----------
    path : Path
        The session.mcap (the first segment).
    session : str
        Its session id.
    scenario : dict or None
        The scenario as a dict (metadata record or scenario.json); None if neither exists.
    truth : dict
        step -> :class:`~activesense.runtime.messages.Truth` (robots and target, world frame).
    posterior : dict
        step -> :class:`~activesense.runtime.messages.Posterior` (joint CL posterior).
    belief : dict
        step -> :class:`~activesense.runtime.messages.TargetBelief`.
    commands : dict
        robot id -> {step -> commanded next position, (2,) m}.
    stats : dict
        sender (``role/id``) -> :class:`~activesense.runtime.messages.Stats`.
    hw : dict
        step -> [(stream key without the session, e.g. ``hw/0/sensing``, message)], in the
        recorded order; ``sim/0/truth`` included (it goes to the log).
    stamps : dict
        step -> sender stamp (ns) of the step's first hardware or truth message: the step
        times of a replay at the recorded pace.
    segments : list of Segment
        The segments read, in the recorder's order, and how each one ended.
    old_hw : bool
        The recording has hardware messages of the protocol before ``sensing``
        (:data:`OLD_HW_STREAMS`), which are not read.
    """

    path: Path
    session: str = ""
    scenario: dict | None = None
    truth: dict = field(default_factory=dict)
    posterior: dict = field(default_factory=dict)
    belief: dict = field(default_factory=dict)
    commands: dict = field(default_factory=lambda: defaultdict(dict))
    stats: dict = field(default_factory=dict)
    hw: dict = field(default_factory=lambda: defaultdict(list))
    stamps: dict = field(default_factory=dict)
    segments: list = field(default_factory=list)
    old_hw: bool = False

    @property
    def truncated(self) -> str:
        """Empty when every segment was finished (its footer read); else how the ones cut
        short (a killed recorder, a copy cut at some byte) ended: each reads up to its last
        whole chunk."""
        cut = [s for s in self.segments if not s.finished]
        return "; ".join(f"{s.path.name}: {s.end or 'no footer'}" for s in cut)

    @property
    def hw_steps(self) -> int:
        """Number of leading steps 0..K-1 that have every hardware message: the sensing of
        every robot seen on them (a step cut by a gap in the recording ends them)."""
        want = {f"hw/{i}/{s}" for i in self.robot_ids() for s in HW_STREAMS}
        k = 0
        while want and want <= {s for s, _ in self.hw.get(k, ())}:
            k += 1
        return k

    @property
    def estimated_steps(self) -> int:
        """Number of leading steps 0..K-1 that have the fusion center's estimates (the joint
        posterior, and the target belief when there is any)."""
        est = [d for d in (self.posterior, self.belief) if d]
        k = 0
        while est and all(k in d for d in est):
            k += 1
        return k

    def robot_ids(self) -> list[int]:
        """Robot ids seen on the hardware streams."""
        ids = {int(s.split("/")[1]) for msgs in self.hw.values() for s, _ in msgs if s[:3] == "hw/"}
        return sorted(ids)


def _metadata(path: Path) -> dict | None:
    """The scenario metadata record: by the summary's index, or, in a file cut short (no
    summary), by reading the records in order."""
    with open(path, "rb") as f:
        try:
            for rec in make_reader(f).iter_metadata():
                if rec.name == SCENARIO_METADATA and SCENARIO_KEY in rec.metadata:
                    return json.loads(rec.metadata[SCENARIO_KEY])
            return None
        except Exception:  # noqa: BLE001 - no summary (a killed recorder): stream the file
            pass
        f.seek(0)
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Metadata) and record.name == SCENARIO_METADATA:
                    return json.loads(record.metadata[SCENARIO_KEY])
        except Exception:  # noqa: BLE001 - the torn end of a cut file
            pass
    return None


def scenario_dict(path: str | Path) -> dict | None:
    """The recorded scenario: the metadata record (of the first segment that has it), else
    scenario.json beside the file."""
    path = first_segment(path)
    for seg in segments(path):
        d = _metadata(seg)
        if d is not None:
            return d
    side = path.parent / "scenario.json"
    if side.is_file():
        return json.loads(side.read_text())
    return None


def load_scenario(path: str | Path) -> scmod.Scenario:
    """The validated scenario of a recording (ScenarioError if there is none or it is bad)."""
    d = scenario_dict(path)
    if d is None:
        raise scmod.ScenarioError(
            "<scenario>",
            f"{path}: no '{SCENARIO_METADATA}' metadata record and no scenario.json beside it",
        )
    return scmod.from_dict(d)


#: stream (last key chunk) and role -> the Recording attribute it fills
_WANT = {
    ("sim", "truth"),
    ("fusion", "posterior"),
    ("fusion", "target"),
    ("robot", "command"),
    ("hw", "sensing"),
}


def read(path: str | Path, hardware: bool = True, progress=None) -> Recording:
    """Read a recording's wire channels by step, over all its segments.

    Parameters
    ----------
    path : path-like
        The first segment (session.mcap) or the session folder; every segment is read (a
        segment cut short by a killed recorder up to its last complete chunk), merged by log
        time. ``Recording.segments`` says how each one ended.
    hardware : bool
        Also keep the hardware streams (what a replay needs; a report does not).
    progress : callable or None
        Called as ``progress(bytes_read, total_bytes)`` now and then.
    """
    path = first_segment(path)
    rec = Recording(path=path, scenario=scenario_dict(path))
    segs, items = iter_session(path)
    rec.segments = segs
    total = sum(s.path.stat().st_size for s in segs)
    for n, (_, channel, msg) in enumerate(items):
        if progress is not None and n % 200 == 0:
            progress(sum(s.pos for s in segs), total)
        if channel.message_encoding != "msgpack":
            continue
        try:
            sid, role, ident, stream = keys.parse(channel.topic)
        except ValueError:
            continue
        if stream == "stats":
            env = m.unpack(msg.data)
            rec.stats.setdefault(env.sender, env.msg)
            continue
        if (role, stream) not in _WANT or (role == "hw" and not hardware):
            rec.old_hw |= role == "hw" and stream in OLD_HW_STREAMS
            continue
        env = m.unpack(msg.data)
        rec.session = rec.session or sid
        k = env.step
        if role in ("hw", "sim"):
            rec.stamps[k] = min(rec.stamps.get(k, env.stamp), env.stamp)
            if hardware:
                rec.hw[k].append((f"{role}/{ident}/{stream}", env.msg))
        if stream == "truth":
            rec.truth.setdefault(k, env.msg)
        elif stream == "posterior":
            rec.posterior.setdefault(k, env.msg)
        elif stream == "target":
            rec.belief.setdefault(k, env.msg)
        elif stream == "command":
            rec.commands[int(ident)].setdefault(k, np.asarray(env.msg.position))
    if progress is not None:
        progress(total, total)
    rec.commands = dict(rec.commands)
    rec.hw = dict(rec.hw)
    return rec


def _maxdiff(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return float("inf")
    return float(np.max(np.abs(a - b))) if a.size else 0.0


#: the compared quantities: name -> (Recording attribute, field) ; commands are per robot
COMPARED = {
    "target.x_post": ("belief", "x_post"),
    "target.P_post": ("belief", "P_post"),
    "target.x_pred": ("belief", "x_pred"),
    "target.P_pred": ("belief", "P_pred"),
    "target.cs": ("belief", "cs"),
    "posterior.x": ("posterior", "x"),
    "posterior.P": ("posterior", "P"),
}


def compare(ref: Recording, new: Recording, steps=None) -> dict:
    """Per step, the max absolute difference of every estimate between two recordings.

    Returns ``{"steps": [k...], "per_step": {quantity: [diff per step]}, "max": {quantity:
    max}, "max_abs": overall max, "missing": {quantity: [steps in ref but not new]}}``, over
    the target belief (posterior and prior), the joint posterior, and each robot's command
    (``command.<id>``), at ``steps`` (default: every step of ``ref`` with an estimate). A step
    missing from ``new`` counts as an infinite difference.
    """
    if steps is None:
        steps = sorted(set(ref.posterior) | set(ref.belief))
    steps = list(steps)
    per: dict[str, list[float]] = {}
    missing: dict[str, list[int]] = {}
    for name, (attr, fld) in COMPARED.items():
        a, b = getattr(ref, attr), getattr(new, attr)
        if not a:
            continue
        per[name] = []
        for k in steps:
            if k not in a:
                per[name].append(0.0 if k not in b else float("inf"))
            elif k not in b:
                per[name].append(float("inf"))
                missing.setdefault(name, []).append(k)
            else:
                per[name].append(_maxdiff(getattr(a[k], fld), getattr(b[k], fld)))
    for i in sorted(ref.commands):
        name = f"command.{i}"
        per[name] = []
        got = new.commands.get(i, {})
        for k in steps:
            if k not in ref.commands[i]:
                per[name].append(0.0)
            elif k not in got:
                per[name].append(float("inf"))
                missing.setdefault(name, []).append(k)
            else:
                per[name].append(_maxdiff(ref.commands[i][k], got[k]))
    mx = {q: (max(v) if v else 0.0) for q, v in per.items()}
    return {
        "steps": steps,
        "per_step": per,
        "max": mx,
        "max_abs": max(mx.values()) if mx else 0.0,
        "missing": missing,
    }
