"""The recorder survives its own death (real processes): killed by SIGKILL mid-session, it is
respawned by the launcher (``[respawn] recorder``, default on-failure) and writes the next
segment, session.1.mcap; the session completes (exit 0), the segments together hold every
step's wire messages but for the gap of the kill (the killed recorder's open chunk and its
successor's start-up), summary.json says what was lost, and ``report`` and ``replay`` read the
folder of segments.

The session runs against the test's own router, so that the test sees the sim's truth of every
step as it is sent (its step clock, and the time of every step, recorded or not)."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader
from sessiontools import children_of, kill_stray_children, popen_cli, run_cli

from activesense.runtime import bus
from activesense.runtime import messages as m
from activesense.runtime import sessionfile as sf
from activesense.runtime.bus import BATCH_TICK_S
from activesense.runtime.mcaplog import FLUSH_AFTER_S, VIZ_SPOOL_SUFFIX
from activesense.runtime.summary import read

pytestmark = pytest.mark.slow

#: the session goes on for (K - KILL_AT) / RATE = 9 s after the kill: the respawned recorder's
#: start-up (0.5-1 s on a quiet machine, 2.8 s measured at load 13) must end well before the
#: session does, or the session's tail is lost with the gap (that is the documented behaviour,
#: not what this test is about)
K, RATE, KILL_AT = 195, 20.0, 15
ROBOTS = (0, 1, 2)
#: the wire streams every step has, once each (key without ``activesense/<session>/``)
STREAMS = ("sim/0/truth", "fusion/0/posterior", "fusion/0/target") + tuple(
    f"{s}/{i}/{n}"
    for i in ROBOTS
    for s, n in (
        ("hw", "sensing"),
        ("robot", "report"),
        ("robot", "command"),
    )
)


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A 195-step 20 Hz session whose recorder gets SIGKILL once the sim has sent step 15."""
    out = tmp_path_factory.mktemp("respawn") / "s"
    cfg, endpoint = bus.router_config(lease_ms=1000)
    router = zenoh.open(cfg)
    watcher = zenoh.open(bus.client_config([endpoint]))
    sent: dict[int, int] = {}  # step -> when its truth was seen here (ns, the recorder's clock)

    def on_truth(sample):
        try:
            sent.setdefault(m.unpack_header(sample.payload.to_bytes()).step, time.time_ns())
        except Exception:  # noqa: BLE001 - a test watcher: what it cannot read is not a step
            pass

    watcher.declare_subscriber("activesense/*/sim/0/truth", on_truth)
    proc = popen_cli(
        "run", "default", "--steps", K, "--rate", RATE, "--lease-ms", 1000,
        "--connect", endpoint, "--out", out, "--quiet",
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 240
        while max(sent, default=-1) < KILL_AT:
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.005)
        (pid,) = [p for p in children_of(proc.pid) if "runtime.recorder" in _cmdline(p)]
        t_kill = time.time_ns()
        os.kill(pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        watcher.close()
        router.close()
    return {"out": out, "rc": proc.returncode, "err": err, "t_kill": t_kill, "sent": sent}


def _per_step(out: Path) -> Counter:
    """(stream, step) -> wire messages of it in all the segments."""
    c: Counter = Counter()
    for topic, env in read(out, viz=False)["wire"]:
        c[(topic.split("/", 2)[2], env.step)] += 1
    return c


def _gap(out: Path) -> set[int]:
    """Steps of 0..K-1 that lack a message of one of STREAMS in every segment."""
    c = _per_step(out)
    return {k for k in range(K) if any(c[(s, k)] == 0 for s in STREAMS)}


def test_the_session_completes_with_the_recorder_respawned_into_a_new_segment(killed):
    out = killed["out"]
    assert killed["rc"] == 0, killed["err"][-3000:]
    assert "recorder respawned (1)" in killed["err"]
    events = json.loads((out / "process_events.json").read_text())
    assert [(e["process"], e["event"]) for e in events] == [
        ("recorder", "failed"),
        ("recorder", "respawned (1)"),
    ]
    assert events[0]["exit"] == -signal.SIGKILL
    assert sf.segments(out) == [out / "session.mcap", out / "session.1.mcap"]
    assert "restarted (1): writing" in (out / "logs" / "recorder.log").read_text()
    # the killed segment ends without a footer; the respawned recorder finished its own
    segs, items = sf.iter_session(out)
    for _ in items:
        pass
    assert [s.finished for s in segs] == [False, True]
    with open(out / "session.1.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == segs[1].messages


def test_every_step_is_in_the_segments_but_for_the_gap_of_the_kill(killed):
    out, t_kill, sent = killed["out"], killed["t_kill"], killed["sent"]
    c = _per_step(out)
    # nothing twice: the segments do not overlap (ring turns excepted: one per sweep)
    assert max(n for (s, _), n in c.items() if "/turn-" not in s) == 1
    assert set(sent) == set(range(K + 1))  # the test saw every step sent
    gap = _gap(out)
    segs = read(out, viz=False)["segments"]
    last0, first1 = segs[0].last_ns, segs[1].first_ns
    assert last0 < t_kill < first1
    assert first1 < sent[K], (
        f"the respawned recorder's first message came {(first1 - sent[K]) / 1e9:.1f} s after the "
        "session's end: its start-up outlasted the session (a loaded machine?)"
    )
    lost_ms, respawn_ms = (t_kill - last0) / 1e6, (first1 - t_kill) / 1e6
    print(
        f"\nrecorder SIGKILL at step {KILL_AT} of {K} ({RATE:g} Hz): {len(gap)} steps lost "
        f"({min(gap)}-{max(gap)}); its last {lost_ms:.0f} ms (open chunk) and "
        f"{respawn_ms:.0f} ms until the respawned recorder's first message"
    )
    # one gap, of consecutive steps, around the kill
    assert gap and gap == set(range(min(gap), max(gap) + 1)), sorted(gap)
    assert min(gap) <= KILL_AT + 1 <= max(gap) + 1
    # the bound: at most the killed recorder's open chunk (FLUSH_AFTER_S plus an idle tick,
    # before the kill) and its successor's start-up (measured, after it), plus a step each side
    period_ns = 1e9 / RATE
    lo = t_kill - (FLUSH_AFTER_S + BATCH_TICK_S) * 1e9 - period_ns
    assert t_kill - last0 <= (FLUSH_AFTER_S + BATCH_TICK_S) * 1e9 + 0.2e9
    for k in gap:  # every step lost was sent within the dead window
        assert lo <= sent[k] <= first1, (k, sent[k] - t_kill)
    for k in set(range(K)) - gap:  # and every step sent outside it is whole
        assert all(c[(s, k)] == 1 for s in STREAMS), k
    assert len(gap) <= (first1 - lo) / period_ns + 2
    # the closing truth and every process's statistics came after the gap
    assert c[("sim/0/truth", K)] == 1
    for s in ["sim/0", "fusion/0", "recorder/0"] + [f"robot/{i}" for i in ROBOTS]:
        assert c[(f"{s}/stats", K)] == 1, s


def test_summary_json_says_what_was_lost(killed):
    out = killed["out"]
    summary = json.loads((out / "summary.json").read_text())
    rec = summary["recording"]
    gap = sorted(_gap(out))
    assert [s["file"] for s in rec["segments"]] == ["session.mcap", "session.1.mcap"]
    assert [s["finished"] for s in rec["segments"]] == [False, True]
    assert rec["truncated"] == ["session.mcap"]
    assert rec["missing_steps"] == [[gap[0], gap[-1]]] and rec["missing_count"] == len(gap)
    assert rec["end_step"] == K and rec["end_recorded"] and rec["stats_missing"] == []
    (gap_ms,) = rec["gaps_ms"]
    assert gap_ms > 0
    c = _per_step(out)
    assert summary["steps"] == sum(c[("fusion/0/posterior", k)] for k in range(K))
    assert K - len(gap) <= summary["steps"] < K
    assert {"sim/0", "fusion/0", "recorder/0"} <= set(summary["messages"])
    assert summary["target_rmse"] > 0


def test_the_last_segment_holds_the_visualization_of_every_recorded_step(killed):
    """The killed segment's visualization (deferred, never drawn) is drawn into the new one
    from its wire messages; its spool is removed."""
    out = killed["out"]
    assert not (out / ("session.mcap" + VIZ_SPOOL_SUFFIX)).exists()
    assert not (out / ("session.1.mcap" + VIZ_SPOOL_SUFFIX)).exists()
    c = _per_step(out)
    truths = sum(n for (s, _), n in c.items() if s == "sim/0/truth")
    viz = read(out / "session.1.mcap")["json"]
    assert len(viz["/viz/truth"]) == truths
    assert len(viz["/viz/robots"]) == sum(n for (s, _), n in c.items() if s == "fusion/0/posterior")
    whole = sorted(set(range(K)) - _gap(out))
    assert {o["step"] for o in viz["/plot/trace"]} >= set(whole)
    # the killed segment itself holds wire messages only
    enc = {ch.message_encoding for _, ch, _ in sf.iter_segment(sf.Segment(out / "session.mcap"))}
    assert enc == {"msgpack"}


def test_report_reads_the_folder_of_segments(killed, tmp_path):
    out = killed["out"]
    r = run_cli("report", out, "-o", tmp_path / "report", "--json", timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout)
    gap = _gap(out)
    assert result["summary"]["recording"]["missing_count"] == len(gap)
    rows = (tmp_path / "report" / "timeseries.csv").read_text().splitlines()[1:]
    c = _per_step(out)
    estimated = {k for (s, k) in c if s in ("fusion/0/posterior", "fusion/0/target")}
    assert [int(line.split(",")[0]) for line in rows] == sorted(estimated)
    assert set(range(K)) - gap <= estimated
    page = (tmp_path / "report" / "index.html").read_text()
    assert "steps missing from the recording" in page and "recording segments" in page


#: what a replay needs of a step: every robot's hardware messages and the fusion estimates
REPLAY_STREAMS = ("fusion/0/posterior", "fusion/0/target") + tuple(
    f"hw/{i}/sensing" for i in ROBOTS
)


def test_replay_reads_the_folder_and_replays_the_steps_before_the_gap(killed, tmp_path):
    out = killed["out"]
    c = _per_step(out)
    # the first step the replay cannot play (a step at the gap's edge may have lost a robot's
    # report or command, which the replay does not need, and still be played)
    first = min(k for k in range(K) if any(c[(s, k)] == 0 for s in REPLAY_STREAMS))
    # ... which is a step of the gap (every step outside it is whole), not necessarily its
    # first: the gap's first step may have lost only what the replay does not need
    assert first in _gap(out), (first, sorted(_gap(out)))
    r = run_cli("replay", out, "--out", tmp_path / "replay", "--json", "--check", timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout)
    assert result["steps"] == first and result["reproduced"], result
    assert f"steps 0-{first - 1} only" in r.stderr


_no_stray_processes = pytest.fixture(autouse=True)(kill_stray_children)


if sys.platform != "linux":  # pragma: no cover
    pytest.skip("process faults need Linux", allow_module_level=True)
