"""Reads a session.mcap back: the messages by type and step, and the session summary.

Summary: target RMSE and final trace, per-robot CL RMSE, step latency median and p99,
messages sent and rejected per process (rejected in total and by reason,
:data:`activesense.runtime.messages.REASONS`), Gauss-Seidel sweeps per step.

A log may hold messages that do not decode (the recorder stores what the wire carried, its
envelope checked only): they are left out of the summary and counted (``invalid_in_log``), as
are messages of steps after the session's end (the step of the sim's statistics).
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from activesense.runtime import messages as m


def read(path: str | Path, types=None, viz: bool = True) -> dict:
    """``{"wire": [(topic, Envelope)], "json": {topic: [obj]}, "channels": {topic: (encoding,
    schema name)}, "invalid": [(topic, reason)]}``, in log order. ``types``: decode only these
    wire message types (the channel's metadata names it); ``viz``: also decode the JSON
    visualization messages. Wire messages that do not decode go to ``invalid``."""
    wire, js, channels, invalid = [], defaultdict(list), {}, []
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            channels[channel.topic] = (channel.message_encoding, schema.name if schema else "")
            if channel.message_encoding == "msgpack":
                if types is None or channel.metadata.get("type") in types:
                    try:
                        wire.append((channel.topic, m.unpack(msg.data)))
                    except m.MessageError as exc:
                        invalid.append((channel.topic, exc.reason))
            elif viz:
                js[channel.topic].append(json.loads(msg.data))
    return {"wire": wire, "json": dict(js), "channels": channels, "invalid": invalid}


def by_type(wire) -> dict:
    """type -> {(sender, step): [Envelope, ...]} in arrival order."""
    out: dict = defaultdict(lambda: defaultdict(list))
    for _, env in wire:
        out[env.type][(env.sender, env.step)].append(env)
    return out


def _rmse(errs) -> float:
    e = np.asarray(errs, dtype=float)
    return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")


SUMMARY_TYPES = ("truth", "posterior", "target_belief", "relative_pose", "stats")


def summarize(path: str | Path) -> dict:
    rec = read(path, types=SUMMARY_TYPES, viz=False)
    wire = rec["wire"]
    ends = [env.step for _, env in wire if env.type == "stats" and env.sender == "sim/0"]
    if ends:  # the session ends at its statistics' step: later ones are not of it
        wire = [(k, env) for k, env in wire if env.step <= min(ends)]
    t = by_type(wire)
    truth = {s: e[0].msg for (_, s), e in t["truth"].items()}
    post = {s: e[0].msg for (_, s), e in t["posterior"].items()}
    bel = {s: e[0].msg for (_, s), e in t["target_belief"].items()}
    steps = sorted(post)
    out: dict = {"steps": len(steps)}
    if bel:
        err = [
            np.hypot(*(bel[k].x_post[:2] - truth[k].target[:2]))
            for k in sorted(bel)
            if k in truth and truth[k].target.size
        ]
        last = bel[max(bel)]
        out["target_rmse"] = _rmse(err)
        out["target_final_trace"] = float(np.trace(last.P_post[:2, :2]))
    cl = {}
    for k in steps:
        if k not in truth:
            continue
        true_rows = {int(i): r for i, r in zip(truth[k].ids, truth[k].poses, strict=True)}
        for j, i in enumerate(post[k].ids):
            if int(i) in true_rows:
                err = np.hypot(*(post[k].x[j, :2] - true_rows[int(i)][:2]))
                cl.setdefault(int(i), []).append(err)
    out["cl_rmse"] = {str(i): _rmse(e) for i, e in sorted(cl.items())}
    rel = {}
    for (sender, k), es in t["relative_pose"].items():
        if k not in truth:
            continue
        i = int(sender.split("/")[1])
        rows = {int(j): r for j, r in zip(truth[k].ids, truth[k].poses, strict=True)}
        if 0 not in rows or i not in rows:
            continue
        c, s_ = np.cos(rows[0][2]), np.sin(rows[0][2])
        d = rows[i][:2] - rows[0][:2]
        true_rel = np.array([c * d[0] + s_ * d[1], -s_ * d[0] + c * d[1]])
        rel.setdefault(str(i), []).append(np.hypot(*(es[0].msg.x[:2] - true_rel)))
    if rel:
        out["follower_rel_rmse"] = {i: _rmse(e) for i, e in sorted(rel.items())}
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
