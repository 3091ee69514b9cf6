"""The recorder in real sessions: a session.mcap that validates (every visualization message
against its embedded schema), that the `mcap` package and a third-party MCAP tool (pymcap-cli,
its own reader, small-mcap) both read alike, that carries its scenario; written incrementally,
so a recorder killed by SIGKILL leaves a file readable up to its last closed chunk, and one
stopped by SIGINT or SIGTERM a finished file with summary and indexes."""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import jsonschema
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from sessiontools import check_mcap, children_of, popen_cli, run_cli

from activesense.runtime import messages as m
from activesense.runtime import scenario as scmod
from activesense.runtime import sessionfile

STEPS = 20

pytestmark = pytest.mark.slow


def _pymcap(*args, check=True) -> subprocess.CompletedProcess:
    exe = shutil.which("pymcap-cli")
    if exe is None:  # installed with the test extra; beside this interpreter otherwise
        exe = str(Path(sys.executable).with_name("pymcap-cli"))
    r = subprocess.run([exe, *map(str, args)], capture_output=True, text=True, timeout=120)
    if check:
        assert r.returncode == 0, r.stdout + r.stderr
    return r


def stream(data: bytes) -> tuple[list[tuple[Channel, Schema | None, Message]], str]:
    """Every message a streaming (non-seeking) reader gets from ``data``, with its channel and
    schema, and how the data ended: ``footer`` (a finished file) or ``truncated`` (the reader
    ran out of bytes: at a record boundary, EndOfFile, or inside a record header)."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    out = []
    try:
        for rec in StreamReader(io.BytesIO(data)).records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels[rec.channel_id]
                out.append((ch, schemas.get(ch.schema_id), rec))
    except (EndOfFile, struct.error):
        return out, "truncated"
    return out, "footer"


def _wire_steps(msgs, stream_name: str) -> dict[int, int]:
    """step -> number of wire messages on keys ending in ``stream_name``."""
    c: Counter = Counter()
    for ch, _, msg in msgs:
        if ch.message_encoding == "msgpack" and ch.topic.endswith(stream_name):
            c[m.unpack_header(msg.data).step] += 1
    return dict(c)


# --------------------------------------------------------------------------------------------
# A whole session
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "s"
    r = run_cli("run", "default", "--steps", STEPS, "--seed", 3, "--out", out, timeout=300)
    assert r.returncode == 0, r.stderr
    return out, r.stdout


def test_summary_still_printed_from_the_wire_channels(session):
    out, stdout = session
    assert "target RMSE (m)" in stdout and "recorder/0 sent/rejected" in stdout
    assert json.loads((out / "summary.json").read_text())["steps"] == STEPS


def test_every_visualization_message_validates_against_its_embedded_schema(session):
    out, _ = session
    path = out / "session.mcap"
    scn = scmod.load(out / "scenario.json")
    check_mcap(path, scn)  # the wire channels, one message per robot per step
    msgs, ending = stream(path.read_bytes())
    assert ending == "footer"
    counts: Counter = Counter()
    validators = {}
    for ch, schema, msg in msgs:
        if ch.message_encoding != "json":
            continue
        assert schema.encoding == "jsonschema" and ch.metadata["type"] == schema.name
        v = validators.get(schema.id)
        if v is None:
            doc = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(doc)
            v = validators[schema.id] = jsonschema.Draft202012Validator(doc)
        v.validate(json.loads(msg.data))  # every message, not a sample
        counts[(ch.topic, schema.name)] += 1
    topics = {t: s for t, s in counts}
    ids = scn.robot_ids
    want = {
        "/viz/truth": "foxglove.SceneUpdate",
        "/viz/robots": "foxglove.SceneUpdate",
        "/viz/target": "foxglove.SceneUpdate",
        "/viz/plan": "foxglove.SceneUpdate",
        "/plot/trace": "activesense.plot.trace",
        "/plot/error": "activesense.plot.error",
        "/plot/latency": "activesense.plot.latency",
        "/viz/trajectory/target": "foxglove.PosesInFrame",
        "/viz/trajectory/truth_target": "foxglove.PosesInFrame",
        **{f"/viz/trajectory/robot_{i}": "foxglove.PosesInFrame" for i in ids},
        **{f"/viz/trajectory/truth_robot_{i}": "foxglove.PosesInFrame" for i in ids},
    }
    assert {t: topics.get(t) for t in want} == want
    # one scene per message drawn, one plot object per step
    assert counts[("/viz/truth", "foxglove.SceneUpdate")] == STEPS + 1
    assert counts[("/viz/robots", "foxglove.SceneUpdate")] == STEPS
    assert counts[("/viz/plan", "foxglove.SceneUpdate")] == STEPS * len(ids)
    plots = {
        t: sorted(json.loads(msg.data)["step"] for ch, _, msg in msgs if ch.topic == t)
        for t in ("/plot/trace", "/plot/error", "/plot/latency")
    }
    assert plots == {t: list(range(STEPS)) for t in plots}


def test_the_scenario_is_in_the_file(session):
    out, _ = session
    path = out / "session.mcap"
    with open(path, "rb") as f:
        recs = [r for r in make_reader(f).iter_metadata() if r.name == "activesense.scenario"]
    assert len(recs) == 1
    assert recs[0].metadata["json"] == (out / "scenario.json").read_text()
    assert scmod.from_dict(json.loads(recs[0].metadata["json"])).steps == STEPS
    assert sessionfile.scenario_dict(path) == json.loads((out / "scenario.json").read_text())
    # the third-party tool reads the same record
    got = json.loads(_pymcap("get", "metadata", "-n", "activesense.scenario", path).stdout)
    assert got == {"json": (out / "scenario.json").read_text()}


def test_a_third_party_mcap_tool_reads_the_file_alike(session):
    out, _ = session
    path = out / "session.mcap"
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    official = {
        summary.channels[cid].topic: n
        for cid, n in summary.statistics.channel_message_counts.items()
    }
    # pymcap-cli's reader (small-mcap, not the mcap package): structure against the spec,
    # statistics, and every JSON message decoded on its own
    r = _pymcap("doctor", path)
    assert "passed MCAP doctor checks" in " ".join(r.stdout.split())
    info = json.loads(_pymcap("info-json", path).stdout)
    assert info["statistics"]["message_count"] == summary.statistics.message_count
    assert {c["topic"]: c["message_count"] for c in info["channels"]} == official
    lines = _pymcap("cat", path, "-t", "/viz/.*|/plot/.*").stdout.splitlines()
    theirs = [json.loads(s) for s in lines if s.strip()]
    with open(path, "rb") as f:
        ours = [
            (c.topic, msg.log_time, json.loads(msg.data))
            for _, c, msg in make_reader(f).iter_messages(log_time_order=False)
            if c.message_encoding == "json"
        ]
    key = lambda t: (t[0], t[1], json.dumps(t[2], sort_keys=True))  # noqa: E731
    assert sorted(map(key, ((d["topic"], d["log_time"], d["message"]) for d in theirs))) == sorted(
        map(key, ours)
    )


# --------------------------------------------------------------------------------------------
# Stopped mid-session
# --------------------------------------------------------------------------------------------


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _recorder_pid(launcher: subprocess.Popen, deadline: float) -> int:
    while time.monotonic() < deadline:
        for pid in children_of(launcher.pid):
            if "activesense.runtime.recorder" in _cmdline(pid):
                return pid
        assert launcher.poll() is None, launcher.communicate()
        time.sleep(0.05)
    raise TimeoutError("no recorder process")


def _wait_for_step(path: Path, step: int, launcher, deadline: float) -> None:
    """Wait until the file, read as it grows by a streaming reader, holds the sim's truth of
    ``step`` (the recorder writes as it goes)."""
    while time.monotonic() < deadline:
        if path.exists():
            msgs, _ = stream(path.read_bytes())
            if max(_wire_steps(msgs, "sim/0/truth"), default=-1) >= step:
                return
        assert launcher.poll() is None, launcher.communicate()
        time.sleep(0.1)
    raise TimeoutError(f"no truth of step {step} in {path}")


def _interrupted(tmp_path, sig: int, at_step: int):
    """A paced session (20 Hz, far longer than the test) whose recorder gets ``sig`` once the
    file holds step ``at_step``; returns the folder, the file's bytes, the signal's time and
    the launcher's exit code. The recorder is not respawned (``[respawn] recorder = "never"``:
    the session stops with it; test_e2e_recorder_respawn.py has the default, a respawn)."""
    out = tmp_path / "s"
    scn = (scmod.scenario_dir() / "default.toml").read_text()
    assert "[respawn]" not in scn
    path = tmp_path / "no_recorder_respawn.toml"
    path.write_text(scn + '\n[respawn]\nrecorder = "never"\n')
    launcher = popen_cli("run", path, "--steps", 2000, "--rate", 20, "--out", out, "--quiet")
    try:
        deadline = time.monotonic() + 240
        pid = _recorder_pid(launcher, deadline)
        _wait_for_step(out / "session.mcap", at_step, launcher, deadline)
        t_sig = time.time_ns()
        os.kill(pid, sig)
        _, err = launcher.communicate(timeout=120)
    finally:
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGINT)
            launcher.communicate(timeout=60)
    return out, (out / "session.mcap").read_bytes(), t_sig, launcher.returncode, err


def test_sigkill_leaves_a_file_readable_up_to_its_last_closed_chunk(tmp_path):
    at = 15
    out, data, t_kill, rc, err = _interrupted(tmp_path, signal.SIGKILL, at)
    assert rc != 0  # not respawned: the launcher reports the killed recorder, stops the others
    assert "recorder failed (exit -9)" in err and "respawned" not in err
    msgs, ending = stream(data)
    assert ending == "truncated"  # no footer, no summary: a seeking reader has no index
    with open(out / "session.mcap", "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception:  # noqa: BLE001 - the seeking reader finds no footer
            summary = None
    assert summary is None
    scn = scmod.load(out / "scenario.json")
    # every step up to the one seen before the kill is complete in the file
    for name, per_step in [("sim/0/truth", 1), ("fusion/0/posterior", 1), ("fusion/0/target", 1)]:
        got = _wire_steps(msgs, name)
        assert all(got.get(k) == per_step for k in range(at + 1)), (name, got)
    for i in scn.robot_ids:
        got = _wire_steps(msgs, f"robot/{i}/command")
        assert all(got.get(k) == 1 for k in range(at + 1)), (i, got)
    # the visualization is drawn when the file is finished (SessionLog.defer_viz): a killed
    # recorder's file holds the wire messages only, and the spool it drew from is left behind
    viz = Counter(ch.topic for ch, _, _ in msgs if ch.message_encoding == "json")
    assert not viz, viz
    assert (out / "session.mcap.viz-spool").exists()
    # summary.json is written from what is readable, and says what was lost
    rec = json.loads((out / "summary.json").read_text())["recording"]
    assert rec["truncated"] == ["session.mcap"] and not rec["end_recorded"]
    assert rec["missing_steps"][-1][1] == 1999 and rec["end_step"] == 2000
    # the scenario record comes first, so even a killed recorder's file is self-contained
    assert sessionfile.scenario_dict(out / "session.mcap")["steps"] == 2000
    # the third-party tool recovers it too (exit 3: output written, the input was truncated)
    fixed = tmp_path / "recovered.mcap"
    r = _pymcap("recover", out / "session.mcap", "-o", fixed, check=False)
    assert r.returncode in (0, 3), r.stdout + r.stderr
    info = json.loads(_pymcap("info-json", fixed).stdout)
    assert info["statistics"]["message_count"] >= len(msgs)
    lost_ms = (t_kill - max(msg.log_time for _, _, msg in msgs)) / 1e6
    print(f"SIGKILL at step >= {at}: {len(msgs)} messages readable, last {lost_ms:.0f} ms lost")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_sigint_and_sigterm_finish_the_file(tmp_path, sig):
    out, data, _, rc, err = _interrupted(tmp_path, sig, 8)
    assert rc != 0  # the recorder left before the end: the launcher says so
    msgs, ending = stream(data)
    assert ending == "footer"
    with open(out / "session.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        meta = [r.name for r in reader.iter_metadata()]
    assert summary.statistics.message_count == len(msgs) > 0
    assert summary.chunk_indexes and summary.statistics.chunk_count == len(summary.chunk_indexes)
    assert meta == ["activesense.scenario"]
    topics = {summary.channels[c].topic for c in summary.statistics.channel_message_counts}
    assert any(t.endswith("/recorder/0/stats") for t in topics)  # written last, in finish
    assert max(_wire_steps(msgs, "sim/0/truth")) >= 8
