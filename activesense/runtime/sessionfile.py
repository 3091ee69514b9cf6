"""A recorded session.mcap, read back by step: what ``activesense report`` and ``replay`` use.

Works from the wire channels only (``activesense/<session>/<role>/<id>/<stream>``, msgpack),
never from the visualization channels: the ground truth (``sim/0/truth``), the fusion
center's target belief (``fusion/0/target``) and joint posterior (``fusion/0/posterior``),
every robot's command, the statistics, and the hardware streams (``hw/<id>/odometry``,
``hw/<id>/measurements``) a replay republishes.

The scenario comes from the MCAP metadata record ``activesense.scenario`` (key ``json``),
with the file ``scenario.json`` beside the recording as the fallback.
"""

from __future__ import annotations

import json
import struct
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from activesense.runtime import keys
from activesense.runtime import messages as m
from activesense.runtime import scenario as scmod

#: name of the MCAP metadata record holding the scenario, and its key
SCENARIO_METADATA = "activesense.scenario"
SCENARIO_KEY = "json"

#: the hardware streams a replay republishes, in the sim's order within a step
HW_STREAMS = ("odometry", "measurements")


@dataclass
class Recording:
    """One recorded session, indexed by step (first message of a (sender, step) kept).

    Attributes
    ----------
    path : Path
        The session.mcap.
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
        step -> [(stream key without the session, e.g. ``hw/0/odometry``, message)], in the
        recorded order; ``sim/0/truth`` included (it goes to the log).
    stamps : dict
        step -> sender stamp (ns) of the step's first hardware or truth message: the step
        times of a replay at the recorded pace.
    truncated : str
        Empty for a whole file (its footer read); else how it ends (a file cut short: a
        killed recorder, a copy cut at some byte), which then reads up to its last whole
        chunk.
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
    truncated: str = ""

    @property
    def hw_steps(self) -> int:
        """Number of leading steps 0..K-1 that have hardware messages."""
        k = 0
        while any(s.startswith("hw/") for s, _ in self.hw.get(k, ())):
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
            for rec in StreamReader(f).records:
                if isinstance(rec, Metadata) and rec.name == SCENARIO_METADATA:
                    return json.loads(rec.metadata[SCENARIO_KEY])
        except Exception:  # noqa: BLE001 - the torn end of a cut file
            pass
    return None


def scenario_dict(path: str | Path) -> dict | None:
    """The recorded scenario: the metadata record, else scenario.json beside the file."""
    path = Path(path)
    d = _metadata(path)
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
    ("hw", "odometry"),
    ("hw", "measurements"),
}


def _messages(f, end: dict | None = None):
    """(channel, message) in file order, streaming: a file cut short by a killed recorder
    yields every message of its complete chunks, then stops at the torn end. ``end`` (a
    dict) gets ``footer`` True once the file's footer is read, or ``torn``: the reader's
    error where the file stops."""
    channels: dict[int, Channel] = {}
    records = StreamReader(f).records
    while True:
        try:
            rec = next(records)
        except StopIteration:
            return
        except (McapError, ValueError, struct.error, zstandard.ZstdError) as exc:
            if end is not None and not end.get("footer"):  # the torn end (EndOfFile too)
                end["torn"] = f"{type(exc).__name__} {exc}".strip()
            return
        if isinstance(rec, Footer) and end is not None:
            end["footer"] = True
        if isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message) and rec.channel_id in channels:
            yield channels[rec.channel_id], rec


def read(path: str | Path, hardware: bool = True, progress=None) -> Recording:
    """Read a session.mcap's wire channels by step.

    Parameters
    ----------
    path : path-like
        The session.mcap (a file cut short by a killed recorder reads up to its last chunk).
    hardware : bool
        Also keep the hardware streams (what a replay needs; a report does not).
    progress : callable or None
        Called as ``progress(bytes_read, total_bytes)`` now and then.
    """
    path = Path(path)
    rec = Recording(path=path, scenario=scenario_dict(path))
    total = path.stat().st_size
    end: dict = {}
    with open(path, "rb") as f:
        for n, (channel, msg) in enumerate(_messages(f, end)):
            if progress is not None and n % 200 == 0:
                progress(f.tell(), total)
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
    if not end.get("footer"):
        rec.truncated = (
            f"the file ({total} bytes) stops without the MCAP footer and summary section "
            f"({end.get('torn') or 'no more records'}): it was cut short"
        )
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
