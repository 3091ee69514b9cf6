"""Bad input against real processes: a rogue Zenoh client publishes malformed payloads onto a
running session's keys (truncated, wrong types, NaN, wrong session, future step, duplicate,
oversize); the session completes (exit 0), summary.json counts the rejects by reason, and the
estimates are those of a clean run with the same seed."""

from __future__ import annotations

import json
import logging
import queue
import signal
import subprocess
import time
from collections import Counter

import msgpack
import numpy as np
import pytest
import zenoh
from sessiontools import popen_cli, run_cli

from activesense.runtime import bus, keys
from activesense.runtime import messages as m
from activesense.runtime.mailbox import FUTURE_WINDOW
from activesense.runtime.summary import by_type, read

STEPS = 20
SEED = 4
#: the kinds of bad payload, and the reasons a receiver may give each
KINDS = {
    "truncated": {"truncated"},
    "wrong types": {"type"},
    "nan": {"non-finite"},
    "wrong session": {"session"},
    "future step": {"future-step"},
    "duplicate": {"duplicate", "stale-step"},  # stale when it comes after the step is over
    "oversize": {"oversize"},
}
OVERSIZE = 6 << 20  # over the default limit (4 MiB) and over this session's (1 MiB)
TARGETED = ("target_belief", "posterior", "proposal", "sensing", "command")


def _nan(env: m.Envelope) -> bytes | None:
    cls = type(env.msg)
    for name, spec in m.specs(cls).items():
        v = getattr(env.msg, name)
        if spec.kind == "array" and spec.dtype == "f8" and v.size:
            a = v.copy()
            a.flat[0] = np.nan
            vals = {n: getattr(env.msg, n) for n in m.specs(cls)}
            vals[name] = a
            return m.encode(cls(**vals), session=env.session, step=env.step, sender=env.sender)
    return None


def bad_payload(kind: str, env: m.Envelope, payload: bytes) -> bytes | None:
    raw = msgpack.unpackb(payload)
    if kind == "truncated":
        return payload[: len(payload) // 2]
    if kind == "wrong types":
        name = sorted(raw["body"])[0]
        raw["body"][name] = "not a value"
        return msgpack.packb(raw, use_bin_type=True)
    if kind == "nan":
        return _nan(env)
    if kind == "wrong session":
        raw["session"] = "not-" + raw["session"]
        return msgpack.packb(raw, use_bin_type=True)
    if kind == "future step":
        raw["step"] = env.step + FUTURE_WINDOW + 5 if env.type == "command" else 10**6
        return msgpack.packb(raw, use_bin_type=True)
    if kind == "duplicate":
        return payload
    if kind == "oversize":
        raw["body"]["pad"] = b"\0" * OVERSIZE
        return msgpack.packb(raw, use_bin_type=True)
    raise AssertionError(kind)


@pytest.fixture(scope="module")
def router():
    cfg, endpoint = bus.router_config()
    with zenoh.open(cfg) as z:
        yield z, endpoint


def _args(out, endpoint):
    return (
        "run",
        "default",
        "--steps",
        STEPS,
        "--seed",
        SEED,
        "--out",
        out,
        "--connect",
        endpoint,
        "--quiet",
    )


def _attack(z, proc) -> Counter:
    """Rogue client: on every new valid message of the session, publish a bad one (kinds in
    turn) on its key, until the launcher exits. Returns the bad payloads sent by kind."""
    sids: queue.Queue = queue.Queue()
    live = z.liveliness().declare_subscriber(
        "activesense/**", lambda s: sids.put(str(s.key_expr)), history=True
    )
    sid = None
    deadline = time.monotonic() + 120
    while sid is None and time.monotonic() < deadline and proc.poll() is None:
        try:
            sid = keys.parse_alive(sids.get(timeout=0.5))[0]
        except queue.Empty:
            continue
    assert sid is not None, "no liveliness token of the session"
    samples: queue.Queue = queue.Queue()
    sub = z.declare_subscriber(
        keys.session_all(sid), lambda s: samples.put((str(s.key_expr), s.payload.to_bytes()))
    )
    quiet = logging.getLogger("test.rogue")
    quiet.disabled = True
    codec = m.Codec(sid, "rogue/0", quiet)
    sent: Counter = Counter()
    seen: set = set()
    turn = 0
    try:
        while proc.poll() is None:
            try:
                key, payload = samples.get(timeout=0.2)
            except queue.Empty:
                continue
            if payload in seen or len(payload) > OVERSIZE:
                continue
            env = codec.decode(payload)
            if env is None or not 1 <= env.step <= STEPS - 3 or env.type not in TARGETED:
                continue  # ours (bad), or not a target
            seen.add(payload)
            kind = list(KINDS)[turn % len(KINDS)]
            turn += 1
            if kind == "oversize" and sent["oversize"] >= 3:
                kind = "duplicate"
            bad = bad_payload(kind, env, payload)
            if bad is None:
                continue
            seen.add(bad)
            z.put(key, bad, congestion_control=zenoh.CongestionControl.BLOCK)
            sent[kind] += 1
    finally:
        sub.undeclare()
        live.undeclare()
    return sent


@pytest.mark.slow
def test_session_survives_bad_input_with_the_clean_estimates(tmp_path, router):
    z, endpoint = router
    clean, attacked = tmp_path / "clean", tmp_path / "attacked"
    r = run_cli(*_args(clean, endpoint), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]

    # pace the attacked run (10 Hz) so that the rogue client has steps to hit; the pace does
    # not change the numbers
    proc = popen_cli(*_args(attacked, endpoint), "--rate", 10)
    try:
        sent = _attack(z, proc)
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
    assert proc.returncode == 0, err[-3000:]
    assert set(sent) == set(KINDS) and sum(sent.values()) >= 50, sent

    # rejects by reason, per process, in summary.json
    summary = json.loads((attacked / "summary.json").read_text())
    assert summary["steps"] == STEPS
    by_reason: Counter = Counter()
    for proc_name, c in summary["messages"].items():
        assert c["rejected"] == sum(c["rejected_by_reason"].values()), proc_name
        by_reason.update(c["rejected_by_reason"])
    print(f"\nbad payloads sent: {dict(sent)}\nrejected by reason: {dict(by_reason)}")
    for kind, reasons in KINDS.items():
        assert any(by_reason[r] for r in reasons), (kind, dict(by_reason))
    clean_summary = json.loads((clean / "summary.json").read_text())
    assert all(c["rejected"] == 0 for c in clean_summary["messages"].values())

    # the estimates: target belief and joint posterior of every step, as in the clean run
    types = ("target_belief", "posterior")
    a = by_type(read(attacked / "session.mcap", types=types, viz=False)["wire"])
    b = by_type(read(clean / "session.mcap", types=types, viz=False)["wire"])
    for typ, fields in (("target_belief", ("x_post", "P_post", "x_pred", "P_pred")),):
        for k in range(STEPS):
            ea, eb = a[typ][("fusion/0", k)][0], b[typ][("fusion/0", k)][0]
            for f in fields:
                assert np.array_equal(getattr(ea.msg, f), getattr(eb.msg, f)), (typ, k, f)
    for k in range(STEPS):
        pa, pb = a["posterior"][("fusion/0", k)][0].msg, b["posterior"][("fusion/0", k)][0].msg
        assert np.array_equal(pa.x, pb.x) and np.array_equal(pa.P, pb.P), k
    assert summary["target_rmse"] == clean_summary["target_rmse"]
    assert summary["cl_rmse"] == clean_summary["cl_rmse"]
