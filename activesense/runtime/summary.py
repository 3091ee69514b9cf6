"""Reads a session.mcap back: the messages by type and step, and the session summary.

Summary: target RMSE and final trace, the steps the target spent out of every robot's sensing
range (``target_out_of_range``), per-robot CL RMSE, step latency median and p99,
messages sent and rejected per process (rejected in total and by reason,
:data:`activesense.runtime.messages.REASONS`), Gauss-Seidel sweeps per step, and what the
recording lost (``recording``: its segments, those cut short, the steps it lacks; see
:func:`recording_losses`).

Every segment of the recording is read (``session.mcap``, ``session.1.mcap``, ... written by a
respawned recorder; :mod:`activesense.runtime.sessionfile`), merged by log time, each by a
streaming reader: a segment cut short by a killed recorder counts up to its last closed chunk.

A log may hold messages that do not decode (the recorder stores what the wire carried, its
envelope checked only): they are left out of the summary and counted (``invalid_in_log``), as
are messages of steps after the session's end (the step of the sim's statistics).
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from activesense.estimation.metrics import position_error, rmse, to_local
from activesense.runtime import messages as m
from activesense.runtime import sessionfile as sf


def read(path: str | Path, types=None, viz: bool = True) -> dict:
    """``{"wire": [(topic, Envelope)], "json": {topic: [obj]}, "channels": {topic: (encoding,
    schema name)}, "invalid": [(topic, reason)], "segments": [Segment]}``, over every segment
    of the recording (``path``: its first segment or its folder), merged by log time.
    ``types``: decode only these wire message types (the channel's metadata names it);
    ``viz``: also decode the JSON visualization messages. Wire messages that do not decode go
    to ``invalid``."""
    wire, js, channels, invalid = [], defaultdict(list), {}, []
    segs, items = sf.iter_session(path)
    for schema, channel, msg in items:
        channels[channel.topic] = (channel.message_encoding, schema.name if schema else "")
        if channel.message_encoding == "msgpack":
            if types is None or channel.metadata.get("type") in types:
                try:
                    wire.append((channel.topic, m.unpack(msg.data)))
                except m.MessageError as exc:
                    invalid.append((channel.topic, exc.reason))
        elif viz:
            js[channel.topic].append(json.loads(msg.data))
    return {
        "wire": wire,
        "json": dict(js),
        "channels": channels,
        "invalid": invalid,
        "segments": segs,
    }


def by_type(wire) -> dict:
    """type -> {(sender, step): [Envelope, ...]} in arrival order."""
    out: dict = defaultdict(lambda: defaultdict(list))
    for _, env in wire:
        out[env.type][(env.sender, env.step)].append(env)
    return out


SUMMARY_TYPES = ("truth", "posterior", "target_belief", "relative_pose", "stats", "command")


def _ranges(steps) -> list[list[int]]:
    """Sorted steps as inclusive [first, last] runs."""
    out: list[list[int]] = []
    for k in sorted(steps):
        if out and k == out[-1][1] + 1:
            out[-1][1] = k
        else:
            out.append([k, k])
    return out


def recording_losses(t: dict, segs, end: int | None) -> dict:
    """What the recording lost, from its messages by type (:func:`by_type`) and its segments.

    ``segments``: each file with its message count, whether it was finished, and the first and
    last log time of its wire messages; ``truncated``: the segments cut short (no footer: a
    killed recorder); ``gaps_ms``: the time from one segment's last wire message to the next
    one's first (a recorder's death and respawn: its lost open chunk and its start-up);
    ``end_step``: the session's last step K (``end``: the sim's statistics' step, else the
    scenario's ``steps``, else one past the last step recorded) and ``end_recorded`` whether
    the sim's statistics are in the recording;
    ``missing_steps``: the steps of 0..K-1 the recording lacks a message of, as [first, last]
    runs (``missing_count`` steps in all), where a step needs the sim's truth, the fusion
    center's joint posterior and target belief (when there are any), and a command of every
    robot that has commands recorded at that step or later (a robot that left is not waited
    for); ``stats_missing``: processes whose end-of-session statistics are not recorded.
    """
    truth = {k for (_, k) in t.get("truth", {})}
    post = {k for (_, k) in t.get("posterior", {})}
    bel = {k for (_, k) in t.get("target_belief", {})}
    cmds: dict[str, set] = defaultdict(set)
    for sender, k in t.get("command", {}):
        cmds[sender].add(k)
    stats = {s for (s, _) in t.get("stats", {})}
    end_recorded = "sim/0" in stats
    if end is None:  # neither the sim's statistics nor a scenario: the last step recorded
        end = max(truth | post | bel, default=-1) + 1
    missing = set()
    for k in range(end):
        if k not in truth or k not in post or (bel and k not in bel):
            missing.add(k)
        elif any(k not in got and k < max(got) for got in cmds.values()):
            missing.add(k)
    robots: set[int] = set()
    for es in t.get("truth", {}).values():
        robots.update(int(i) for i in es[0].msg.ids)
    want = {"sim/0", "fusion/0", "recorder/0"} | {f"robot/{i}" for i in robots}
    gaps = [
        round((b.first_ns - a.last_ns) / 1e6, 1)
        for a, b in zip(segs, segs[1:], strict=False)
        if a.last_ns is not None and b.first_ns is not None
    ]
    return {
        "segments": [s.as_dict() for s in segs],
        "truncated": [s.path.name for s in segs if not s.finished],
        "gaps_ms": gaps,
        "end_step": end,
        "end_recorded": end_recorded,
        "missing_steps": _ranges(missing),
        "missing_count": len(missing),
        "stats_missing": sorted(want - stats) if truth else [],
    }


def out_of_range(truth: dict, sensing_range: float, end: int) -> dict:
    """The steps 0..end-1 at which the target was beyond every robot's ``sensing_range`` (m),
    from the recorded truth (step -> :class:`~activesense.runtime.messages.Truth`), by the
    sim's rule (:func:`activesense.roles.sim.in_range`): ``{"steps": n, "first_step": k or
    None, "longest_run": m}``, the number of such steps, the first, the longest run of
    consecutive ones."""
    from activesense.roles.sim import in_range

    out = sorted(
        k
        for k, tr in truth.items()
        if k < end and tr.target.size and not in_range(tr.poses, tr.target, sensing_range)
    )
    runs = _ranges(out)
    return {
        "steps": len(out),
        "first_step": out[0] if out else None,
        "longest_run": max((b - a + 1 for a, b in runs), default=0),
    }


def summarize(path: str | Path) -> dict:
    """The session summary of a recording (its first segment or its folder; every segment
    read)."""
    rec = read(path, types=SUMMARY_TYPES, viz=False)
    wire = rec["wire"]
    ends = [env.step for _, env in wire if env.type == "stats" and env.sender == "sim/0"]
    if ends:  # the session ends at its statistics' step: later ones are not of it
        wire = [(k, env) for k, env in wire if env.step <= min(ends)]
    t = by_type(wire)
    end = min(ends) if ends else (sf.scenario_dict(path) or {}).get("steps")
    losses = recording_losses(t, rec["segments"], end if isinstance(end, int) else None)
    truth = {s: e[0].msg for (_, s), e in t["truth"].items()}
    post = {s: e[0].msg for (_, s), e in t["posterior"].items()}
    bel = {s: e[0].msg for (_, s), e in t["target_belief"].items()}
    steps = sorted(post)
    out: dict = {"steps": len(steps)}
    if bel:
        err = [
            position_error(bel[k].x_post, truth[k].target)
            for k in sorted(bel)
            if k in truth and truth[k].target.size
        ]
        last = bel[max(bel)]
        out["target_rmse"] = rmse(err)
        out["target_final_trace"] = float(np.trace(last.P_post[:2, :2]))
    scn_d = sf.scenario_dict(path) or {}
    sensing = (scn_d.get("robots") or {}).get("sensing_range")
    if isinstance(sensing, (int, float)) and any(v.target.size for v in truth.values()):
        last_k = end if isinstance(end, int) else max(truth) + 1
        out["target_out_of_range"] = out_of_range(truth, float(sensing), last_k)
    cl: dict[int, list[float]] = {}
    for k in steps:
        if k not in truth:
            continue
        true_rows = {int(i): r for i, r in zip(truth[k].ids, truth[k].poses, strict=True)}
        for j, i in enumerate(post[k].ids):
            if int(i) in true_rows:
                e_ij = position_error(post[k].x[j], true_rows[int(i)])
                cl.setdefault(int(i), []).append(e_ij)
    out["cl_rmse"] = {str(i): rmse(e) for i, e in sorted(cl.items())}
    rel: dict[str, list[float]] = {}
    for (sender, k), es in t["relative_pose"].items():
        if k not in truth:
            continue
        i = int(sender.split("/")[1])
        rows = {int(j): r for j, r in zip(truth[k].ids, truth[k].poses, strict=True)}
        if 0 not in rows or i not in rows:
            continue
        true_rel = to_local(rows[0], rows[i])  # the follower in the leader's frame
        rel.setdefault(str(i), []).append(position_error(es[0].msg.x, true_rel))
    if rel:
        out["follower_rel_rmse"] = {i: rmse(e) for i, e in sorted(rel.items())}
    if rec["invalid"] or len(wire) < len(rec["wire"]):
        out["invalid_in_log"] = {
            "count": len(rec["invalid"]) + len(rec["wire"]) - len(wire),
            "by_reason": dict(
                Counter(r for _, r in rec["invalid"])
                + Counter({"future-step": len(rec["wire"]) - len(wire)})
            ),
        }
    stats = {s: e[0].msg for (s, _), e in t["stats"].items()}
    sim = stats.get("sim/0")
    if sim is not None and sim.latency_ns.size:
        lat = sim.latency_ns / 1e6
        out["latency_ms"] = {
            "median": float(np.median(lat)),
            "p99": float(np.percentile(lat, 99)),
            "max": float(lat.max()),
        }
        out["late_steps"] = int(sim.late)
    out["messages"] = {
        s: {
            "sent": st.sent,
            "received": st.received,
            "rejected": st.rejected,
            "rejected_by_reason": _reasons(st.reasons),
            "timeouts": st.timeouts,
            "cpu_s": round(st.cpu_s, 3),
        }
        for s, st in sorted(stats.items())
    }
    fus = stats.get("fusion/0")
    if fus is not None and fus.sweeps.size:
        sw = fus.sweeps
        out["sweeps"] = {
            "mean": float(sw.mean()),
            "max": int(sw.max()),
            "histogram": {str(v): int((sw == v).sum()) for v in np.unique(sw)},
        }
    out["recording"] = losses
    return out


def _reasons(text: str) -> dict:
    """The reason -> count map of a Stats message ({} if it does not parse)."""
    try:
        d = json.loads(text)
    except ValueError:
        return {}
    return {str(k): int(v) for k, v in sorted(d.items())} if isinstance(d, dict) else {}


def table(summary: dict) -> tuple[list[str], list[list]]:
    """The summary as rows of (quantity, value) for print_table."""
    rows = [["steps", summary.get("steps")]]
    cut = summary.get("truncated")
    if cut:  # a recording cut short (activesense report): what it holds and lacks
        of = f" of {cut['expected_steps']}" if cut.get("expected_steps") is not None else ""
        rows.append(["TRUNCATED file: steps in it", f"{cut['steps']}{of}"])
        rows.append(["missing", "; ".join(cut["missing"])])
    if "target_rmse" in summary:
        rows.append(["target RMSE (m)", summary["target_rmse"]])
        rows.append(["target final trace (m^2)", summary["target_final_trace"]])
    oor = summary.get("target_out_of_range")
    if oor:
        text = f"{oor['steps']}"
        if oor["steps"]:
            text += f" (first at step {oor['first_step']}, longest run {oor['longest_run']})"
        rows.append(["steps with the target out of range", text])
    for i, v in summary.get("cl_rmse", {}).items():
        rows.append([f"robot {i} CL RMSE (m)", v])
    for i, v in summary.get("follower_rel_rmse", {}).items():
        rows.append([f"follower {i} relative-pose RMSE (m)", v])
    if "latency_ms" in summary:
        rows.append(["step latency median (ms)", summary["latency_ms"]["median"]])
        rows.append(["step latency p99 (ms)", summary["latency_ms"]["p99"]])
    if "sweeps" in summary:
        rows.append(["GSR sweeps per step (mean)", summary["sweeps"]["mean"]])
        rows.append(["GSR sweeps per step (max)", summary["sweeps"]["max"]])
    for s, c in summary.get("messages", {}).items():
        rows.append([f"{s} sent/rejected", f"{c['sent']}/{c['rejected']}"])
    total: Counter = Counter()
    for c in summary.get("messages", {}).values():
        total.update(c.get("rejected_by_reason", {}))
    if total:
        rows.append(["rejected, all processes", sum(total.values())])
        text = ", ".join(f"{r} {n}" for r, n in sorted(total.items(), key=lambda x: -x[1]))
        rows.append(["rejected by reason", text])
    if "invalid_in_log" in summary:
        rows.append(["log messages left out (invalid)", summary["invalid_in_log"]["count"]])
    rows += _event_rows(summary)
    rec = summary.get("recording")
    if rec and (len(rec["segments"]) > 1 or rec["truncated"] or rec["missing_count"]):
        cut = f" ({len(rec['truncated'])} cut short)" if rec["truncated"] else ""
        rows.append(["recording segments", f"{len(rec['segments'])}{cut}"])
        runs = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in rec["missing_steps"])
        lost = f"{rec['missing_count']} ({runs})" if rec["missing_count"] else 0
        rows.append(["steps missing from the recording", lost])
    return ["quantity", "value"], rows


def _event_rows(summary: dict) -> list[list]:
    """Who left or joined (``membership``, the fusion center's), which process failed or was
    respawned (``processes``, the launcher's), and when: the step, and the seconds since the
    launcher started the session (``started_ns``) where known."""
    t0 = summary.get("started_ns")

    def when(e: dict) -> list[str]:
        t = e.get("time_ns")
        return [f"{(t - t0) / 1e9:.1f} s after the start"] if t0 and t else []

    rows = []
    for e in summary.get("membership", []):
        what = [f"at step {e['step']}"] if "step" in e else []
        rows.append([f"robot {e['robot']} {e['event']}", ", ".join(what + when(e))])
    for e in summary.get("processes", []):
        what = [f"exit {e['exit']}"] if "exit" in e else []
        rows.append([f"{e['process']} {e['event']}", ", ".join(what + when(e))])
    return rows
